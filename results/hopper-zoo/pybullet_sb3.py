"""The reference run: Stable-Baselines3's SAC on PyBullet's own HopperBulletEnv-v0 with the
settings of our `--preset zoo` on `hopper+time` (rl-baselines3-zoo's tuned PyBullet SAC minus
gSDE and the lr decay), so that our Hopper's 100k-step result can be set beside PyBullet's.

Needs pybullet, pybullet_envs_gymnasium, stable-baselines3, sb3-contrib and torch (not part of
the project's set-up; see results/hopper-zoo/README.md). Writes <out>/monitor.csv (one row per
episode: return r, length l, wall time t), <out>/model.zip and <out>/eval.json.
"""
import argparse
import json
import os

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401  (registers the Bullet envs)
import torch
from sb3_contrib.common.wrappers import TimeFeatureWrapper
from stable_baselines3 import SAC
from stable_baselines3.common.monitor import Monitor

p = argparse.ArgumentParser()
p.add_argument("--seed", type=int, default=0)
p.add_argument("--steps", type=int, default=100_000)
p.add_argument("--out", required=True)
p.add_argument("--sde", action="store_true", help="gSDE as the zoo (log_std_init -3)")
args = p.parse_args()
torch.set_num_threads(1)
os.makedirs(args.out, exist_ok=True)

env = Monitor(TimeFeatureWrapper(gym.make("HopperBulletEnv-v0")), os.path.join(args.out, "monitor.csv"))
policy_kwargs = dict(net_arch=[400, 300])
if args.sde:
    policy_kwargs["log_std_init"] = -3
model = SAC(
    "MlpPolicy", env, learning_rate=7.3e-4, buffer_size=300_000, batch_size=256,
    ent_coef="auto", gamma=0.98, tau=0.02, train_freq=64, gradient_steps=64,
    learning_starts=10_000, use_sde=args.sde, policy_kwargs=policy_kwargs,
    seed=args.seed, verbose=0, device="cpu",
)
model.learn(total_timesteps=args.steps)
model.save(os.path.join(args.out, "model.zip"))

eval_env = TimeFeatureWrapper(gym.make("HopperBulletEnv-v0"))
returns, lengths = [], []
for episode in range(10):
    obs, _ = eval_env.reset(seed=100 + episode)
    done, total, n = False, 0.0, 0
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = eval_env.step(action)
        total, n, done = total + reward, n + 1, terminated or truncated
    returns.append(total)
    lengths.append(n)
json.dump({"mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
           "returns": returns, "lengths": lengths},
          open(os.path.join(args.out, "eval.json"), "w"), indent=1)
print(json.dumps({"mean_return": float(np.mean(returns)), "lengths": lengths}))
