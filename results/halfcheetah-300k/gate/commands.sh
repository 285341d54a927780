#!/usr/bin/env bash
# Exactly what made results/halfcheetah-300k/gate (the gate of ../PLAN.md), on the 2-core
# AMD EPYC machine, no GPU, beside a test suite (everything under nice -n 10). Run from the
# repository root.
set -euo pipefail
G=results/halfcheetah-300k/gate
B=~/.cache/selftransfer/target/release/selftransfer

# The PyBullet venv: a venv of its own whose .pth file reuses scripts/import-sb3's venv
# (torch 2.13.0 CUDA wheel installed --no-deps with only the libraries it loads,
# stable-baselines3 2.9.2, gymnasium 1.4.0, numpy 2.4.6), plus pybullet and its envs.
# (~/.cache/selftransfer/sb3-2.9.2-torch-2.13.0-cpu was already there; `scripts/import-sb3 --python` makes it.)
cd ~/.cache/selftransfer
python3 -m venv pyb-halfcheetah-venv
ls -d ~/.cache/selftransfer/sb3-2.9.2-torch-2.13.0-cpu/lib/python3.11/site-packages \
  > pyb-halfcheetah-venv/lib/python3.11/site-packages/sb3-torch-venv.pth
pyb-halfcheetah-venv/bin/pip download --no-deps -d /tmp/pybwheels pybullet==3.2.7 pybullet_envs_gymnasium==0.6.0
pyb-halfcheetah-venv/bin/pip install --no-deps /tmp/pybwheels/*.whl
cd -
P=~/.cache/selftransfer/pyb-halfcheetah-venv/bin/python

# 1 and 2, at once, each on one core: SB3 SAC (defaults) on PyBullet, and ours (--preset sb3).
mkdir -p /tmp/gate $G/evals $G/traces
OMP_NUM_THREADS=1 nice -n 10 /usr/bin/time -v $P $G/pybullet_sb3.py --seed 0 --steps 100000 \
  --out /tmp/gate/sb3-s0 > /tmp/gate/sb3-s0.log 2>&1 &
nice -n 10 /usr/bin/time -v $B train --env halfcheetah --method sac --preset sb3 --seed 0 --steps 100000 \
  --threads 1 --out /tmp/gate/ours-s0 --checkpoint-every-steps 25000 --json > /tmp/gate/ours-s0.log 2>&1 &
wait

# Sanity check of the replay script, on random actions (not part of the gate).
nice -n 10 $B eval --env halfcheetah --random --episodes 1 --seed 100 --trace /tmp/gate/rand-trace-ours.csv --json
nice -n 10 $P $G/replay_on_pybullet.py /tmp/gate/rand-trace-ours.csv /tmp/gate/rand-replay-pyb.csv 100

# 3. Ours: at home and on PyBullet (TorchScript export). Also its 25k checkpoint (supplementary).
nice -n 10 $B eval --env halfcheetah --checkpoint /tmp/gate/ours-s0 --episodes 10 --deterministic --seed 100 --json \
  > $G/evals/ours-s0-on-rapier.json
nice -n 10 $B export --checkpoint /tmp/gate/ours-s0 --out /tmp/gate/ours.pt
nice -n 10 $B eval --env halfcheetah --checkpoint /tmp/gate/ours.pt --episodes 10 --deterministic --seed 100 --json \
  > /tmp/gate/ours-pt-on-rapier.json   # = the line above
nice -n 10 $P $G/eval_on_pybullet.py /tmp/gate/ours.pt 2>/dev/null | grep -v argv > $G/evals/ours-s0-on-pybullet.json
nice -n 10 $B export --checkpoint /tmp/gate/ours-s0/checkpoints/step-0000025000 --out /tmp/gate/ours-25k.pt
nice -n 10 $B eval --env halfcheetah --checkpoint /tmp/gate/ours-25k.pt --episodes 10 --deterministic --seed 100 --json \
  > $G/evals/ours-s0-25k-on-rapier.json
nice -n 10 $P $G/eval_on_pybullet.py /tmp/gate/ours-25k.pt 2>/dev/null | grep -v argv > $G/evals/ours-s0-25k-on-pybullet.json
# Ours, open loop: its first episode's actions (seed 100) replayed on PyBullet from the same joint angles.
nice -n 10 $B eval --env halfcheetah --checkpoint /tmp/gate/ours.pt --episodes 10 --deterministic --seed 100 \
  --trace /tmp/gate/ours-trace-on-rapier.csv --json
nice -n 10 $P $G/replay_on_pybullet.py /tmp/gate/ours-trace-on-rapier.csv /tmp/gate/ours-replay-on-pybullet.csv 1000 0.05

# 3b. SB3's: converted to TorchScript, on ours; at home on PyBullet (SB3 predict, written by
# pybullet_sb3.py into /tmp/gate/sb3-s0/eval.json), and its TorchScript on PyBullet as a check.
nice -n 10 scripts/import-sb3 /tmp/gate/sb3-s0/model.zip --out /tmp/gate/sb3-halfcheetah.pt
nice -n 10 $B eval --env halfcheetah --checkpoint /tmp/gate/sb3-halfcheetah.pt --episodes 10 --deterministic --seed 100 --json \
  > $G/evals/sb3-s0-on-rapier.json
cp /tmp/gate/sb3-s0/eval.json $G/evals/sb3-s0-on-pybullet.json
nice -n 10 $P $G/eval_on_pybullet.py /tmp/gate/sb3-halfcheetah.pt 2>/dev/null | grep -v argv > $G/evals/sb3-s0-pt-on-pybullet.json

# 4. The gate fails on SB3's side: open-loop replay of its first episode on ours (seed 100) on
# PyBullet, its closed-loop first episode on PyBullet, and all 10 of its episodes on ours.
nice -n 10 $B eval --env halfcheetah --checkpoint /tmp/gate/sb3-halfcheetah.pt --episodes 1 --deterministic --seed 100 \
  --trace /tmp/gate/sb3-trace-on-rapier.csv --json
nice -n 10 $P $G/eval_on_pybullet.py /tmp/gate/sb3-halfcheetah.pt /tmp/gate/sb3-trace-on-pybullet.csv
nice -n 10 $P $G/replay_on_pybullet.py /tmp/gate/sb3-trace-on-rapier.csv /tmp/gate/sb3-replay-on-pybullet.csv 1000 0.05
nice -n 10 $B eval --env halfcheetah --checkpoint /tmp/gate/sb3-halfcheetah.pt --episodes 10 --deterministic --seed 100 \
  --trace /tmp/gate/sb3-trace10-on-rapier.csv --json
# (step-by-step tables in README.md were printed from these CSVs with one-off numpy snippets;
# limits.py prints the joint-limit ones.)

# 5. The small files kept here.
cp /tmp/gate/sb3-s0/monitor.csv $G/sb3-pybullet-s0-monitor.csv
cp /tmp/gate/ours-s0/metrics.csv $G/ours-s0-metrics.csv
cp /tmp/gate/ours-s0/config.toml $G/ours-s0-config.toml
cp /tmp/gate/ours-pt-on-rapier.json $G/evals/ours-s0-pt-on-rapier.json   # (the TorchScript eval above, > this file)
cp /tmp/gate/sb3-replay-on-pybullet.csv.json $G/evals/sb3-replay-on-pybullet.summary.json
cp /tmp/gate/ours-replay-on-pybullet.csv.json $G/evals/ours-replay-on-pybullet.summary.json
cp /tmp/gate/rand-replay-pyb.csv.json $G/evals/random-replay-on-pybullet.summary.json
for n in sb3-trace-on-rapier sb3-replay-on-pybullet sb3-trace-on-pybullet ours-trace-on-rapier ours-replay-on-pybullet; do
  head -151 /tmp/gate/$n.csv > $G/traces/$n-first150.csv
done
$P $G/limits.py $G/traces/sb3-trace-on-rapier-first150.csv $G/traces/sb3-replay-on-pybullet-first150.csv \
  /tmp/gate/sb3-trace10-on-rapier.csv /tmp/gate/ours-trace-on-rapier.csv /tmp/gate/sb3-trace-on-pybullet.csv \
  | tee $G/evals/limits.txt
grep -m1 'model name' /proc/cpuinfo
