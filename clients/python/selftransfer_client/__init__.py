"""A small client for selftransfer's frozen-advisor service (selftransfer.v1.AdvisorService).

    from selftransfer_client import AdvisorClient
    with AdvisorClient("127.0.0.1:50051") as advisor:
        info = advisor.info()
        answer = advisor.intersect(obs=[[1.0, 0.0, 0.0]], mean=[[0.1]], log_std=[[-1.0]])
        answer.actions[0], answer.sources[0], answer.accepted_index[0]

Observations, means and log standard deviations are lists of rows (one per state); actions come
back squashed into [-1, 1] (scale them to the environment's bounds, `info().action_low/high`).
Errors raise `AdvisorError` with the gRPC status code (INVALID_ARGUMENT for wrong shapes or NaN,
OUT_OF_RANGE for too many candidates, RESOURCE_EXHAUSTED when the server sheds load, ...);
UNAVAILABLE and RESOURCE_EXHAUSTED are retried with exponential backoff first.
"""
from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass
from typing import List, Optional, Sequence

import grpc

from selftransfer.v1 import advisor_pb2 as pb
from selftransfer.v1 import advisor_pb2_grpc as pb_grpc

__all__ = ["AdvisorClient", "AdvisorError", "Info", "Intersection", "METHODS", "SOURCES"]

METHODS = {
    "default": pb.INTERSECTION_METHOD_UNSPECIFIED,
    "sampled": pb.INTERSECTION_METHOD_SAMPLED,
    "gaussian-product": pb.INTERSECTION_METHOD_GAUSSIAN_PRODUCT,
    "min": pb.INTERSECTION_METHOD_MIN,
    "ppr": pb.INTERSECTION_METHOD_PPR,
}
SOURCES = {
    pb.ACTION_SOURCE_UNSPECIFIED: "unspecified",
    pb.ACTION_SOURCE_ADVISOR: "advisor",
    pb.ACTION_SOURCE_LEARNER: "learner",
    pb.ACTION_SOURCE_PRODUCT: "product",
}
RETRIED = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.RESOURCE_EXHAUSTED)


class AdvisorError(Exception):
    """A call failed: `code` is the grpc.StatusCode, `details` the server's message."""

    def __init__(self, code: grpc.StatusCode, details: str):
        super().__init__(f"{code.name}: {details}")
        self.code = code
        self.details = details


@dataclass
class Info:
    env: str
    obs_dim: int
    act_dim: int
    action_low: List[float]
    action_high: List[float]
    advisor_version: int
    default_candidates: int
    max_candidates: int
    max_states_per_request: int
    max_candidates_per_request: int


@dataclass
class Intersection:
    actions: List[List[float]]
    sources: List[str]
    accepted_index: List[int]
    examined: List[int]
    advisor_version: int


def _flat(rows: Sequence[Sequence[float]], width: int, name: str) -> List[float]:
    out: List[float] = []
    for r in rows:
        if len(r) != width:
            raise ValueError(f"{name}: a row has {len(r)} values, expected {width}")
        out.extend(float(x) for x in r)
    return out


class AdvisorClient:
    """A channel to one advisor service, with retries on transient errors."""

    def __init__(self, addr: str, timeout_s: float = 5.0, retries: int = 4,
                 token: Optional[str] = None):
        self._channel = grpc.insecure_channel(addr, options=[
            ("grpc.max_receive_message_length", 64 << 20),
            ("grpc.max_send_message_length", 64 << 20),
        ])
        self._stub = pb_grpc.AdvisorServiceStub(self._channel)
        self._timeout = timeout_s
        self._retries = retries
        self._metadata = [("authorization", f"Bearer {token}")] if token else None
        self._info: Optional[Info] = None

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "AdvisorClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, method, request):
        delay = 0.05
        for attempt in range(self._retries + 1):
            try:
                return method(request, timeout=self._timeout, metadata=self._metadata)
            except grpc.RpcError as e:  # grpc.Call carries code() and details()
                code = e.code()
                if code in RETRIED and attempt < self._retries:
                    time.sleep(delay * (1.0 + random.random()))
                    delay *= 2.0
                    continue
                raise AdvisorError(code, e.details() or "") from None
        raise AssertionError("unreachable")

    def info(self) -> Info:
        r = self._call(self._stub.Info, pb.InfoRequest())
        self._info = Info(
            env=r.env.name,
            obs_dim=r.obs_dim,
            act_dim=r.act_dim,
            action_low=list(r.env.action_space.low),
            action_high=list(r.env.action_space.high),
            advisor_version=r.advisor_version,
            default_candidates=r.default_candidates,
            max_candidates=r.max_candidates,
            max_states_per_request=r.max_states_per_request,
            max_candidates_per_request=r.max_candidates_per_request,
        )
        return self._info

    def intersect(self, obs: Sequence[Sequence[float]], mean: Sequence[Sequence[float]],
                  log_std: Sequence[Sequence[float]], method: str = "sampled",
                  candidates: Optional[int] = None, psi: Optional[float] = None,
                  seed: Optional[int] = None) -> Intersection:
        """Continuous Policy Intersection for a batch of states: the learner's pre-tanh
        Gaussian (mean, log_std) per state against the advisor's."""
        info = self._info or self.info()
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}: one of {sorted(METHODS)}")
        req = pb.IntersectRequest(
            observations=_flat(obs, info.obs_dim, "obs"),
            learner_mean=_flat(mean, info.act_dim, "mean"),
            learner_log_std=_flat(log_std, info.act_dim, "log_std"),
            method=METHODS[method],
        )
        if candidates is not None:
            req.candidates = candidates
        if psi is not None:
            req.psi = psi
        if seed is not None:
            req.seed = seed
        r = self._call(self._stub.Intersect, req)
        d = info.act_dim
        return Intersection(
            actions=[list(r.actions[i:i + d]) for i in range(0, len(r.actions), d)],
            sources=[SOURCES.get(s, str(s)) for s in r.sources],
            accepted_index=list(r.accepted_index),
            examined=list(r.examined),
            advisor_version=r.advisor_version,
        )

    def act(self, obs: Sequence[Sequence[float]], deterministic: bool = False,
            seed: Optional[int] = None) -> List[List[float]]:
        """The advisor's own actions (squashed, in [-1, 1])."""
        info = self._info or self.info()
        req = pb.ActRequest(observations=_flat(obs, info.obs_dim, "obs"),
                            deterministic=deterministic)
        if seed is not None:
            req.seed = seed
        r = self._call(self._stub.Act, req)
        d = info.act_dim
        return [list(r.actions[i:i + d]) for i in range(0, len(r.actions), d)]


def scale_action(squashed: Sequence[float], low: Sequence[float], high: Sequence[float]):
    """Maps an action in [-1, 1] to the box [low, high]."""
    return [lo + (a + 1.0) * 0.5 * (hi - lo) for a, lo, hi in zip(squashed, low, high)]


