#!/usr/bin/env bash
# How results/pendulum-bf16 was made (session 5, 2-core Intel Xeon with AMX, no GPU, commit
# b8ec2c2). Two runs at a time; a release build ran beside the first pair for ~1.5 min.
set -euo pipefail
B=~/.cache/selftransfer/target/release/selftransfer
$B experiment experiments/pendulum-bf16.toml --jobs 2 --out runs/experiments/pendulum-bf16
$B plot runs/experiments/pendulum-bf16 --baseline sac --out results/pendulum-bf16
cp runs/experiments/pendulum-bf16/manifest.json results/pendulum-bf16/manifest.json
