#!/usr/bin/env bash
# How results/pendulum-st was made (2-core machine, no GPU, session 9): the experiment runner,
# two runs at a time with one libtorch thread each, on the session-9 kernel (xoshiro128+ lanes)
# and the hand-written SAC gradients.
set -euo pipefail
B=~/.cache/selftransfer/exp-bin/s9     # a copy of target/release/selftransfer at 51ce1dc
$B experiment experiments/pendulum-st.toml --jobs 2            # runs/experiments/pendulum-st
$B plot runs/experiments/pendulum-st --out results/pendulum-st --window 5 --baseline sac
# 10 deterministic evaluation episodes of every final actor.
for run in runs/experiments/pendulum-st/pendulum/*/seed*; do
  echo "$run $($B eval --env pendulum --checkpoint "$run/actor.st" --episodes 10 --seed 100 --deterministic --json)"
done > results/pendulum-st/eval.txt
cp runs/experiments/pendulum-st/manifest.json results/pendulum-st/manifest.json
# The cost of the intersection per training step: 3,000-step runs, alone on the machine, one
# thread, alternating; st-pi with I = 2 intersects from step 401 on.
for r in 1 2 3; do for m in sac st-pi; do
  $B train --env pendulum --method $m --advisor-episodes 2 --preset sb3 --seed $r --steps 3000 \
    --threads 1 --out /tmp/cost/$m-$r --json 2>/dev/null | tail -1 | python3 -c "
import sys, json; d = json.loads(sys.stdin.read())
print('$m $r', {k: v for k, v in d.items() if any(t in k for t in ('sec', 'wall', 'steps', 'return'))})"
done; done > results/pendulum-st/cost.txt
