#!/usr/bin/env bash
# How the grid of results/ant-300k is made (PLAN.md), after results/halfcheetah-300k's, session
# after session: a copy of the release binary (so that a rebuild cannot replace it under a
# running grid), two runs at a time with one libtorch thread each. A run folder holding
# summary.json is done; an interrupted run resumes from its last checkpoint on the same
# machine, or starts again on a new one. SELFTRANSFER_GEMM=mkl keeps every run's f32 products on
# MKL (auto would move them to the gemm crate on AMD CPUs with AVX-512).
set -euo pipefail
cp ~/.cache/selftransfer/target/release/selftransfer /tmp/selftransfer-grid
SELFTRANSFER_GEMM=mkl /tmp/selftransfer-grid experiment experiments/ant-300k.toml --out results/ant-300k --jobs 2
# The analysis of PLAN.md: scores (mean of the last three evaluations), the two comparisons
# paired by seed, Holm across the four comparisons of both envs (the comparisons are named by
# method, so that they match each env's I), Figures 1-4, the intersection diagnostics.
/tmp/selftransfer-grid plot results/ant-300k --out results/ant-300k/figures \
  --compare st-pi:sac --compare st-pi:st-reset --family results/halfcheetah-300k
