#!/usr/bin/env bash
# How results/hopper-100k was made (2-core machine, no GPU, session 9): the experiment runner,
# two runs at a time with one libtorch thread each (about 15 min per pair of 100k-step runs).
set -euo pipefail
B=~/.cache/selftransfer/exp-bin/s9     # a copy of target/release/selftransfer at 51ce1dc
$B experiment experiments/hopper-100k.toml --jobs 2            # runs/experiments/hopper-100k (run first with seeds 0-2, then resumed with 0-4)
$B plot runs/experiments/hopper-100k --out results/hopper-100k --window 10 --baseline sac
# 10 deterministic evaluation episodes (seeds 100-109) of every final actor.
for run in runs/experiments/hopper-100k/hopper/*/seed*; do
  echo "$run $($B eval --env hopper --checkpoint "$run/actor.st" --episodes 10 --seed 100 --deterministic --json)"
done > results/hopper-100k/eval.txt
cp runs/experiments/hopper-100k/manifest.json results/hopper-100k/manifest.json
# The spread of the executed actions against the learner's own samples (policy example).
cargo build --release -p selftransfer-policy --example action_spread
X=~/.cache/selftransfer/target/release/examples/action_spread
for s in 0 1 2 3 4; do
  R=runs/experiments/hopper-100k/hopper/st-pi_I200/seed$s
  $B eval --env hopper --checkpoint $R/actor.st --episodes 2 --seed 100 --deterministic --trace /tmp/tr$s.csv --json > /dev/null
  echo "seed$s $($X $R/checkpoints/step-0000100000/advisor.st $R/actor.st /tmp/tr$s.csv 15 10 200)"
done > results/hopper-100k/spread.txt
