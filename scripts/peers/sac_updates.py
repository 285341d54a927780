"""SAC gradient updates per second of a peer library, timed as `selftransfer bench sac` times
ours: a replay buffer of 50,000 random transitions (Hopper's dims by default), 256x256 actor and
critics, batch 256, SB3's defaults otherwise; one untimed call of `train(gradient_steps=U)` (it
JIT-compiles SBX's fused update loop for that U), then the same call timed. Prints one JSON line.

    scripts/peers/run sac_updates.py --lib sb3|sbx [--updates 1000] [--threads 2]
"""

import argparse
import json
import os
import sys
import time

from peer_sac import load_sac


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lib", choices=["sb3", "sbx"], required=True)
    p.add_argument("--obs-dim", type=int, default=15)
    p.add_argument("--act-dim", type=int, default=3)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--updates", type=int, default=1000)
    p.add_argument("--threads", type=int, default=0, help="0: one per core")
    a = p.parse_args()
    threads = a.threads or os.cpu_count()

    import numpy as np
    import gymnasium as gym

    SAC, version = load_sac(a.lib, threads)

    class Dims(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (a.obs_dim,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (a.act_dim,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(a.obs_dim, np.float32), {}

        def step(self, action):
            return np.zeros(a.obs_dim, np.float32), 0.0, False, False, {}

    model = SAC(
        "MlpPolicy",
        Dims(),
        batch_size=a.batch_size,
        buffer_size=100_000,
        learning_starts=0,
        policy_kwargs={"net_arch": [256, 256]},
        seed=0,
        device="cpu",
        verbose=0,
    )
    rng = np.random.default_rng(0)
    n = 50_000
    buf = model.replay_buffer
    for _ in range(n):
        buf.add(
            rng.uniform(-1, 1, (1, a.obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (1, a.obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (1, a.act_dim)).astype(np.float32),
            rng.uniform(0, 1, (1,)).astype(np.float32),
            (rng.uniform(0, 1, (1,)) < 0.01),
            [{}],
        )
    # SB3's train() logs through the model's logger.
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, [""]))
    model._setup_learn(total_timesteps=1)
    model.train(gradient_steps=a.updates, batch_size=a.batch_size)
    t = time.perf_counter()
    model.train(gradient_steps=a.updates, batch_size=a.batch_size)
    secs = time.perf_counter() - t
    print(
        json.dumps(
            {
                "bench": "sac",
                "peer": version,
                "updates_per_sec": a.updates / secs,
                "updates": a.updates,
                "obs_dim": a.obs_dim,
                "act_dim": a.act_dim,
                "batch_size": a.batch_size,
                "hidden": [256, 256],
                "threads": threads,
            }
        )
    )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
