#!/usr/bin/env bash
# How results/hopper-zoo was made (2-core machine, no GPU): SAC with rl-baselines3-zoo's tuned
# PyBullet hyperparameters (`--preset zoo`) on our Hopper with the time feature (`hopper+time`),
# 100k steps, seeds 0 and 1, one thread each, both at once.
B=~/.cache/selftransfer/exp-bin/selftransfer
for seed in 0 1; do
  out=runs/hopper-zoo-s$seed
  ( $B train --env hopper+time --method sac --preset zoo --seed $seed --steps 100000 --threads 1 \
      --checkpoint-every-steps 20000 --out $out --json > $out.json
    $B eval --env hopper+time --checkpoint $out --episodes 10 --seed 100 --deterministic --json \
      > $out-eval.json ) &
done
wait
$B plot runs/hopper-zoo-s0 runs/hopper-zoo-s1 --x steps --window 10 --out results/hopper-zoo/curves.png \
  --title "Hopper+time (rapier3d): SAC zoo preset, 100k steps, 2 seeds"

# The PyBullet reference and the cross-checks. A venv of its own (not the project's set-up):
#   python3 -m venv ~/.cache/pyb-venv && ~/.cache/pyb-venv/bin/pip install torch==2.13.0 \
#     pybullet==3.2.7 pybullet_envs_gymnasium stable-baselines3 sb3-contrib gymnasium matplotlib
P=~/.cache/pyb-venv/bin/python
B=~/.cache/selftransfer/target/release/selftransfer   # a build whose eval takes TorchScript
$P results/hopper-zoo/pybullet_sb3.py --seed 0 --out runs/pyb-sb3-s0              # ~35 min, one core
$P results/hopper-zoo/pybullet_sb3.py --seed 0 --sde --out runs/pyb-sb3-sde-s0    # stopped at 80k steps
$P results/hopper-zoo/export_sb3.py runs/pyb-sb3-s0/model.zip runs/pyb-sb3-s0/actor.pt
for s in 0 1; do $B export --checkpoint runs/hopper-zoo-s$s --out runs/hopper-zoo-s$s.pt; done
# Each policy on both simulators, deterministic, 10 episodes from seeds 100..109.
for pt in runs/hopper-zoo-s0.pt runs/hopper-zoo-s1.pt runs/pyb-sb3-s0/actor.pt; do
  $B eval --env hopper+time --checkpoint $pt --episodes 10 --seed 100 --deterministic --json
  $P results/hopper-zoo/eval_on_pybullet.py $pt
done
$P results/hopper-zoo/plot_vs_pybullet.py results/hopper-zoo/vs-pybullet-before-fix.png
# Step-by-step: the PyBullet policy's first episode (seed 100) on both simulators.
$B eval --env hopper+time --checkpoint runs/pyb-sb3-s0/actor.pt --episodes 1 --seed 100 --deterministic \
  --trace results/hopper-zoo/evals/sb3-s0-trace-on-rapier.csv
$P results/hopper-zoo/eval_on_pybullet.py runs/pyb-sb3-s0/actor.pt results/hopper-zoo/evals/sb3-s0-trace-on-pybullet.csv

# Session 7: the open-loop A/B that found the sliding foot, and SAC after the fix.
# Replay a trace of ours on PyBullet from the same joint angles, then ours on PyBullet's trace:
$P results/hopper-zoo/replay_on_pybullet.py results/hopper-zoo/evals/sb3-s0-trace-on-rapier.csv /tmp/pyb.csv
cargo run --release -p selftransfer-envs --example replay -- hopper /tmp/pyb.csv 26
$P results/hopper-zoo/golden_step.py          # the values of the envs golden test
B=~/.cache/selftransfer/exp-bin/selftransfer
for seed in 0 1; do
  out=runs/hopper-fix-zoo-s$seed
  ( $B train --env hopper+time --method sac --preset zoo --seed $seed --steps 100000 --threads 1 \
      --checkpoint-every-steps 20000 --out $out --json > $out.json
    $B eval --env hopper+time --checkpoint $out --episodes 10 --seed 100 --deterministic --json > $out-eval.json
    $B train --resume $out --steps 200000 --threads 1 --json > $out-200k.json
    $B eval --env hopper+time --checkpoint $out --episodes 10 --seed 100 --deterministic --json \
      > $out-200k-eval.json ) &
done
wait
(cd results/hopper-zoo && $P plot_after_fix.py after-fix.png)
$B render --env hopper+time --checkpoint runs/hopper-fix-zoo-s0 --deterministic --seed 101 --max-steps 300 \
  --frame-every 3 --size 256x192 --out docs/hopper-sac-zoo-200k.gif
