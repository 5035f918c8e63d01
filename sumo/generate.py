#!/usr/bin/env python3
"""Simulated highway traffic with SUMO, converted to the NGSIM CSV format.

    python3 sumo/generate.py --minutes 30 --seed 1 --out data/sumo
    python3 sumo/generate.py --scenario freeway --lanes 4 --lane-width 3.75 --speed-limit 33 \
        --demand 4800 --minutes 10 --seed 2 --out data/sumo-freeway

writes <out>/sumo_<scenario>_s<seed>.csv (NGSIM columns, feet) and .road.json beside it, so that
`scenecast prepare` reads simulated and real traffic with one reader. Scenarios:
- `us101` (default, the training data): follows the NGSIM US-101 study area (us101.*.xml beside
  this file): 640 m, five mainline lanes, an auxiliary lane from the on-ramp to the off-ramp,
  a congested regime (docs/calibration.md).
- `freeway`: a straight road of `--lanes` lanes of `--lane-width` m, 300 m of approach, a 1 km
  study section and 300 m beyond, at `--speed-limit` m/s with `--demand` veh/h: free-flow
  traffic (trucks capped at 25 m/s). `--ramps` adds an on-ramp and an off-ramp joined by an
  auxiliary lane along the section (merging and exiting traffic, 10 % each).
SUMO runs the sublane model (lane changes are continuous in time) at 0.1 s steps with
heterogeneous drivers. Teleports are disabled; vehicles
involved in a collision are dropped from the output (and counted). `--wander` adds a lateral
wander inside the lane to lane-keeping drivers, as real drivers have (sumo/wander.py).
"""
import argparse
import csv
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET

from progress import Progress
import wander

HERE = os.path.dirname(os.path.abspath(__file__))
FT = 0.3048

# Driver and vehicle types: (id, probability, attributes). Calibrated against the real US-101
# windows (docs/calibration.md, sumo/calibrate.py): lateral speeds differ per type (0.4-1.9 m/s,
# the real peaks' spread), lanes are held "nice"ly (not all at the centre line), lateral
# acceleration 2 m/s^2.
_LATERAL = dict(latAlignment="nice", lcAccelLat="2.0")
VTYPES = [
    ("normal", 0.30, dict(length="4.6", width="1.85", accel="2.0", decel="4.5", sigma="0.5", tau="0.9",
                          speedFactor="normc(1.0,0.1,0.7,1.3)", lcSpeedGain="0.35", lcCooperative="1.0",
                          lcAssertive="1.0", lcImpatience="0.2", maxSpeedLat="1.0", minGap="2.0", **_LATERAL)),
    ("gentle", 0.25, dict(length="4.6", width="1.85", accel="2.0", decel="4.5", sigma="0.5", tau="0.9",
                          speedFactor="normc(1.0,0.1,0.7,1.3)", lcSpeedGain="0.35", lcCooperative="1.0",
                          lcAssertive="1.0", lcImpatience="0.2", maxSpeedLat="0.6", minGap="2.0", **_LATERAL)),
    ("eager", 0.22, dict(length="4.5", width="1.8", accel="2.6", decel="4.5", sigma="0.35", tau="0.7",
                         speedFactor="normc(1.1,0.1,0.8,1.4)", lcSpeedGain="0.9", lcCooperative="0.6",
                         lcAssertive="1.6", lcImpatience="0.6", maxSpeedLat="1.9", minGap="1.5", **_LATERAL)),
    ("calm", 0.17, dict(length="4.8", width="1.9", accel="1.6", decel="4.0", sigma="0.7", tau="1.4",
                        speedFactor="normc(0.92,0.08,0.7,1.2)", lcSpeedGain="0.25", lcKeepRight="1.5",
                        lcAssertive="0.8", maxSpeedLat="0.45", minGap="2.5", **_LATERAL)),
    ("truck", 0.06, dict(vClass="truck", length="13.0", width="2.5", accel="1.0", decel="3.5", sigma="0.5",
                         tau="1.6", speedFactor="normc(0.85,0.05,0.7,1.0)", lcSpeedGain="0.3",
                         maxSpeedLat="0.4", minGap="3.0", **_LATERAL)),
]

