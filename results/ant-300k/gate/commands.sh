#!/usr/bin/env bash
# The Ant gate (issue 22; results/halfcheetah-300k/PLAN.md: "Ant gets the same gate before its
# grid"): a SAC policy trained by SB3 on PyBullet's AntBulletEnv-v0 evaluated on our `ant`, and
# ours evaluated on PyBullet, both within 25 % of their home returns. The same runs and
# evaluations as ../../halfcheetah-300k/gate/commands-contacts.sh, with its scripts and venv.
# 2-core AMD EPYC, no GPU; the two trainings at once, one core each, under nice. Run from the
# repository root.
set -euo pipefail
H=results/halfcheetah-300k/gate
E=results/ant-300k/gate/evals
B=/tmp/gate/selftransfer-gate   # the release build of the commit the runs name in README.md
P=~/.cache/selftransfer/pyb-halfcheetah-venv/bin/python
mkdir -p /tmp/gate-ant $E

# 1 and 2, at once: SB3 SAC (its defaults) on PyBullet, and ours (--preset sb3), 100k steps each.
OMP_NUM_THREADS=1 nice -n 10 /usr/bin/time -v $P $H/pybullet_sb3.py --env AntBulletEnv-v0 --seed 0 \
  --steps 100000 --out /tmp/gate-ant/sb3-s0 > /tmp/gate-ant/sb3-s0.log 2>&1 &
nice -n 10 /usr/bin/time -v $B train --env ant --method sac --preset sb3 --seed 0 --steps 100000 \
  --threads 1 --out /tmp/gate-ant/ours-s0 --checkpoint-every-steps 25000 --json > /tmp/gate-ant/ours-s0.log 2>&1 &
wait

# 3. Ours at home and on PyBullet (TorchScript export).
$B eval --checkpoint /tmp/gate-ant/ours-s0 --episodes 10 --deterministic --seed 100 --json > $E/ours-s0-on-rapier.json
$B export --checkpoint /tmp/gate-ant/ours-s0 --out /tmp/gate-ant/ours.pt
BULLET_ENV=AntBulletEnv-v0 $P $H/eval_on_pybullet.py /tmp/gate-ant/ours.pt 2>/dev/null | grep -v argv \
  > $E/ours-s0-on-pybullet.json

# 3b. SB3's on ours (TorchScript through scripts/import-sb3) and at home (SB3 predict).
scripts/import-sb3 /tmp/gate-ant/sb3-s0/model.zip --out /tmp/gate-ant/sb3-ant.pt
$B eval --env ant --checkpoint /tmp/gate-ant/sb3-ant.pt --episodes 10 --deterministic --seed 100 \
  --trace /tmp/gate-ant/sb3-trace10-on-rapier.csv --json > $E/sb3-s0-on-rapier.json
cp /tmp/gate-ant/sb3-s0/eval.json $E/sb3-s0-on-pybullet.json

# The small files.
cp /tmp/gate-ant/sb3-s0/monitor.csv $E/sb3-pybullet-s0-monitor.csv
cp /tmp/gate-ant/ours-s0/metrics.csv $E/ours-s0-metrics.csv
cp /tmp/gate-ant/ours-s0/config.toml $E/ours-s0-config.toml
grep -m1 'model name' /proc/cpuinfo
