#!/usr/bin/env bash
# How results/pendulum was made (binary at commit of this folder; 2-core machine, no GPU).
# Runs were executed two at a time with --threads 1 (and some with the default 2 threads while
# builds ran beside them), so wall times in the tables are not comparable between runs.
B=~/.cache/selftransfer/target/release/selftransfer
for method in sac st-pi st-ppr; do for seed in 0 1 2; do
  out=runs/pendulum-$method-s$seed
  $B train --env pendulum --method $method --preset sb3 --seed $seed --steps 20000 \
    --advisor-episodes 20 --psi 0.1 --out $out --json > $out.json
  $B eval --env pendulum --checkpoint $out --episodes 10 --seed 100 --deterministic --json > $out-eval.json
done; done
# (sac also ran seed 3.)
scripts/summarize_runs.py runs/pendulum-*-s? > results/pendulum/summary.md
$B plot runs/pendulum-sac-s? runs/pendulum-st-pi-s? runs/pendulum-st-ppr-s? \
  --out results/pendulum/curves.png --window 5 --title "Pendulum-v1: sac vs st-pi vs st-ppr (I = 20)"
