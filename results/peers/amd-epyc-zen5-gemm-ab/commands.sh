#!/usr/bin/env bash
# How this folder was made (2026-12-25, AMD EPYC Zen 5 VM, nothing else running): the release
# build of 1fd16e2, the f32 products' libraries in alternating rounds. `*.jsonl` hold one JSON
# line per run in the order they ran; machine.txt is `selftransfer machine`.
set -u
B=${B:-$HOME/.cache/selftransfer/target/release/selftransfer}
$B machine > machine.txt
$B bench peak > peak-1.jsonl
for r in 1 2 3 4 5; do
  for g in onednn rust-gemm mkl; do
    SELFTRANSFER_GEMM=$g $B bench sac --precision f32 --threads 2 >> sac2-$g.jsonl
    SELFTRANSFER_GEMM=$g $B bench sac --precision f32 --threads 1 --updates 500 >> sac1-$g.jsonl
  done
done
$B bench peak > peak-2.jsonl
out=$(mktemp -d)
for r in 1 2 3; do
  for cfg in sac:onednn sac:rust-gemm st-pi:rust-gemm; do
    m=${cfg%%:*}; g=${cfg##*:}
    SELFTRANSFER_GEMM=$g $B train --env hopper --method $m --advisor-episodes 20 --steps 3000 \
      --precision f32 --out "$out/$m-$g-$r" --json | grep '^{' | tail -1 >> train-$m-$g.jsonl
  done
done
# then: scripts/peers/compare --parts updates --rounds 5 (amd-epyc-zen5-rust-gemm-1fd16e2-*)
$B bench peak > peak-3.jsonl
