"""Evaluates a TorchScript actor (what `selftransfer export` writes, or export_sb3.py) on
PyBullet's own HopperBulletEnv-v0 with the time feature, deterministically (tanh of the mean),
10 episodes from seeds 100..109. Prints JSON: mean return, returns, lengths, and the mean of
each episode's forward distance (torso x at the end minus at the start)."""
import json
import sys

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401
import torch
from sb3_contrib.common.wrappers import TimeFeatureWrapper

module = torch.jit.load(sys.argv[1])
# Optional second argument: a CSV trace of the first episode, in `selftransfer eval --trace`'s
# layout (episode, t, reward, observation before the step, action).
trace = open(sys.argv[2], "w") if len(sys.argv) > 2 else None
env = TimeFeatureWrapper(gym.make("HopperBulletEnv-v0"))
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
    returns.append(total)
    lengths.append(n)
    distances.append(float(robot.body_xyz[0] - x0))
print(json.dumps({"policy": sys.argv[1], "env": "HopperBulletEnv-v0+TimeFeature",
                  "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
                  "mean_distance_m": float(np.mean(distances)),
                  "returns": returns, "lengths": lengths}))
