"""IntersectStream through the client: one reply per query in order, a refused query gets its
error in its reply and the stream goes on, the answers match unary Intersect's, and a query of
the wrong width raises ValueError after the replies to the queries before it.

    python stream.py ADDR
"""
import math
import sys

import numpy as np

from selftransfer_client import AdvisorClient, Query
from checks import report

out = {}
with AdvisorClient(sys.argv[1]) as c:
    obs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 2.0]])
    queries = [
        Query(obs, [[0.1], [0.2]], [[-1.0], [-1.0]], seed=1),
        Query([math.nan, 0.0, 0.0], [0.0], [0.0], seed=2),
        Query(obs[1], [0.2], [-1.0], seed=3, request_id=42),
        Query(obs, [[0.1], [0.2]], [[-1.0], [-1.0]], method="gaussian-product", seed=4),
    ]
    replies = list(c.intersect_stream(iter(queries)))
    out["ids"] = [r.request_id for r in replies]
    out["errors"] = [r.error.code.name if r.error else None for r in replies]
    out["shapes"] = [list(r.intersection.actions.shape) if r.intersection else None
                     for r in replies]
    unary = c.intersect(obs, [[0.1], [0.2]], [[-1.0], [-1.0]], seed=1)
    out["same_as_unary"] = bool(np.array_equal(unary.actions, replies[0].intersection.actions))
    out["nan_message"] = "NaN" in replies[1].error.details

    # A generator of queries, ended early by the caller: the call is cancelled, nothing hangs.
    def forever():
        i = 0
        while True:
            yield Query([1.0, 0.0, 0.0], [0.0], [-1.0], seed=i)
            i += 1
    taken = []
    for r in c.intersect_stream(forever()):
        taken.append(r.request_id)
        if len(taken) == 20:
            break
    out["taken"] = taken == list(range(20))

    got = []
    try:
        for r in c.intersect_stream([Query([1.0, 0.0, 0.0], [0.0], [0.0]),
                                     Query([1.0, 0.0], [0.0], [0.0]),
                                     Query([1.0, 0.0, 0.0], [0.0], [0.0])]):
            got.append(r.request_id)
        out["bad_width"] = "no error"
    except ValueError as e:
        out["bad_width"] = f"ValueError after {got}: {e}"
    out["still_serving"] = list(c.intersect([1.0, 0.0, 0.0], [0.0], [0.0]).actions.shape)
report(out)
