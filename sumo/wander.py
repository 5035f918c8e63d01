"""Lateral wander of lane-keeping drivers, added to a simulated NGSIM-format file in place.

SUMO's drivers hold their lateral position while they keep a lane (|lateral speed| of keep
frames 0.00 / 0.06 m/s at the median / 90 %); real US-101 drivers wander inside the lane (0.10 /
0.48 m/s). docs/calibration.md ("Lane keeping") has the fit and its effect on trained models; the
bundled models are trained without it. Each vehicle gets its own smooth wander: a damped
oscillator driven by white noise (natural period PERIOD_S, damping ZETA), with a per-driver
amplitude (log-normal: calm and restless drivers), limited with a tanh so that it never takes
the centre within MARGIN_M of a lane mark it is not crossing. Near a mark (a lane change's
crossing) it fades to nothing, so crossing frames and lane-change counts stay SUMO's.

    python3 sumo/wander.py data/sumo/sumo_us101_s1.csv --seed 1   # what generate.py --wander does

Deterministic: the same file and seed give the same output, bit for bit.
"""
import argparse
import csv
import hashlib
import json
import math
import os

import numpy as np

FT = 0.3048
DT = 0.1
PERIOD_S = 8.0
ZETA = 0.7
# Lateral-speed scale of the median driver (m/s) and the log-normal spread of drivers around it:
# fitted so that the keep frames' |lateral speed| after `prepare`'s tracker matches the real
# windows' quantiles (docs/calibration.md, "Lane keeping").
SPEED_SD = 0.13
DRIVER_SPREAD = 0.8
MARGIN_M = 0.3


def vehicle_rng(seed, vehicle):
    h = hashlib.sha256(f"wander:{seed}:{vehicle}".encode()).digest()
    return np.random.default_rng(int.from_bytes(h[:8], "little"))


def wander(n, rng, speed_sd):
    """n steps of one driver's wander (m): a stationary damped oscillator, sd of its speed `speed_sd`."""
    omega = 2 * math.pi / PERIOD_S
    # White-noise strength that gives the stationary speed variance speed_sd^2 = q / (4 zeta omega).
    q = 4 * ZETA * omega * speed_sd ** 2
    w = rng.normal(0.0, speed_sd / omega)
    v = rng.normal(0.0, speed_sd)
    out = np.empty(n)
    noise = rng.normal(0.0, math.sqrt(q * DT), n)
    for k in range(n):
        v += DT * (-omega * omega * w - 2 * ZETA * omega * v) + noise[k]
        w += DT * v
        out[k] = w
    return out


def limited(x, w, marks):
    """The wander w at lateral positions x (m), kept MARGIN_M inside the lane x is in (a point on
    a marking is in the lane on its right, as `Road::lane_of` has it)."""
    i = np.clip(np.searchsorted(marks, x, side="right"), 1, len(marks) - 1)
    room_left = np.maximum(x - marks[i - 1] - MARGIN_M, 0.0)
    room_right = np.maximum(marks[i] - x - MARGIN_M, 0.0)
    room = np.where(w > 0, room_right, room_left)
    safe = np.maximum(room, 1e-9)
    return np.where(room > 0, room * np.tanh(w / safe), 0.0)


def apply_file(path, seed, speed_sd=SPEED_SD, spread=DRIVER_SPREAD):
    """Adds the wander to `path` (an NGSIM-format CSV with its `.road.json`) in place."""
    with open(os.path.splitext(path)[0] + ".road.json") as f:
        road = json.load(f)
    marks = np.array(road["lane_markings_ft"]) * FT
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    ci, cx, cg = head.index("Vehicle_ID"), head.index("Local_X"), head.index("Global_X")
    start = 0
    while start < len(body):
        vid = body[start][ci]
        end = start
        while end < len(body) and body[end][ci] == vid:
            end += 1
        rng = vehicle_rng(seed, vid)
        sd = speed_sd * math.exp(spread * rng.normal())
        x = np.array([float(r[cx]) for r in body[start:end]]) * FT
        nx = x + limited(x, wander(end - start, rng, sd), marks)
        for r, v in zip(body[start:end], nx):
            r[cx] = r[cg] = f"{v / FT:.3f}"
        start = end
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([head] + body)
    road["lateral_wander"] = {"speed_sd_m_s": speed_sd, "driver_spread": spread, "period_s": PERIOD_S,
                              "zeta": ZETA, "margin_m": MARGIN_M, "seed": seed}
    with open(os.path.splitext(path)[0] + ".road.json", "w") as f:
        json.dump(road, f, indent=1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("csv", nargs="+")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--speed-sd", type=float, default=SPEED_SD)
    ap.add_argument("--spread", type=float, default=DRIVER_SPREAD)
    args = ap.parse_args()
    for p in args.csv:
        apply_file(p, args.seed, args.speed_sd, args.spread)
        print(f"{p}: lateral wander added (speed sd {args.speed_sd} m/s, driver spread {args.spread})")


if __name__ == "__main__":
    main()
