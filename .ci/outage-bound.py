#!/usr/bin/env python3
"""Chance that a consistent estimator meets issue 6's forward-filter targets.

Reads the runs of `.ci/aided-acceptance OUT_DIR` (each run's report/summary.csv, the
full configuration's solution CSV with σ and its replay log) and, per outage, takes the
filter's own heading σ and horizontal σ at the end. For an estimator with those σ it
prints the probability of |heading| ≤ 0.02° and of a horizontal error ≤ 0.6 m at each
end, of meeting them at every end, and the distribution of the median end error
(Monte Carlo over independent Gaussian errors).

    .ci/outage-bound.py target/aided-acceptance
"""
import csv
import glob
import math
import os
import random
import re
import statistics
import sys

LABEL = "imu+vision+dmi+nhc"
root = sys.argv[1] if len(sys.argv) > 1 else "target/aided-acceptance"
rng = random.Random(1)


def end_sigmas(sol_csv, ends):
    """(σ_N, σ_E) [m] of the last epoch at or before each end time."""
    out, i, last = [], 0, None
    with open(sol_csv) as f:
        rows = csv.reader(f)
        head = next(rows)
        sn, se = head.index("sn_m"), head.index("se_m")
        for row in rows:
            t = float(row[0])
            while i < len(ends) and t > ends[i] + 1e-6:
                out.append(last)
                i += 1
            if i >= len(ends):
                break
            last = (float(row[sn]), float(row[se]))
    while len(out) < len(ends):
        out.append(last)
    return out


def p_horizontal(sn, se, limit, n=20000):
    return sum(math.hypot(rng.gauss(0, sn), rng.gauss(0, se)) <= limit for _ in range(n)) / n


outages = []
for rep in sorted(glob.glob(os.path.join(root, "*", "report", "summary.csv"))):
    run_dir = os.path.dirname(os.path.dirname(rep))
    row = {r["solution"]: r for r in csv.DictReader(open(rep))}.get(LABEL)
    if row is None or "start1_yaw_sigma_deg" not in row:
        print(f"{run_dir}: no {LABEL} row with heading σ (re-run georef eval)", file=sys.stderr)
        continue
    name = LABEL.replace(":", "-").replace("+", "-")
    log = open(os.path.join(run_dir, name + ".txt"), errors="replace").read()
    wins = sorted((float(a), float(b)) for a, b in re.findall(r"outage ([0-9.]+)–([0-9.]+) s", log))
    sig = end_sigmas(os.path.join(run_dir, name + ".csv"), [b for _, b in wins])
    for k, (sn, se) in enumerate(sig, start=1):
        s_yaw = float(row[f"end{k}_yaw_sigma_deg"])
        outages.append({
            "run": os.path.basename(run_dir), "k": k, "h": float(row[f"end{k}_h_m"]),
            "sn": sn, "se": se, "s_yaw0": float(row[f"start{k}_yaw_sigma_deg"]), "s_yaw": s_yaw,
            "p_yaw": math.erf(0.02 / (s_yaw * math.sqrt(2))), "p_h": p_horizontal(sn, se, 0.6),
        })

print(f"{'run':18} {'#':>2} {'end H':>7} {'σH':>6} {'σψ start':>9} {'σψ end':>7} {'P(|ψ|≤.02°)':>12} {'P(H≤.6 m)':>10}")
for o in outages:
    print(f"{o['run']:18} {o['k']:2d} {o['h']:7.3f} {math.hypot(o['sn'], o['se']):6.3f} "
          f"{o['s_yaw0']:9.4f} {o['s_yaw']:7.4f} {o['p_yaw']:12.2f} {o['p_h']:10.2f}")
if outages:
    p_yaw = math.prod(o["p_yaw"] for o in outages)
    p_h = math.prod(o["p_h"] for o in outages)
    meds = sorted(statistics.median(math.hypot(rng.gauss(0, o["sn"]), rng.gauss(0, o["se"]))
                                    for o in outages) for _ in range(20000))
    n = len(meds)
    print(f"{len(outages)} outages: P(every heading end ≤ 0.02°) = {p_yaw:.1e}, "
          f"P(every end ≤ 0.6 m) = {p_h:.1e}, P(median ≤ 0.3 m) = {sum(m <= 0.3 for m in meds) / n:.3f} "
          f"(median expected {sum(meds) / n:.3f} m, 5–95 % {meds[n // 20]:.3f}–{meds[19 * n // 20]:.3f}; "
          f"measured {statistics.median(o['h'] for o in outages):.3f} m)")
