"""The gate's reference run: Stable-Baselines3's SAC with its default hyperparameters (what our
`--preset sb3` copies: lr 3e-4, buffer 1e6, batch 256, learning_starts 100, tau 0.005,
gamma 0.99, train_freq 1, gradient_steps 1, [256, 256]) on PyBullet's own
HalfCheetahBulletEnv-v0 (or the Bullet env `--env` names), one torch thread. Writes <out>/monitor.csv (one row per episode),
<out>/model.zip and <out>/eval.json (10 deterministic episodes from reset seeds 100..109, SB3's
own predict()).

Needs pybullet, pybullet_envs_gymnasium, stable-baselines3 and torch (see README.md here).
"""
import argparse
import json
import os
import time

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401  (registers the Bullet envs)
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.monitor import Monitor

p = argparse.ArgumentParser()
p.add_argument("--seed", type=int, default=0)
p.add_argument("--steps", type=int, default=100_000)
p.add_argument("--out", required=True)
p.add_argument("--env", default="HalfCheetahBulletEnv-v0")
args = p.parse_args()
torch.set_num_threads(1)
os.makedirs(args.out, exist_ok=True)

env = Monitor(gym.make(args.env), os.path.join(args.out, "monitor.csv"))
model = SAC("MlpPolicy", env, seed=args.seed, verbose=0, device="cpu")  # SB3's defaults
start = time.time()
model.learn(total_timesteps=args.steps)
train_s = time.time() - start
model.save(os.path.join(args.out, "model.zip"))

eval_env = gym.make(args.env)
returns, lengths = [], []
for episode in range(10):
    obs, _ = eval_env.reset(seed=100 + episode)
    done, total, n = False, 0.0, 0
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = eval_env.step(action)
        total, n, done = total + reward, n + 1, terminated or truncated
    returns.append(float(total))
    lengths.append(n)
result = {"policy": "SB3 SAC defaults, PyBullet, seed %d, %d steps" % (args.seed, args.steps),
          "env": args.env, "evaluator": "SB3 predict(deterministic=True)",
          "seeds": "100..109", "mean_return": float(np.mean(returns)),
          "std_return": float(np.std(returns)), "returns": returns, "lengths": lengths,
          "train_wall_s": train_s}
json.dump(result, open(os.path.join(args.out, "eval.json"), "w"), indent=1)
print(json.dumps(result))
