#!/usr/bin/env bash
# How results/pendulum-bf16-zen5 was made (PLAN.md): the spec of results/pendulum-bf16 on an AMD
# EPYC of family 26 (Zen 5; AVX512-BF16, no AMX), two runs at a time, nothing else running; its
# f32 products ran on MKL, which SELFTRANSFER_GEMM=mkl keeps (auto is oneDNN there).
set -euo pipefail
B=~/.cache/selftransfer/target/release/selftransfer
SELFTRANSFER_GEMM=mkl $B experiment experiments/pendulum-bf16.toml --jobs 2 --out results/pendulum-bf16-zen5
$B plot results/pendulum-bf16-zen5 --baseline sac --out results/pendulum-bf16-zen5/figures