# Demand (veh/h) per route; the downstream edge is slower, which backs traffic up into the
# study area as the real bottleneck does.
ROUTES = [
    ("through", "approach study down", 6000),
    ("exit", "approach study offramp", 350),
    ("merge", "onramp study down", 450),
    ("ramp_to_ramp", "onramp study offramp", 50),
]
DOWNSTREAM_SPEED = 13.0
# Speed limit of approach and study section (m/s). The real windows are congested (median
# 14 m/s); a short simulation of a 1.6 km road does not build that queue by itself, so the
# section's limit is set where the congested regime lives (docs/calibration.md). Knife-edge:
# at 16.5 with the waves below the section jams for good (calibrate.py run N2).
SECTION_SPEED = 17.0
# Stop-and-go: every WAVE_PERIOD s the downstream edge slows to WAVE_SPEED for WAVE_DURATION s (a
# variable speed sign standing for a disturbance further down the road); the wave it starts
# travels back through the study area. None = off.
WAVE_PERIOD, WAVE_DURATION, WAVE_SPEED = 150.0, 35.0, 2.0


def run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        sys.exit(f"{cmd[0]} failed:\n{r.stdout}\n{r.stderr}")
    return r


STEP = re.compile(rb"Step #(\d+(?:\.\d+)?)")


def run_sumo(cmd, seconds):
    """SUMO, with its step log (every 10 simulated seconds) shown as progress."""
    with tempfile.TemporaryFile() as err, Progress("sumo", seconds, unit="sim s") as progress:
        # stdbuf: SUMO would otherwise hold its step log in a pipe buffer until it exits.
        unbuffered = ["stdbuf", "-o0"] if shutil.which("stdbuf") else []
        with subprocess.Popen([*unbuffered, *cmd, "--step-log.period", "100"], stdout=subprocess.PIPE,
                              stderr=err) as p:
            pending = b""
            for chunk in iter(lambda: p.stdout.read1(4096), b""):
                *lines, pending = re.split(rb"[\r\n]", pending + chunk)
                for line in lines:
                    m = STEP.search(line)
                    if m:
                        progress.update_to(float(m.group(1)))
        if p.returncode != 0:
            err.seek(0)
            sys.exit(f"sumo failed:\n{err.read().decode(errors='replace')}")
        progress.update_to(seconds)


def build_freeway_net(work, lanes, width, speed, ramps):
    """A straight road: approach, study section, downstream. With `ramps`, an on-ramp joins at the
    start of the study section as an extra right lane that leaves as the off-ramp at its end (a
    weaving section, as on US-101): vehicles from the ramp must merge left within 1 km, exiting
    ones move right into it."""
    nod = os.path.join(work, "freeway.nod.xml")
    edg = os.path.join(work, "freeway.edg.xml")
    con = os.path.join(work, "freeway.con.xml")
    nodes = [("a", 0.0, 0.0), ("b", 300.0, 0.0), ("c", 1300.0, 0.0), ("d", 1600.0, 0.0)]
    edges = [("approach", "a", "b", lanes, speed), ("study", "b", "c", lanes + ramps, speed),
             ("down", "c", "d", lanes, speed)]
    if ramps:
        nodes += [("r1", 50.0, -40.0), ("r2", 1550.0, -40.0)]
        ramp_speed = round(0.7 * speed, 1)
        edges += [("onramp", "r1", "b", 1, ramp_speed), ("offramp", "c", "r2", 1, ramp_speed)]
    with open(nod, "w") as f:
        f.write("<nodes>\n")
        for nid, x, y in nodes:
            f.write(f'  <node id="{nid}" x="{x}" y="{y}"/>\n')
        f.write("</nodes>\n")
    with open(edg, "w") as f:
        f.write("<edges>\n")
        for eid, a, b, n, v in edges:
            f.write(f'  <edge id="{eid}" from="{a}" to="{b}" numLanes="{n}" speed="{v}" width="{width}"/>\n')
        f.write("</edges>\n")
    with open(con, "w") as f:
        # SUMO's lane 0 is the rightmost: with ramps the study section's lane 0 is the auxiliary lane.
        f.write("<connections>\n")
        for k in range(lanes):
            f.write(f'  <connection from="approach" to="study" fromLane="{k}" toLane="{k + ramps}"/>\n')
            f.write(f'  <connection from="study" to="down" fromLane="{k + ramps}" toLane="{k}"/>\n')
        if ramps:
            f.write('  <connection from="onramp" to="study" fromLane="0" toLane="0"/>\n')
            f.write('  <connection from="study" to="offramp" fromLane="0" toLane="0"/>\n')
        f.write("</connections>\n")
    net = os.path.join(work, "freeway.net.xml")
    run(["netconvert", "--node-files", nod, "--edge-files", edg, "--connection-files", con,
         "--no-turnarounds", "true", "-o", net])
    return net


