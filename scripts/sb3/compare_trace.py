"""Compares the actions of a `selftransfer eval --deterministic --trace` run of an imported
advisor with SB3's predict() on the same observations: the end-to-end check that our loader
acts as SB3 does.

    selftransfer eval --env pendulum --checkpoint advisor.pt --episodes 1 --deterministic --trace t.csv
    $(scripts/import-sb3 --python) scripts/sb3/compare_trace.py MODEL.zip t.csv [--vecnormalize PATH]

The trace holds the squashed action in [-1, 1] (the env scales it to its bounds); it is scaled
here to the model's action bounds before the comparison. Exit 1 if the largest difference is
over 1e-4.
"""

import argparse
import csv
import pickle
import sys

import numpy as np
from stable_baselines3 import SAC

ap = argparse.ArgumentParser()
ap.add_argument("model")
ap.add_argument("trace")
ap.add_argument("--vecnormalize")
a = ap.parse_args()

model = SAC.load(a.model, device="cpu")
obs_dim, act_dim = model.observation_space.shape[0], model.action_space.shape[0]
with open(a.trace) as f:
    rows = list(csv.DictReader(f))
obs = np.array([[float(r[f"obs{i}"]) for i in range(obs_dim)] for r in rows], dtype=np.float32)
squashed = np.array([[float(r[f"action{i}"]) for i in range(act_dim)] for r in rows])
low = model.action_space.low.astype(np.float64)
high = model.action_space.high.astype(np.float64)
ours = low + 0.5 * (squashed + 1.0) * (high - low)
if a.vecnormalize:
    with open(a.vecnormalize, "rb") as f:
        obs = pickle.load(f).normalize_obs(obs)
theirs, _ = model.predict(obs, deterministic=True)
diff = float(np.max(np.abs(ours - theirs)))
print(f"{len(rows)} steps of selftransfer eval: max |action - SB3 predict(deterministic=True)| = {diff:.3g}")
sys.exit(0 if diff <= 1e-4 else 1)
