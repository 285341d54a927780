"""Training steps per second of a peer library's SAC (SB3 defaults: one gradient update per env
step after 100 random steps, batch 256, 256x256), on a Gymnasium env, timed as `selftransfer
train --json` reports ours: env steps over the wall time of the whole run after the model is
built. Prints one JSON line.

    scripts/peers/run sac_train.py --lib sb3|sbx [--env Hopper-v5] [--steps 3000] [--threads 2]
"""

import argparse
import json
import os
import time

from peer_sac import load_sac


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lib", choices=["sb3", "sbx"], required=True)
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="0: one per core")
    a = p.parse_args()
    threads = a.threads or os.cpu_count()

    import gymnasium as gym

    SAC, version = load_sac(a.lib, threads)

    env = gym.make(a.env)
    model = SAC("MlpPolicy", env, seed=a.seed, device="cpu", verbose=0)
    t = time.perf_counter()
    model.learn(total_timesteps=a.steps)
    secs = time.perf_counter() - t
    print(
        json.dumps(
            {
                "bench": "train",
                "lib": a.lib,
                "peer": version,
                "env": a.env,
                "steps": a.steps,
                "steps_per_sec": a.steps / secs,
                "threads": threads,
            }
        )
    )


if __name__ == "__main__":
    main()