def freeway_routes(demand, ramps):
    """Through traffic, and with ramps 10 % of it entering from the on-ramp and 10 % leaving by the
    off-ramp (1 % ramp to ramp), as the US-101 scenario's shares."""
    if not ramps:
        return [("through", "approach study down", demand)]
    return [("through", "approach study down", 0.81 * demand), ("exit", "approach study offramp", 0.09 * demand),
            ("merge", "onramp study down", 0.09 * demand), ("ramp_to_ramp", "onramp study offramp", 0.01 * demand)]


def apply_params(params):
    """Overrides of the US-101 scenario's parameters, for calibration (sumo/calibrate.py): a JSON
    object with any of `types` ({type id or "*": {vType attribute: value}}), `routes`
    ({route id: veh/h}), `section_speed`, `downstream_speed` (m/s)."""
    global SECTION_SPEED, DOWNSTREAM_SPEED, WAVE_PERIOD, WAVE_DURATION, WAVE_SPEED
    unknown = set(params) - {"types", "routes", "section_speed", "downstream_speed", "wave_period",
                             "wave_duration", "wave_speed"}
    if unknown:
        sys.exit(f"unknown parameters: {sorted(unknown)}")
    # A new type copies an existing one ("like"); "probability" re-weights a type (the weights
    # need not sum to 1: SUMO normalises them).
    for vid, attrs in params.get("types", {}).items():
        ids = {v for v, _, _ in VTYPES}
        attrs = dict(attrs)
        like = attrs.pop("like", None)
        probability = attrs.pop("probability", None)
        if vid == "*" and probability is not None:
            sys.exit('"probability" re-weights one type, not "*"')
        if vid not in ids and vid != "*":
            if like not in ids:
                sys.exit(f"unknown vehicle type {vid!r} (a new one needs \"like\": one of {sorted(ids)})")
            base = next(x for x in VTYPES if x[0] == like)
            VTYPES.append((vid, base[1], dict(base[2])))
        for k, (v, p, a) in enumerate(VTYPES):
            if vid in ("*", v):
                a.update({n: str(x) for n, x in attrs.items()})
                if probability is not None:
                    VTYPES[k] = (v, float(probability), a)
    routes = dict((r, (e, d)) for r, e, d in ROUTES)
    for rid, vph in params.get("routes", {}).items():
        if rid not in routes:
            sys.exit(f"unknown route {rid!r}; routes: {sorted(routes)}")
        routes[rid] = (routes[rid][0], float(vph))
    ROUTES[:] = [(r, e, d) for r, (e, d) in routes.items()]
    SECTION_SPEED = float(params.get("section_speed", SECTION_SPEED))
    DOWNSTREAM_SPEED = float(params.get("downstream_speed", DOWNSTREAM_SPEED))
    WAVE_PERIOD = params.get("wave_period", WAVE_PERIOD)
    WAVE_DURATION = float(params.get("wave_duration", WAVE_DURATION))
    WAVE_SPEED = float(params.get("wave_speed", WAVE_SPEED))


def write_waves(path, net, seconds):
    """The variable speed sign on the downstream edge (WAVE_*), or None when waves are off."""
    if WAVE_PERIOD is None:
        return None
    lanes = [l.get("id") for e in ET.parse(net).getroot().iter("edge") if e.get("id") == "down"
             for l in e.iter("lane")]
    with open(path, "w") as f:
        f.write(f'<additional>\n  <variableSpeedSign id="waves" lanes="{" ".join(lanes)}">\n')
        t = float(WAVE_PERIOD)
        while t < seconds:
            f.write(f'    <step time="{t - WAVE_DURATION:.1f}" speed="{WAVE_SPEED}"/>\n')
            f.write(f'    <step time="{t:.1f}" speed="{DOWNSTREAM_SPEED}"/>\n')
            t += float(WAVE_PERIOD)
        f.write("  </variableSpeedSign>\n</additional>\n")
    return path


