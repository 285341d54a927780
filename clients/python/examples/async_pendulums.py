#!/usr/bin/env python3
"""Many pendulums advised at once, with the asyncio client: first the advisor's own actions for
the whole fleet, as one batch (a 2-D array, one row per pendulum) to `Act`; then each pendulum
is a task that queries `Intersect` for its own state every control step, all over one shared
channel. Prints one JSON line.

    pip install ./clients/python
    python async_pendulums.py --addr 127.0.0.1:50051 [--pendulums 8] [--steps 50] [--tls-ca ca.pem]

The pendulum and its hand-made policy are those of controller.py, beside this file.
"""
import argparse
import asyncio
import json
import sys

import numpy as np

from controller import Pendulum, own_policy
from selftransfer_client import AsyncAdvisorClient, Info, scale_action


async def fly(advisor: AsyncAdvisorClient, info: Info, env: Pendulum, steps: int,
              seed: int) -> "tuple[float, int]":
    total, from_advisor = 0.0, 0
    for t in range(steps):
        obs = env.obs()
        mean, log_std = own_policy(obs)
        r = await advisor.intersect(obs, mean, log_std, candidates=1024, seed=seed + t)
        from_advisor += r.sources[0] == "advisor"
        (u,) = scale_action(r.actions[0], info.action_low, info.action_high)
        total += env.step(float(u))
    return total, from_advisor


async def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--addr", default="127.0.0.1:50051")
    p.add_argument("--pendulums", type=int, default=8)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--tls-ca", help="the CA (PEM file) of an advisor that serves TLS")
    args = p.parse_args()

    async with AsyncAdvisorClient(args.addr, root_certificates=args.tls_ca) as advisor:
        info = await advisor.info()
        envs = [Pendulum(seed) for seed in range(args.pendulums)]
        fleet = np.stack([env.obs() for env in envs])  # pendulums x obs_dim, before they move
        own = await advisor.act(fleet, deterministic=True)
        results = await asyncio.gather(*(fly(advisor, info, env, args.steps, 1000 * i)
                                         for i, env in enumerate(envs)))
        print(json.dumps({
            "env": info.env,
            "pendulums": args.pendulums,
            "steps": args.steps,
            "returns": [total for total, _ in results],
            "advisor_share": sum(n for _, n in results) / (args.pendulums * args.steps),
            "act_shape": list(own.actions.shape),
        }))
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
