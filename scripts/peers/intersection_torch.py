"""The sampled intersection (the paper's Algorithm 1) written plainly in PyTorch, one state at a
time on one thread, with the states `selftransfer bench intersect` times: learner mean 0.1 k,
log-std -0.5; advisor mean 0.1 k + 0.3, log-std -0.7 (k = 0..d-1), N candidates. Each query
draws N pre-tanh advisor samples, squashes them, scores them under the learner's tanh-Gaussian
density, divides by the largest, and executes the first whose possibility beats a uniform draw
(the learner's own sample if none does). Prints one JSON line per d.

    scripts/peers/run intersection_torch.py [--candidates 4096] [--act-dims 1,3,6,8] [--queries 2000]
"""

import argparse
import json
import math
import time


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--candidates", type=int, default=4096)
    p.add_argument("--act-dims", default="1,3,6,8")
    p.add_argument("--queries", type=int, default=2000)
    a = p.parse_args()

    import torch

    torch.set_num_threads(1)
    torch.manual_seed(1)

    def log_density(mean, log_std, u):
        # log pi(tanh u) = log N(u; mean, std) - sum log(1 - tanh(u)^2)
        z = (u - mean) / log_std.exp()
        gauss = (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        jac = (2 * (math.log(2.0) - u - torch.nn.functional.softplus(-2 * u))).sum(-1)
        return gauss - jac

    for d in [int(x) for x in a.act_dims.split(",")]:
        k = torch.arange(d, dtype=torch.float32)
        lm, ls = 0.1 * k, torch.full((d,), -0.5)
        am, als = 0.1 * k + 0.3, torch.full((d,), -0.7)

        def query():
            with torch.no_grad():
                u = am + als.exp() * torch.randn(a.candidates, d)
                score = log_density(lm, ls, u)
                possibility = (score - score.max()).exp()
                hits = (possibility > torch.rand(a.candidates)).nonzero()
                if len(hits) > 0:
                    return torch.tanh(u[hits[0, 0]])
                return torch.tanh(lm + ls.exp() * torch.randn(d))

        for _ in range(50):
            query()
        t = time.perf_counter()
        for _ in range(a.queries):
            query()
        us = (time.perf_counter() - t) / a.queries * 1e6
        print(json.dumps({"bench": "intersect", "peer": f"torch {torch.__version__}",
                          "method": "sampled", "act_dim": d, "candidates": a.candidates,
                          "us_per_state": us}))


if __name__ == "__main__":
    main()
