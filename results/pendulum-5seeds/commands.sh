#!/usr/bin/env bash
# How results/pendulum-5seeds was made (2-core machine, no GPU): the experiment runner, two runs
# at a time with one libtorch thread each, sharing the machine with builds and tests part of
# the time (so wall times compare only between runs that ran side by side).
set -euo pipefail
B=~/.cache/selftransfer/target/release/selftransfer
$B experiment experiments/pendulum.toml --jobs 2            # runs/experiments/pendulum
$B plot runs/experiments/pendulum --out results/pendulum-5seeds --window 5
# 10 deterministic evaluation episodes of every final actor (dpd: both learners).
for run in runs/experiments/pendulum/pendulum/*/seed*; do
  for actor in "$run" "$run"/learner-0 "$run"/learner-1; do
    [ -f "$actor/actor.st" ] || continue
    echo "$actor $($B eval --env pendulum --checkpoint "$actor/actor.st" --episodes 10 --seed 100 --deterministic --json)"
  done
done > results/pendulum-5seeds/eval.txt
cp runs/experiments/pendulum/manifest.json results/pendulum-5seeds/manifest.json
# Per method: mean +- 95% Student-t interval over seeds of the deterministic evaluation
# (dpd: the better of its two learners per seed). (Training steps/s are not compared here:
# the runs shared the machine with builds and tests unevenly.)
python3 - <<'PY' > results/pendulum-5seeds/eval.md
import collections, json, math, statistics
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365}
evals = collections.defaultdict(dict)
for line in open("results/pendulum-5seeds/eval.txt"):
    path, js = line.split(" ", 1)
    parts = path.split("/")
    method, seed = parts[4], parts[5]
    r = json.loads(js)["mean_return"]
    evals[method][seed] = max(r, evals[method].get(seed, -math.inf))
def ci(xs):
    m = statistics.mean(xs)
    h = T95[len(xs) - 1] * statistics.stdev(xs) / math.sqrt(len(xs)) if len(xs) > 1 else float("nan")
    return f"{m:.1f} ± {h:.1f}"
print("| method | seeds | deterministic eval return (10 episodes, seed 100) | per seed |")
print("|---|---|---|---|")
for method in sorted(evals):
    xs = [evals[method][s] for s in sorted(evals[method])]
    print(f"| {method} | {len(xs)} | {ci(xs)} | {', '.join(f'{x:.1f}' for x in xs)} |")
PY
