#!/usr/bin/env bash
# How results/pendulum-cluster-s5 was made (session 5, 2-core Intel Xeon, no GPU, commit
# f7a0349: the one acting loop, the learner opening its trainer on the training thread, the
# advisor engine on one libtorch thread). Two runs at a time, nothing else running.
set -euo pipefail
B=~/.cache/selftransfer/target/release/selftransfer
$B experiment experiments/pendulum-cluster.toml --jobs 2 --out runs/experiments/pendulum-cluster-s5
$B plot runs/experiments/pendulum-cluster-s5 --baseline st-pi --out results/pendulum-cluster-s5
cp runs/experiments/pendulum-cluster-s5/manifest.json results/pendulum-cluster-s5/manifest.json
