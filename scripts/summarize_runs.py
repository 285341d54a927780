#!/usr/bin/env python3
"""Summarises training runs: per seed, the mean return of the last 10 training episodes and of
the deterministic evaluation (RUN-eval.json); per method, the mean over seeds with a 95%
Student-t confidence interval. Standard library only.

usage: scripts/summarize_runs.py RUN_DIR...   (run folders named <anything>-<method>-s<seed>)
"""
import csv, json, math, re, statistics, sys
from collections import defaultdict

# Two-sided 95% critical values of Student's t, by degrees of freedom.
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
       9: 2.262, 10: 2.228, 15: 2.131, 20: 2.086, 30: 2.042}

def t95(df):
    return T95.get(df) or T95[max(k for k in T95 if k <= df)]

def ci(xs):
    m = statistics.mean(xs)
    if len(xs) < 2:
        return m, float("nan")
    xs = [x for x in xs if not math.isnan(x)]
    m = statistics.mean(xs) if xs else float("nan")
    if len(xs) < 2:
        return m, float("nan")
    return m, t95(len(xs) - 1) * statistics.stdev(xs) / math.sqrt(len(xs))

groups = defaultdict(list)
print("| run | seed | episodes | last-10 training return | deterministic eval (10 ep.) | wall s |")
print("|---|---|---|---|---|---|")
for run in sorted(sys.argv[1:]):
    m = re.search(r"-(sac|st-pi|st-gauss|st-min|st-ppr|dpd)-s(\d+)$", run.rstrip("/"))
    if not m:
        continue
    method, seed = m.group(1), int(m.group(2))
    with open(f"{run}/metrics.csv") as f:
        rows = list(csv.DictReader(f))
    last10 = statistics.mean(float(r["return"]) for r in rows[-10:])
    try:
        with open(f"{run}-eval.json") as f:
            ev = json.load(f)["mean_return"]
    except FileNotFoundError:
        ev = float("nan")
    groups[method].append((last10, ev))
    print(f"| {run} | {seed} | {len(rows)} | {last10:.1f} | {ev:.1f} | {float(rows[-1]['wall_s']):.0f} |")
print()
print("| method | seeds | last-10 training return, mean +- 95% CI | deterministic eval, mean +- 95% CI |")
print("|---|---|---|---|")
for method, vals in sorted(groups.items()):
    tm, th = ci([v[0] for v in vals])
    em, eh = ci([v[1] for v in vals])
    print(f"| {method} | {len(vals)} | {tm:.1f} +- {th:.1f} | {em:.1f} +- {eh:.1f} |")
