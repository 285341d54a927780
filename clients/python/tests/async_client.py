"""AsyncAdvisorClient (grpc.aio) against a live advisor: every query RPC, concurrent calls on
one channel, a stream fed by an async generator, errors as AdvisorError, and the same answers
as the blocking client for the same seeds.

    python async_client.py ADDR
"""
import asyncio
import math
import sys

import numpy as np

from checks import report
from selftransfer_client import AdvisorClient, AdvisorError, AsyncAdvisorClient, Query

ADDR = sys.argv[1]
OBS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 2.0], [-1.0, 0.0, -1.0]])
MEAN, LOG_STD = np.full((3, 1), 0.3), np.full((3, 1), -1.0)


async def code(coro) -> str:
    try:
        await coro
        return "OK"
    except AdvisorError as e:
        return e.code.name
    except ValueError:
        return "ValueError"


async def main() -> dict:
    out = {}
    async with AsyncAdvisorClient(ADDR) as c:
        info = await c.info()
        out["info"] = [info.env, info.obs_dim, info.act_dim]
        r = await c.intersect(OBS, MEAN, LOG_STD, seed=9)
        out["intersect"] = [list(r.actions.shape), r.sources]
        one = await c.intersect(OBS[0], MEAN[0], LOG_STD[0], seed=9)
        out["one"] = list(one.actions.shape)
        # 16 calls at once on one channel, each with its own seed.
        many = await asyncio.gather(*(c.intersect(OBS, MEAN, LOG_STD, seed=s) for s in range(16)))
        out["concurrent"] = len(many)
        act = await c.act(OBS, deterministic=True)
        out["act"] = [list(act.actions.shape), list(act.mean.shape)]
        samples = await c.sample_actions(OBS[0], count=32, seed=2)
        out["samples"] = list(samples.actions.shape)

        async def queries():
            for i in range(5):
                await asyncio.sleep(0.01)
                obs = [math.nan, 0.0, 0.0] if i == 2 else OBS[i % 3]
                yield Query(obs, [0.3], [-1.0], seed=i)
        replies = [reply async for reply in c.intersect_stream(queries())]
        out["stream"] = [(x.request_id, x.error.code.name if x.error else "OK") for x in replies]
        plain = [reply async for reply in c.intersect_stream([Query(OBS, MEAN, LOG_STD)] * 3)]
        out["stream_of_a_list"] = [list(x.intersection.actions.shape) for x in plain]
        out["nan"] = await code(c.intersect([math.nan, 0.0, 0.0], [0.0], [0.0]))
        out["width"] = await code(c.intersect([1.0, 0.0], [0.0], [0.0]))
        out["unauthenticated"] = await code(c.load_advisor(1, snapshot=b"x"))
    with AdvisorClient(ADDR) as sync:
        out["same_as_sync"] = bool(np.array_equal(
            sync.intersect(OBS, MEAN, LOG_STD, seed=9).actions, r.actions))
        out["same_act"] = bool(np.array_equal(
            sync.act(OBS, deterministic=True).actions, act.actions))
    return out


report(asyncio.run(main()))
