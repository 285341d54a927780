#!/usr/bin/env bash
# How results/pendulum-cluster was made (2-core machine, no GPU, session 4): one run at a time,
# beside the paper-small experiment (two runs), so wall times are those of a loaded machine.
set -euo pipefail
B=~/.cache/selftransfer/target/release/selftransfer
$B experiment experiments/pendulum-cluster.toml --jobs 1     # runs/experiments/pendulum-cluster
$B plot runs/experiments/pendulum-cluster --baseline st-pi --out results/pendulum-cluster
cp runs/experiments/pendulum-cluster/manifest.json results/pendulum-cluster/manifest.json
# Dual Policy Distillation in the cluster, one 20k-step Pendulum run (seed 0), to compare with
# the embedded dpd seed 0 of results/pendulum-5seeds.
$B cluster --env pendulum --method dpd --preset sb3 --seed 0 --steps 20000 --threads 1 \
  --actors 1 --json --out runs/dpd-cluster-s0 > results/pendulum-cluster/dpd-cluster-seed0.json
