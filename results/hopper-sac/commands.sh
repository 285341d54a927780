#!/usr/bin/env bash
# How results/hopper-sac was made (2-core machine, no GPU; both runs shared the machine with
# builds and each other, so wall times are not comparable with the steps/s benchmarks).
B=~/.cache/selftransfer/target/release/selftransfer
for seed in 0 1; do
  out=runs/hopper-sac-s$seed
  $B train --env hopper --method sac --preset sb3 --seed $seed --steps 100000 --threads 1 \
    --checkpoint-every-steps 20000 --out $out --json > $out.json
  $B eval --env hopper --checkpoint $out --episodes 10 --seed 100 --deterministic --json > $out-eval.json
done
$B plot runs/hopper-sac-s0 runs/hopper-sac-s1 --out results/hopper-sac/curves.png --window 10 \
  --title "Hopper (rapier3d): SAC sb3, 100k steps, 2 seeds"
$B render --env hopper --checkpoint runs/hopper-sac-s0 --deterministic --max-steps 500 \
  --frame-every 3 --out docs/hopper-sac-100k.gif

# Session 7, after the friction fix (the same runs; B is a copy of that build):
B=~/.cache/selftransfer/exp-bin/selftransfer
for seed in 0 1; do
  out=runs/hopper-fix-sb3-s$seed
  ( $B train --env hopper --method sac --preset sb3 --seed $seed --steps 100000 --threads 1 \
      --checkpoint-every-steps 20000 --out $out --json > $out.json
    $B eval --env hopper --checkpoint $out --episodes 10 --seed 100 --deterministic --json > $out-eval.json ) &
done
wait
$B plot runs/hopper-fix-sb3-s0 runs/hopper-fix-sb3-s1 --x steps --window 10 --out results/hopper-sac/after-fix.png \
  --title "Hopper (rapier3d, after the friction fix): SAC sb3 preset, 100k steps, 2 seeds"
$B render --env hopper --checkpoint runs/hopper-fix-sb3-s0 --deterministic --seed 100 --max-steps 300 \
  --frame-every 3 --size 256x192 --out docs/hopper-sac-100k.gif
