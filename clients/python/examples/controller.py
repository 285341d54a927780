#!/usr/bin/env python3
"""An external controller advised by a selftransfer advisor, every control step.

It swings up a simulated pendulum (Gymnasium Pendulum-v1's dynamics, written out below) with
its own policy, a hand-made energy-shaping controller wrapped in a Gaussian (its pre-tanh mean
and log standard deviation). Every step it sends that Gaussian to the advisor's `Intersect`
with Continuous Policy Intersection and executes the action that comes back. At the end it
prints one JSON line: steps, return, the share of actions that came from the advisor, the mean
accepted candidate index and the call latency.

    pip install ./clients/python
    python controller.py --addr 127.0.0.1:50051 [--steps 200] [--candidates 4096] [--tls-ca ca.pem]

(start an advisor with `selftransfer advisor --env pendulum --listen 127.0.0.1:50051`, or
`--snapshot runs/p1/actor.st` to serve a trained one).
"""
import argparse
import json
import math
import random
import sys
import time

import numpy as np

from selftransfer_client import AdvisorClient, scale_action


class Pendulum:
    """Gymnasium Pendulum-v1: g = 10, m = l = 1, dt = 0.05, |thdot| <= 8, |u| <= 2."""

    def __init__(self, seed: int):
        rng = random.Random(seed)
        self.th = rng.uniform(-math.pi, math.pi)
        self.thdot = rng.uniform(-1.0, 1.0)

    def obs(self) -> np.ndarray:
        return np.array([math.cos(self.th), math.sin(self.th), self.thdot])

    def step(self, u: float) -> float:
        u = max(-2.0, min(2.0, u))
        norm = ((self.th + math.pi) % (2 * math.pi)) - math.pi
        cost = norm ** 2 + 0.1 * self.thdot ** 2 + 0.001 * u ** 2
        self.thdot = max(-8.0, min(8.0, self.thdot + (3 * 10.0 / 2 * math.sin(self.th) + 3.0 * u) * 0.05))
        self.th += self.thdot * 0.05
        return -cost


def own_policy(obs: np.ndarray) -> "tuple[np.ndarray, np.ndarray]":
    """Energy pumping far from the top, a PD law near it; returned as a pre-tanh mean in the
    squashed action space ([-1, 1] maps to [-2, 2] N m) and a log standard deviation."""
    c, s, thdot = (float(x) for x in obs)
    th = math.atan2(s, c)
    # E = thdot^2 / 2 + (3 g / 2) cos th is 15 at rest on top, and dE/dt = 3 u thdot.
    energy = 0.5 * thdot ** 2 + 15.0 * c
    if c > 0.9:
        u = -10.0 * th - 2.0 * thdot
    elif energy < 15.0:
        u = 2.0 if thdot >= 0.0 else -2.0
    else:
        u = 0.0
    a = max(-0.999, min(0.999, u / 2.0))
    return np.array([math.atanh(a)]), np.array([-1.0])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--addr", default="127.0.0.1:50051")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--candidates", type=int, default=4096)
    p.add_argument("--method", default="sampled")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tls-ca", help="the CA (PEM file) of an advisor that serves TLS")
    args = p.parse_args()

    with AdvisorClient(args.addr, root_certificates=args.tls_ca) as advisor:
        info = advisor.info()
        if (info.obs_dim, info.act_dim) != (3, 1):
            print(f"the advisor serves {info.env} ({info.obs_dim}/{info.act_dim}), not pendulum",
                  file=sys.stderr)
            return 2
        env = Pendulum(args.seed)
        total, from_advisor, accepted, latencies = 0.0, 0, [], []
        for t in range(args.steps):
            obs = env.obs()
            mean, log_std = own_policy(obs)
            start = time.perf_counter()
            r = advisor.intersect(obs, mean, log_std, method=args.method,
                                  candidates=args.candidates, seed=args.seed * 100_000 + t)
            latencies.append(time.perf_counter() - start)
            if r.sources[0] == "advisor":
                from_advisor += 1
            if r.accepted_index[0] >= 0:
                accepted.append(int(r.accepted_index[0]))
            (u,) = scale_action(r.actions[0], info.action_low, info.action_high)
            total += env.step(float(u))
        latencies.sort()
        print(json.dumps({
            "env": info.env,
            "advisor_version": r.advisor_version,
            "steps": args.steps,
            "return": total,
            "advisor_share": from_advisor / args.steps,
            "mean_accepted_index": sum(accepted) / len(accepted) if accepted else None,
            "p50_ms": 1e3 * latencies[len(latencies) // 2],
            "p99_ms": 1e3 * latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))],
        }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
