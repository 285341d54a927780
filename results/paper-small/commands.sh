#!/usr/bin/env bash
# How results/paper-small was made (2-core AMD EPYC machine, no GPU, session 4): the experiment
# runner, two runs at a time with one libtorch thread each, sharing the machine with builds and
# tests part of the time (so wall times compare only between runs that ran side by side).
set -euo pipefail
B=~/.cache/selftransfer/target/release/selftransfer
$B experiment experiments/paper-small.toml --jobs 2          # runs/experiments/paper-small
$B plot runs/experiments/paper-small --out results/paper-small
cp runs/experiments/paper-small/manifest.json results/paper-small/manifest.json
