"""A client for selftransfer's frozen-advisor service (selftransfer.v1.AdvisorService).

    from selftransfer_client import AdvisorClient
    with AdvisorClient("127.0.0.1:50051") as advisor:
        info = advisor.info()
        r = advisor.intersect(obs=[1.0, 0.0, 0.0], mean=[0.1], log_std=[-1.0])
        r.actions[0], r.sources[0], r.accepted_index[0]

Observations, means and log standard deviations are numpy arrays or lists: 1-D for one state,
2-D for a batch of rows; results are numpy arrays of rows, one per state. Actions come back
squashed into [-1, 1] (`scale_action` maps them onto `info().action_low/high`).
`AsyncAdvisorClient` is the same client for asyncio (grpc.aio).

Errors raise `AdvisorError` with the gRPC status code (INVALID_ARGUMENT for NaN or
infinite values, OUT_OF_RANGE for too many candidates, UNAUTHENTICATED for LoadAdvisor
without the admin token, ...), after gRPC's own retries of UNAVAILABLE and RESOURCE_EXHAUSTED. Rows of the wrong
width raise ValueError before anything is sent.
"""
from ._common import (METHODS, SOURCES, Actions, AdvisorError, Info, Intersection, Loaded,
                      Query, Samples, StreamReply, scale_action)
from .aio import AsyncAdvisorClient
from .client import AdvisorClient

__version__ = "0.2.0"
__all__ = [
    "AdvisorClient", "AsyncAdvisorClient", "AdvisorError", "Actions", "Info", "Intersection",
    "Loaded", "Query", "Samples", "StreamReply", "METHODS", "SOURCES", "scale_action",
]
