#!/usr/bin/env bash
# How the grid of results/halfcheetah-300k is made (PLAN.md), session after session: a copy of
# the release binary (so that a rebuild cannot replace it under a running grid), two runs at a
# time with one libtorch thread each. A run folder holding summary.json is done; an interrupted
# run resumes from its last checkpoint on the same machine, or starts again on a new one.
# SELFTRANSFER_GEMM=mkl keeps every run's f32 products on MKL, as in the grid's first runs
# (auto would move the large ones to oneDNN on AMD CPUs with AVX-512).
set -euo pipefail
cp ~/.cache/selftransfer/target/release/selftransfer /tmp/selftransfer-grid
SELFTRANSFER_GEMM=mkl /tmp/selftransfer-grid experiment experiments/halfcheetah-300k.toml --out results/halfcheetah-300k --jobs 2
# The analysis of PLAN.md: scores (mean of the last three evaluations), the two comparisons
# paired by seed (Holm across them), Figures 1-4, the intersection diagnostics.
/tmp/selftransfer-grid plot results/halfcheetah-300k --out results/halfcheetah-300k/figures \
  --compare st-pi_I20_N4096:sac --compare st-pi_I20_N4096:st-reset_I20
