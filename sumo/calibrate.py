#!/usr/bin/env python3
"""Scores parameter sets of the US-101 scenario against the real windows.

    python3 sumo/calibrate.py --real ../shared/real/us101 --candidates sumo/candidates.json \
        --minutes 5 --seeds 3 4

Each candidate (a JSON list of {"name": ..., "params": {...}} objects; `params` as
`sumo/generate.py --params` takes them, {} = the shipped defaults) is simulated with every seed,
and `scenecast stats` scores the simulated traffic through windows the size of the real ones
(8 s, 200 m: docs/calibration.md) against the real windows of the disjoint set. Prints, per
candidate, every statistic's relative error and the worst; writes the whole table as JSON with
`--out`. Needs `target/release/scenecast` (cargo build --release).
"""
import argparse
import concurrent.futures as cf
import json
import os
import re
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BIN = os.path.join(ROOT, "target", "release", "scenecast")
WINDOW = ["--window-s", "8", "--window-m", "200"]
# The statistics docs/calibration.md asks to match (key, index or None, label).
KEYS = [("lane_changes_per_vkm", None, "LC/vkm")] + \
    [("lc_duration_q", i, f"dur{q}") for i, q in enumerate((25, 50, 75))] + \
    [("lc_peak_lateral_q", i, f"peak{q}") for i, q in enumerate((25, 50, 75))] + \
    [("speed_q", i, f"v{q}") for i, q in enumerate((5, 25, 50, 75, 95))] + \
    [("headway_q", i, f"hw{q}") for i, q in enumerate((10, 25, 50, 75))]


def stats(files, window):
    r = subprocess.run([BIN, "stats", *files, *window], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"scenecast stats failed:\n{r.stderr}")
    return json.loads(r.stdout)


def disjoint_windows(real):
    """The windows the real data's README marks as the disjoint set."""
    rows = open(os.path.join(real, "README.md")).read().splitlines()
    names = [r.split("|")[1].strip() for r in rows if re.match(r"\|\s*USA_\S+\.csv", r) and r.rstrip().endswith("yes |")]
    if not names:
        sys.exit(f"no disjoint windows listed in {real}/README.md")
    return [os.path.join(real, n) for n in names]


def value(s, key, i):
    return s[key] if i is None else s[key][i]


def simulate(cand, seed, minutes, work):
    out = os.path.join(work, f"{cand['name']}_s{seed}")
    cmd = [sys.executable, os.path.join(HERE, "generate.py"), "--minutes", str(minutes), "--seed", str(seed),
           "--out", out, "--params", json.dumps(cand.get("params", {}))]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"generate.py failed for {cand['name']}:\n{r.stdout}\n{r.stderr}")
    return os.path.join(out, f"sumo_us101_s{seed}.csv")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real", required=True, help="folder of the real US-101 windows")
    ap.add_argument("--candidates", required=True, help="JSON list of {name, params}")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[3])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", help="write the table as JSON here")
    args = ap.parse_args()
    real = stats(disjoint_windows(args.real), [])
    cands = json.load(open(args.candidates))
    with tempfile.TemporaryDirectory() as work, cf.ThreadPoolExecutor(args.jobs) as pool:
        jobs = {c["name"]: [pool.submit(simulate, c, s, args.minutes, work) for s in args.seeds] for c in cands}
        results = []
        print("candidate".ljust(18) + " worst  " + " ".join(label.rjust(7) for _, _, label in KEYS))
        print("real".ljust(18) + "        " + " ".join(f"{value(real, k, i):7.2f}" for k, i, _ in KEYS))
        for c in cands:
            sim = stats([j.result() for j in jobs[c["name"]]], WINDOW)
            errs = [(value(sim, k, i) - value(real, k, i)) / value(real, k, i) for k, i, _ in KEYS]
            worst = max(abs(e) for e in errs)
            results.append({"name": c["name"], "params": c.get("params", {}), "sim": sim,
                            "relative_error": dict(zip((label for _, _, label in KEYS), errs)), "worst": worst})
            print(c["name"][:18].ljust(18) + f" {worst:5.0%}  " + " ".join(f"{e:+7.0%}" for e in errs), flush=True)
            print("".ljust(26) + " ".join(f"{value(sim, k, i):7.2f}" for k, i, _ in KEYS), flush=True)
    if args.out:
        json.dump({"real": real, "window": WINDOW, "minutes": args.minutes, "seeds": args.seeds,
                   "candidates": results}, open(args.out, "w"), indent=1)


if __name__ == "__main__":
    main()
