"""Evaluates a TorchScript actor (what `selftransfer export` or `scripts/import-sb3` writes:
forward(obs) -> (mean, log_std) of a pre-tanh Gaussian, as a tuple or as one [B, 2A] tensor)
on PyBullet's own HalfCheetahBulletEnv-v0, deterministically (tanh of the mean), 10 episodes
from reset seeds 100..109. The observation goes in as PyBullet gives it and the action goes out
as is: our `halfcheetah` uses PyBullet's layout (26 entries, joints in the order bthigh, bshin,
bfoot, fthigh, fshin, ffoot, then the six contact flags ffoot, fshin, fthigh, bfoot, bshin,
bthigh) and action scaling (a in [-1, 1] times 0.9 x gear = 108, 81, 54, 126, 54, 27 N m),
see docs/ENVIRONMENTS.md. Prints JSON: mean and std of the return, returns, lengths, and the
mean forward distance per episode (torso x at the end minus at the start).

    python eval_on_pybullet.py POLICY.pt [TRACE.csv]

The env is HalfCheetahBulletEnv-v0 unless BULLET_ENV names another (AntBulletEnv-v0: our `ant`
has PyBullet's layout too).

The optional TRACE gets the first episode in `selftransfer eval --trace`'s layout (episode, t,
reward, observation before the step, action).
"""
import json
import os
import sys

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401
import torch

torch.set_num_threads(1)
module = torch.jit.load(sys.argv[1])
trace = open(sys.argv[2], "w") if len(sys.argv) > 2 else None
env_id = os.environ.get("BULLET_ENV", "HalfCheetahBulletEnv-v0")
env = gym.make(env_id)
returns, lengths, distances = [], [], []
for episode in range(10):
    obs, _ = env.reset(seed=100 + episode)
    robot = env.unwrapped.robot
    x0 = robot.body_xyz[0]
    done, total, n = False, 0.0, 0
    while not done:
        with torch.no_grad():
            out = module(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
        mean = out[0] if isinstance(out, tuple) else out[:, : out.shape[1] // 2]
        action = torch.tanh(mean)[0].numpy()
        before = obs
        obs, reward, terminated, truncated, _ = env.step(action)
        if trace and episode == 0:
            if n == 0:
                names = [f"obs{i}" for i in range(len(before))] + [f"action{i}" for i in range(len(action))]
                trace.write("episode,t,reward," + ",".join(names) + "\n")
            trace.write(",".join(map(str, [episode, n, reward, *before, *action])) + "\n")
        total, n, done = total + reward, n + 1, terminated or truncated
    returns.append(float(total))
    lengths.append(n)
    distances.append(float(robot.body_xyz[0] - x0))
print(json.dumps({"policy": sys.argv[1], "env": env_id,
                  "evaluator": "TorchScript tanh(mean)", "seeds": "100..109",
                  "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
                  "mean_distance_m": float(np.mean(distances)),
                  "returns": returns, "lengths": lengths, "distances_m": distances}))
