#!/usr/bin/env python3
"""Single-target latency and redraws of the served models on recorded scenes, real or simulated.

    cargo build --release
    python3 scripts/scene_latency.py --label real ../shared/real/us101/USA_*.csv
    python3 scripts/scene_latency.py --label sim --frames 40 data/sumo/sumo_us101_s1.csv

For each file it takes `--frames` frames spread over the recording, makes a one-target POST
/predict body of each with `scenecast scene` (the tracker's estimates, as a planner sends
them), starts the release server on a loopback port with one worker, posts every body
`--repeat` times in turn and prints the median and p90 client latency, the server's CPU time
per request (from /proc) and the redraws per sample of the responses.
"""
import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "scenecast")


def frame_range(path):
    lo, hi = None, None
    with open(path, newline="") as f:
        r = csv.reader(f)
        col = next(r).index("Frame_ID")
        for row in r:
            v = int(row[col])
            lo = v if lo is None else min(lo, v)
            hi = v if hi is None else max(hi, v)
    return lo, hi


def bodies(paths, frames):
    out = []
    for p in paths:
        lo, hi = frame_range(p)
        for k in range(frames):
            frame = lo + (hi - lo) * (k + 1) // (frames + 1)
            r = subprocess.run([BIN, "scene", p, "--frame", str(frame), "--targets", "1"],
                               capture_output=True, text=True)
            if r.returncode == 0:
                out.append(r.stdout.encode())
    return out


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def post(url, body):
    req = urllib.request.Request(url, data=body, headers={"content-type": "application/json"})
    t0 = time.perf_counter()
    with urllib.request.urlopen(req) as r:
        data = r.read()
    return time.perf_counter() - t0, json.loads(data)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--label", default="scenes")
    ap.add_argument("--frames", type=int, default=3, help="frames per file")
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--port", type=int, default=8937)
    ap.add_argument("--models", default=os.path.join(ROOT, "models"), help="model directory to serve")
    args = ap.parse_args()
    scenes = bodies(args.files, args.frames)
    if not scenes:
        sys.exit("no scene could be made from these files")
    env = dict(os.environ, SCENECAST_WORKERS="1", SCENECAST_MODELS=args.models)
    server = subprocess.Popen([BIN, "serve", "--host", "127.0.0.1", "--port", str(args.port)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{args.port}"
    try:
        for _ in range(100):
            try:
                urllib.request.urlopen(base + "/readyz")
                break
            except OSError:
                time.sleep(0.1)
        for b in scenes:  # warm-up
            post(base + "/predict", b)
        lat, compute, samples, final_state, step, calls = [], [], 0, 0, 0, 0
        cpu0 = cpu_seconds(server.pid)
        for _ in range(args.repeat):
            for b in scenes:
                t, r = post(base + "/predict", b)
                lat.append(t * 1000)
                compute.append(r["compute_ms"])
                samples += r["samples"]
                final_state += r["redraws"]["final_state"]
                step += r["redraws"]["step"]
                calls += r["redraws"]["decoder_calls"]
        cpu = (cpu_seconds(server.pid) - cpu0) * 1000 / len(lat)
    finally:
        server.terminate()
        server.wait()
    lat.sort()
    print(f"{args.label}: {len(scenes)} scenes x {args.repeat}: latency median {statistics.median(lat):.2f} ms, "
          f"p90 {lat[int(0.9 * (len(lat) - 1))]:.2f} ms; compute_ms median {statistics.median(compute):.2f}; "
          f"server CPU {cpu:.2f} ms per request; per sample: {final_state / samples:.3f} final-state redraws, "
          f"{step / samples:.3f} step redraws; {calls / len(lat):.0f} decoder calls per request")


if __name__ == "__main__":
    main()
