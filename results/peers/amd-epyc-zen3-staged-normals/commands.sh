#!/usr/bin/env bash
# How the files of this folder were made (README.md), on the machine of machine.txt, with the
# grid's training runs stopped (SIGSTOP) for the duration of each comparison.
#   base:   the release build of 55195ff (a66993b's kernel)
#   staged: the same tree with the AVX2 build's normals made in three passes (the commit that
#           adds this folder)
set -euo pipefail
# bench-intersect-*.jsonl: 1 warm-up then 20 alternating runs of each, pinned to cpu 1,
# timed as whole processes too; each line is one run's `sampled` / `min` figure.
for i in $(seq 0 20); do
  taskset -c 1 ./selftransfer-staged bench intersect --act-dims 8 --queries 20000 >> bench-intersect-staged.jsonl
  taskset -c 1 ./selftransfer-base bench intersect --act-dims 8 --queries 20000 >> bench-intersect-base.jsonl
done
# kernel-ab-*.jsonl: a harness of the same query as `bench intersect` (N = 4096, d = 8, the
# learner's means 0.1 k and log-std -0.5, the advisor's means 0.1 k + 0.3 and log-std -0.7),
# calling `selftransfer_policy::intersection::intersect` 5,000 times per run for `sampled` and
# then `min`, the builds in rotating order each round: 40 rounds of base against staged, 10
# rounds each of staged against the variants that were not kept (README.md).
