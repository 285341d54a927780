#!/usr/bin/env bash
# How results/sac-backward was made (session 8, 2-core Intel Xeon with AMX, no GPU, commit
# 186638d). Two runs at a time, one libtorch thread each; a release build ran beside the
# last pair for a few minutes.
set -euo pipefail
B=~/.cache/selftransfer/target/release/selftransfer
$B experiment experiments/sac-backward.toml --jobs 2 --out runs/experiments/sac-backward
$B plot runs/experiments/sac-backward --baseline sac-autograd --out results/sac-backward
cp runs/experiments/sac-backward/manifest.json results/sac-backward/manifest.json
# 10 deterministic evaluation episodes of each final actor
for m in sac-autograd sac-manual sac-manual-bf16; do
  for s in 0 1 2; do
    $B eval --env pendulum --checkpoint runs/experiments/sac-backward/pendulum/$m/seed$s \
      --episodes 10 --seed 100 --deterministic --json
  done
done