def build_net(work):
    net = os.path.join(work, "us101.net.xml")
    run(["netconvert", "--node-files", os.path.join(HERE, "us101.nod.xml"),
         "--edge-files", os.path.join(HERE, "us101.edg.xml"),
         "--connection-files", os.path.join(HERE, "us101.con.xml"),
         "--no-turnarounds", "true", "-o", net])
    tree = ET.parse(net)
    speeds = {"down": DOWNSTREAM_SPEED, "approach": SECTION_SPEED, "study": SECTION_SPEED}
    for e in tree.getroot().iter("edge"):
        if e.get("id") in speeds:
            for lane in e.iter("lane"):
                lane.set("speed", str(speeds[e.get("id")]))
    tree.write(net)
    return net


def write_routes(path, seconds, routes=ROUTES, vtypes=VTYPES):
    with open(path, "w") as f:
        f.write("<routes>\n  <vTypeDistribution id=\"mix\">\n")
        for vid, p, attrs in vtypes:
            a = " ".join(f'{k}="{v}"' for k, v in attrs.items())
            f.write(f'    <vType id="{vid}" probability="{p}" laneChangeModel="SL2015" {a}/>\n')
        f.write("  </vTypeDistribution>\n")
        for rid, edges, vph in routes:
            f.write(f'  <route id="{rid}" edges="{edges}"/>\n')
        for rid, _, vph in routes:
            f.write(f'  <flow id="{rid}" route="{rid}" type="mix" begin="0" end="{seconds}" '
                    f'vehsPerHour="{vph}" departLane="best" departSpeed="max" departPos="base"/>\n')
        f.write("</routes>\n")


