#!/usr/bin/env bash
# How this folder was made (2026-12-25, AMD EPYC Zen 5 VM; the grid's two training runs frozen
# with SIGSTOP and nothing else running during each batch). Binaries: BEFORE is the release
# build of 714cc63; STEPS that of 0f6cc90's code (each network stepped by its own chain, the
# update's phases timed); PHASES an uncommitted build between them (the phases timed, the
# optimiser steps still after both chains); NEXT_FIRST an uncommitted variant of STEPS that ran
# the actor at s' before s (not kept). `*.jsonl` hold one JSON line per run in the order they
# ran; machine.txt is `selftransfer machine`. pairs.csv lists the 28 before/steps pairs,
# batch 1's included (its raw lines were overwritten by batch 2 and are not kept: the rates in
# pairs.csv are the ones the runs printed).
set -eu
# The phases of an update (phases-*): bench peak before each round.
for r in 1 2 3; do
  $PHASES bench peak >> phases-peak.jsonl
  $PHASES bench sac --precision f32 --threads 2 >> phases-sac2.jsonl
  $PHASES bench sac --precision f32 --threads 1 >> phases-sac1.jsonl
  $PHASES bench sac --precision f32 --threads 2 --chains serial >> phases-sac2-serial.jsonl
done
# Batches 1 (5 pairs) and 2 (10 pairs): before, then steps.
for r in $(seq 10); do
  $BEFORE bench sac --precision f32 --threads 2 >> ab-batch2-before.jsonl
  $STEPS bench sac --precision f32 --threads 2 >> ab-batch2-steps.jsonl
done
# Batch 3 (5 pairs), with the peak and one thread.
for r in 1 2 3 4 5; do
  $STEPS bench peak >> ab-batch3-peak.jsonl
  $BEFORE bench sac --precision f32 --threads 2 >> ab-batch3-before.jsonl
  $STEPS bench sac --precision f32 --threads 2 >> ab-batch3-steps.jsonl
  $STEPS bench sac --precision f32 --threads 1 >> ab-batch3-steps-sac1.jsonl
done
# Batch 4 (8 rounds of three).
for r in $(seq 8); do
  $BEFORE bench sac --precision f32 --threads 2 >> ab-batch4-before.jsonl
  $STEPS bench sac --precision f32 --threads 2 >> ab-batch4-steps.jsonl
  $NEXT_FIRST bench sac --precision f32 --threads 2 >> ab-batch4-actor-next-first.jsonl
done
