#!/usr/bin/env bash
# The gate a third time, on the env with end-of-step contact flags and a 0.1 m contact prediction
# distance (docs/ENVIRONMENTS.md, "Contact flags" and "Prediction distance"): the same runs and
# evaluations as commands.sh steps 1-3b, written to evals/contacts/. 2-core AMD EPYC, no GPU;
# the two trainings ran at once, one core each, under nice -n 10, beside builds. Run from the
# repository root; the venv is commands.sh's.
#
# Ours trained with a build of b7104c8 (the contact flags) that read the prediction distance
# from an environment variable set to 0.1, the value d9b54c5 fixed as `PREDICTION_DISTANCE`;
# every evaluation ran the release build of d9b54c5 ($B).
set -euo pipefail
G=results/halfcheetah-300k/gate
E=$G/evals/contacts
B=/tmp/gate/selftransfer-gate
P=~/.cache/selftransfer/pyb-halfcheetah-venv/bin/python
mkdir -p /tmp/gate $E

# 1 and 2, at once: SB3 SAC (its defaults) on PyBullet, and ours (--preset sb3), 100k steps each.
OMP_NUM_THREADS=1 nice -n 10 /usr/bin/time -v $P $G/pybullet_sb3.py --seed 0 --steps 100000 \
  --out /tmp/gate/sb3-s0 > /tmp/gate/sb3-s0.log 2>&1 &
ST_PRED=0.1 nice -n 10 /usr/bin/time -v /tmp/gate/selftransfer-knobs train --env halfcheetah --method sac \
  --preset sb3 --seed 0 --steps 100000 --threads 1 --out /tmp/gate/ours-s0 --checkpoint-every-steps 25000 \
  --json > /tmp/gate/ours-s0.log 2>&1 &
wait

# 3. Ours at home and on PyBullet (TorchScript export).
$B eval --checkpoint /tmp/gate/ours-s0 --episodes 10 --deterministic --seed 100 --json > $E/ours-s0-on-rapier.json
$B export --checkpoint /tmp/gate/ours-s0 --out /tmp/gate/ours.pt
$P $G/eval_on_pybullet.py /tmp/gate/ours.pt 2>/dev/null | grep -v argv > $E/ours-s0-on-pybullet.json

# 3b. SB3's on ours (TorchScript through scripts/import-sb3) and at home (SB3 predict, written
# by pybullet_sb3.py).
scripts/import-sb3 /tmp/gate/sb3-s0/model.zip --out /tmp/gate/sb3-halfcheetah.pt
$B eval --env halfcheetah --checkpoint /tmp/gate/sb3-halfcheetah.pt --episodes 10 --deterministic --seed 100 \
  --trace /tmp/gate/sb3-trace10-on-rapier.csv --json > $E/sb3-s0-on-rapier.json
cp /tmp/gate/sb3-s0/eval.json $E/sb3-s0-on-pybullet.json

# The small files.
cp /tmp/gate/ours-s0/metrics.csv $E/ours-s0-metrics.csv
cp /tmp/gate/ours-s0/config.toml $E/ours-s0-config.toml
cp /tmp/gate/sb3-s0/monitor.csv $E/sb3-pybullet-s0-monitor.csv
$P $G/limits.py $G/traces/sb3-trace-on-rapier-first150.csv $G/traces/sb3-replay-on-pybullet-first150.csv \
  /tmp/gate/sb3-trace10-on-rapier.csv | sed -n '/joints/,$p' | tee $E/limits.txt
grep -m1 'model name' /proc/cpuinfo