def study_geometry(net):
    root = ET.parse(net).getroot()
    for e in root.iter("edge"):
        if e.get("id") == "study":
            lanes = sorted(e.iter("lane"), key=lambda l: int(l.get("index")))
            pts = [[tuple(map(float, p.split(","))) for p in l.get("shape").split()] for l in lanes]
            widths = [float(l.get("width")) for l in lanes]
            x0, x1 = pts[0][0][0], pts[0][-1][0]
            centres = [p[0][1] for p in pts]  # lane 0 (right) first
            return x0, x1, centres, widths
    sys.exit("no study edge")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="recorded minutes after warm-up")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--warmup", type=float, default=180.0, help="seconds simulated before recording")
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenario", choices=["us101", "freeway"], default="us101")
    ap.add_argument("--lanes", type=int, default=4, help="freeway: lanes")
    ap.add_argument("--lane-width", type=float, default=3.75, help="freeway: lane width (m)")
    ap.add_argument("--speed-limit", type=float, default=33.0, help="freeway: speed limit (m/s)")
    ap.add_argument("--demand", type=float, default=4800.0, help="freeway: veh/h over all lanes")
    ap.add_argument("--ramps", action="store_true",
                    help="freeway: an on-ramp and an off-ramp joined by an auxiliary lane along the section")
    ap.add_argument("--params", help="us101: JSON overrides of the scenario's parameters (calibration)")
    ap.add_argument("--wander", action="store_true",
                    help="add the lane-keeping drivers' lateral wander of sumo/wander.py (measured, not used for "
                         "the bundled models: docs/calibration.md)")
    args = ap.parse_args()
    if args.params:
        if args.scenario != "us101":
            sys.exit("--params applies to the us101 scenario")
        apply_params(json.loads(args.params))
    os.makedirs(args.out, exist_ok=True)
    total = args.warmup + 60.0 * args.minutes
    with tempfile.TemporaryDirectory() as work:
        routes = os.path.join(work, "routes.rou.xml")
        if args.scenario == "us101":
            net = build_net(work)
            write_routes(routes, total)
        else:
            net = build_freeway_net(work, args.lanes, args.lane_width, args.speed_limit, int(args.ramps))
            # Trucks are capped below the limit, as on most free-flowing motorways.
            vtypes = [(v, p, dict(a, maxSpeed="25.0") if v == "truck" else a) for v, p, a in VTYPES]
            write_routes(routes, total, freeway_routes(args.demand, args.ramps), vtypes)
        fcd = os.path.join(work, "fcd.xml")
        coll = os.path.join(work, "collisions.xml")
        stats = os.path.join(work, "stats.xml")
        waves = write_waves(os.path.join(work, "waves.add.xml"), net, total) if args.scenario == "us101" else None
        run_sumo(["sumo", "-n", net, "-r", routes, *(["-a", waves] if waves else []),
                  "--step-length", "0.1", "--lateral-resolution", "0.4",
                  "--seed", str(args.seed), "--begin", "0", "--end", str(total),
                  "--time-to-teleport", "-1", "--collision.action", "warn", "--collision-output", coll,
                  "--collision.mingap-factor", "0", "--statistic-output", stats,
                  "--fcd-output", fcd, "--fcd-output.acceleration", "true",
                  "--device.fcd.begin", str(args.warmup), "--no-warnings", "true"], total)
        x0, x1, centres, widths = study_geometry(net)
        left_edge = centres[-1] + widths[-1] / 2
        # Markings left to right, in the NGSIM frame (Local_X from the left edge).
        marks = [0.0] + [left_edge - (centres[i] - widths[i] / 2) for i in range(len(centres) - 1, -1, -1)]
        collided = set()
        for c in ET.parse(coll).getroot().iter("collision"):
            collided.add(c.get("collider"))
            collided.add(c.get("victim"))
        teleports = 0
        for t in ET.parse(stats).getroot().iter("teleports"):
            teleports = int(t.get("total", "0"))
        types = {vid: attrs for vid, _, attrs in VTYPES}
        ids = {}
        rows = {}
        n_lanes = len(centres)
        recorded = total - args.warmup
        convert = Progress("convert", recorded, unit="sim s")
        for _, el in ET.iterparse(fcd, events=("end",)):
            if el.tag != "timestep":
                continue
            frame = round((float(el.get("time")) - args.warmup) * 10)
            if frame % 100 == 0:
                convert.update_to(frame / 10)
            for v in el.iter("vehicle"):
                lane = v.get("lane", "")
                vid = v.get("id")
                if not lane.startswith("study_") or vid in collided:
                    continue
                x, y = float(v.get("x")), float(v.get("y"))
                if not (x0 <= x <= x1):
                    continue
                num = ids.setdefault(vid, len(ids) + 1)
                t = types[v.get("type")]
                rows.setdefault(num, []).append((frame, left_edge - y, x - x0, float(t["length"]), float(t["width"]),
                                                 3 if t.get("vClass") == "truck" else 2, float(v.get("speed")),
                                                 float(v.get("acceleration", "0")),
                                                 n_lanes - int(lane.split("_")[1])))
            el.clear()
        convert.update_to(recorded)
        convert.close()
    name = f"sumo_{args.scenario}_s{args.seed}"
    path = os.path.join(args.out, name + ".csv")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
                    "Global_Y", "v_length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
                    "Following", "Space_Headway", "Time_Headway"])
        for num in sorted(rows):
            r = rows[num]
            for (frame, lx, ly, ln, wd, cls, sp, acc, lane) in r:
                w.writerow([num, frame, len(r), frame * 100, f"{lx / FT:.3f}", f"{ly / FT:.3f}", f"{lx / FT:.3f}",
                            f"{ly / FT:.3f}", f"{ln / FT:.2f}", f"{wd / FT:.2f}", cls, f"{sp / FT:.3f}",
                            f"{acc / FT:.3f}", lane, 0, 0, "0.000", "0.000"])
    with open(os.path.join(args.out, name + ".road.json"), "w") as f:
        json.dump({"lane_markings_ft": [round(m / FT, 3) for m in marks],
                   "source": f"SUMO {name}: sumo/generate.py --minutes {args.minutes} --seed {args.seed}"
                             + (f" --params '{args.params}'" if args.params else "")
                             + (" --wander" if args.wander else "")
                             + ("" if args.scenario == "us101" else
                                f" --scenario {args.scenario} --lanes {args.lanes} --lane-width {args.lane_width}"
                                f" --speed-limit {args.speed_limit} --demand {args.demand}"
                                + (" --ramps" if args.ramps else "")),
                   "notes": "Lane 6 is the auxiliary lane (on-ramp to off-ramp)." if args.scenario == "us101"
                            else f"Straight road; lane {n_lanes} is the auxiliary lane (on-ramp to off-ramp)."
                            if args.ramps else "Straight road, no ramps.",
                   "collided_vehicles_dropped": len(collided), "teleports": teleports}, f, indent=1)
    if args.wander:
        wander.apply_file(path, args.seed)
    print(f"{path}: {len(rows)} vehicles, {sum(len(r) for r in rows.values())} rows; "
          f"{len(collided)} collided vehicles dropped, {teleports} teleports")


if __name__ == "__main__":
    main()
