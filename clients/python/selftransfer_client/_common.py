"""What the blocking and the asyncio client share: the result types, the error, the channel's
options and credentials, and the translation between arrays and the protobuf messages."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import (Any, AsyncIterable, AsyncIterator, Dict, Iterable, Iterator, List, Optional,
                    Sequence, Tuple, Union)

import grpc
import numpy as np
import numpy.typing as npt

from selftransfer.v1 import advisor_pb2 as pb
from selftransfer.v1 import advisor_pb2_grpc as pb_grpc

Floats = npt.NDArray[np.float32]
Ints = npt.NDArray[np.int32]
Blob = Union[bytes, str, "os.PathLike[str]"]
"""The bytes themselves, or the path of the file that holds them."""
Pem = Blob
"""PEM bytes, PEM text, or the path of a PEM file."""

SERVICE = "selftransfer.v1.AdvisorService"
METHODS = {
    "default": pb.INTERSECTION_METHOD_UNSPECIFIED,
    "sampled": pb.INTERSECTION_METHOD_SAMPLED,
    "gaussian-product": pb.INTERSECTION_METHOD_GAUSSIAN_PRODUCT,
    "min": pb.INTERSECTION_METHOD_MIN,
    "ppr": pb.INTERSECTION_METHOD_PPR,
}
METHOD_NAMES = {v: k for k, v in METHODS.items()}
SOURCES = {
    pb.ACTION_SOURCE_UNSPECIFIED: "unspecified",
    pb.ACTION_SOURCE_ADVISOR: "advisor",
    pb.ACTION_SOURCE_LEARNER: "learner",
    pb.ACTION_SOURCE_PRODUCT: "product",
}
RETRIED = ("UNAVAILABLE", "RESOURCE_EXHAUSTED")
_CODES = {c.value[0]: c for c in grpc.StatusCode}


class AdvisorError(Exception):
    """A call failed: `code` is the grpc.StatusCode, `details` the server's message."""

    def __init__(self, code: grpc.StatusCode, details: str):
        super().__init__(f"{code.name}: {details}")
        self.code = code
        self.details = details


@dataclass(frozen=True)
class Info:
    env: str
    obs_dim: int
    act_dim: int
    obs_low: Tuple[float, ...]
    obs_high: Tuple[float, ...]
    action_low: Tuple[float, ...]
    action_high: Tuple[float, ...]
    max_episode_steps: int
    advisor_version: int
    advisor_origin: str
    methods: Tuple[str, ...]
    default_candidates: int
    max_candidates: int
    max_states_per_request: int
    max_candidates_per_request: int
    max_message_bytes: int


@dataclass(frozen=True, eq=False)
class Intersection:
    """One answer per state: `actions` is B x act_dim, squashed into [-1, 1]."""

    actions: Floats
    sources: List[str]
    accepted_index: Ints
    examined: npt.NDArray[np.uint32]
    advisor_version: int
    request_id: int
    # Per state: the accepted candidate was the learner's most likely of the N.
    accepted_argmax: npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class Actions:
    """The advisor's own actions (B x act_dim, squashed) and its pre-tanh Gaussian."""

    actions: Floats
    mean: Floats
    log_std: Floats
    advisor_version: int


@dataclass(frozen=True, eq=False)
class Samples:
    """`count` x act_dim independent draws from the advisor for one observation."""

    actions: Floats
    advisor_version: int


@dataclass(frozen=True)
class Loaded:
    advisor_version: int
    previous_version: int


@dataclass(frozen=True, eq=False)
class Query:
    """One `Intersect` request: `obs` (obs_dim values, or B x obs_dim), the learner's pre-tanh
    `mean` and `log_std` (act_dim values, or B x act_dim). `request_id` is echoed back; in a
    stream it defaults to the query's position."""

    obs: npt.ArrayLike
    mean: npt.ArrayLike
    log_std: npt.ArrayLike
    method: str = "sampled"
    candidates: Optional[int] = None
    psi: Optional[float] = None
    seed: Optional[int] = None
    request_id: Optional[int] = None


@dataclass(frozen=True, eq=False)
class StreamReply:
    """One reply of `intersect_stream`, in the order of the queries: the answer, or the error
    that this query alone got (the stream goes on)."""

    request_id: int
    intersection: Optional[Intersection]
    error: Optional[AdvisorError]


def scale_action(squashed: npt.ArrayLike, low: npt.ArrayLike, high: npt.ArrayLike) -> Floats:
    """Maps actions in [-1, 1] (one, or a batch of rows) onto the box [low, high]."""
    a = np.asarray(squashed, dtype=np.float32)
    lo = np.asarray(low, dtype=np.float32)
    return lo + (a + 1.0) * 0.5 * (np.asarray(high, dtype=np.float32) - lo)


# --- the channel -------------------------------------------------------------------------------


def _read(x: Blob, pem: bool) -> bytes:
    if isinstance(x, bytes):
        return x
    if pem and isinstance(x, str) and x.lstrip().startswith("-----BEGIN"):
        return x.encode()
    with open(x, "rb") as f:
        return f.read()


def credentials(tls: bool, root_certificates: Optional[Pem], private_key: Optional[Pem],
                certificate_chain: Optional[Pem]) -> Optional[grpc.ChannelCredentials]:
    """TLS credentials, or None for plaintext. TLS is on with `tls=True` (the system's CAs) or
    with any of the PEM arguments."""
    if (private_key is None) != (certificate_chain is None):
        raise ValueError("private_key and certificate_chain go together")
    if not tls and root_certificates is None and private_key is None:
        return None
    return grpc.ssl_channel_credentials(
        root_certificates=None if root_certificates is None else _read(root_certificates, True),
        private_key=None if private_key is None else _read(private_key, True),
        certificate_chain=None if certificate_chain is None else _read(certificate_chain, True),
    )


def channel_options(retries: int, tls_server_name: Optional[str]) -> List[Tuple[str, object]]:
    """Message limits and gRPC's own retry policy: `retries` more attempts (at most 4) with
    exponential backoff on UNAVAILABLE and RESOURCE_EXHAUSTED, within the call's deadline."""
    if not 0 <= retries <= 4:
        raise ValueError(f"retries must be in 0..=4 (gRPC allows 5 attempts), not {retries}")
    method_config: Dict[str, object] = {"name": [{"service": SERVICE}]}
    if retries > 0:
        method_config["retryPolicy"] = {
            "maxAttempts": retries + 1,
            "initialBackoff": "0.05s",
            "maxBackoff": "2s",
            "backoffMultiplier": 2,
            "retryableStatusCodes": list(RETRIED),
        }
    options: List[Tuple[str, object]] = [
        ("grpc.max_receive_message_length", 64 << 20),
        ("grpc.max_send_message_length", 64 << 20),
        ("grpc.enable_retries", 1 if retries > 0 else 0),
        ("grpc.service_config", json.dumps({"methodConfig": [method_config]})),
    ]
    if tls_server_name is not None:
        options.append(("grpc.ssl_target_name_override", tls_server_name))
    return options


def error(e: grpc.RpcError) -> AdvisorError:
    # Raised errors are grpc.Call (sync) or grpc.aio.AioRpcError: both have code() and details().
    return AdvisorError(e.code(), e.details() or "")


class ClientBase:
    """What both clients hold: the channel (`_api` is grpc or grpc.aio), the stub, the deadline,
    the token's metadata and the dimensions from the last `info()`."""

    _api: Any

    def __init__(self, addr: str, *, timeout_s: float = 5.0, retries: int = 4,
                 token: Optional[str] = None, tls: bool = False,
                 root_certificates: Optional[Pem] = None, private_key: Optional[Pem] = None,
                 certificate_chain: Optional[Pem] = None, tls_server_name: Optional[str] = None):
        creds = credentials(tls, root_certificates, private_key, certificate_chain)
        options = channel_options(retries, tls_server_name)
        self._channel = (self._api.insecure_channel(addr, options=options) if creds is None
                         else self._api.secure_channel(addr, creds, options=options))
        stub = pb_grpc.AdvisorServiceStub  # generated without type hints
        self._stub: Any = stub(self._channel)  # type: ignore[no-untyped-call]
        self._timeout = timeout_s
        self._metadata = (("authorization", f"Bearer {token}"),) if token else None
        self._info: Optional[Info] = None


# --- requests and responses --------------------------------------------------------------------


def _rows(x: npt.ArrayLike, width: int, name: str) -> Floats:
    """`x` as B x width float32 rows: 1-D is one state, 2-D a batch."""
    try:
        a = np.asarray(x, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: not an array of numbers ({e})") from None
    if a.ndim == 1:
        a = a[np.newaxis, :]
    if a.ndim != 2:
        raise ValueError(f"{name}: expected {width} values or rows of them, got shape {a.shape}")
    if a.shape[1] != width:
        raise ValueError(f"{name}: a row has {a.shape[1]} values, expected {width}")
    return a


def _flat(a: Floats) -> List[float]:
    return a.ravel().tolist()


def _split(values: Sequence[float], width: int) -> Floats:
    return np.asarray(values, dtype=np.float32).reshape(-1, width)


def parse_info(r: pb.InfoResponse) -> Info:
    return Info(
        env=r.env.name,
        obs_dim=r.obs_dim,
        act_dim=r.act_dim,
        obs_low=tuple(r.env.observation_space.low),
        obs_high=tuple(r.env.observation_space.high),
        action_low=tuple(r.env.action_space.low),
        action_high=tuple(r.env.action_space.high),
        max_episode_steps=r.env.max_episode_steps,
        advisor_version=r.advisor_version,
        advisor_origin=r.advisor_origin,
        methods=tuple(METHOD_NAMES.get(m, str(m)) for m in r.methods),
        default_candidates=r.default_candidates,
        max_candidates=r.max_candidates,
        max_states_per_request=r.max_states_per_request,
        max_candidates_per_request=r.max_candidates_per_request,
        max_message_bytes=r.max_message_bytes,
    )


def intersect_request(info: Info, q: Query, request_id: int = 0) -> pb.IntersectRequest:
    if q.method not in METHODS:
        raise ValueError(f"unknown method {q.method!r}: one of {sorted(METHODS)}")
    obs = _rows(q.obs, info.obs_dim, "obs")
    mean = _rows(q.mean, info.act_dim, "mean")
    log_std = _rows(q.log_std, info.act_dim, "log_std")
    if not len(obs) == len(mean) == len(log_std):
        raise ValueError(f"obs, mean and log_std have {len(obs)}, {len(mean)} and "
                         f"{len(log_std)} rows: one each per state")
    req = pb.IntersectRequest(
        observations=_flat(obs),
        learner_mean=_flat(mean),
        learner_log_std=_flat(log_std),
        method=METHODS[q.method],
        request_id=request_id if q.request_id is None else q.request_id,
    )
    if q.candidates is not None:
        req.candidates = q.candidates
    if q.psi is not None:
        req.psi = q.psi
    if q.seed is not None:
        req.seed = q.seed
    return req


def parse_intersection(info: Info, r: pb.IntersectResponse) -> Intersection:
    return Intersection(
        actions=_split(r.actions, info.act_dim),
        sources=[SOURCES.get(s, str(s)) for s in r.sources],
        accepted_index=np.asarray(r.accepted_index, dtype=np.int32),
        examined=np.asarray(r.examined, dtype=np.uint32),
        advisor_version=r.advisor_version,
        request_id=r.request_id,
        accepted_argmax=np.asarray(r.accepted_argmax, dtype=np.bool_),
    )


def parse_stream_reply(info: Info, r: pb.IntersectStreamResponse) -> StreamReply:
    if r.HasField("error"):
        code = _CODES.get(r.error.code, grpc.StatusCode.UNKNOWN)
        return StreamReply(r.request_id, None, AdvisorError(code, r.error.message))
    return StreamReply(r.request_id, parse_intersection(info, r.response), None)


def act_request(info: Info, obs: npt.ArrayLike, deterministic: bool,
                seed: Optional[int]) -> pb.ActRequest:
    req = pb.ActRequest(observations=_flat(_rows(obs, info.obs_dim, "obs")),
                        deterministic=deterministic)
    if seed is not None:
        req.seed = seed
    return req


def parse_actions(info: Info, r: pb.ActResponse) -> Actions:
    d = info.act_dim
    return Actions(_split(r.actions, d), _split(r.mean, d), _split(r.log_std, d),
                   r.advisor_version)


def sample_request(info: Info, obs: npt.ArrayLike, count: Optional[int],
                   seed: Optional[int]) -> pb.SampleActionsRequest:
    rows = _rows(obs, info.obs_dim, "obs")
    if len(rows) != 1:
        raise ValueError(f"obs: sample_actions takes one observation, not {len(rows)}")
    req = pb.SampleActionsRequest(observation=_flat(rows))
    if count is not None:
        req.count = count
    if seed is not None:
        req.seed = seed
    return req


def parse_samples(info: Info, r: pb.SampleActionsResponse) -> Samples:
    return Samples(_split(r.actions, info.act_dim), r.advisor_version)


def load_request(version: int, snapshot: Optional[Blob],
                 torchscript: Optional[Blob]) -> pb.LoadAdvisorRequest:
    if (snapshot is None) == (torchscript is None):
        raise ValueError("load_advisor takes one of snapshot= and torchscript=")
    if snapshot is not None:
        return pb.LoadAdvisorRequest(snapshot=_read(snapshot, False), version=version)
    assert torchscript is not None
    return pb.LoadAdvisorRequest(torchscript=_read(torchscript, False), version=version)


def parse_loaded(r: pb.LoadAdvisorResponse) -> Loaded:
    return Loaded(r.advisor_version, r.previous_version)


class Outbox:
    """The stream's requests, built from the caller's queries as gRPC sends them. A query that
    cannot be built (a wrong width), or a failing iterator of queries, ends the requests: the
    exception is kept and raised by `raise_error` once the replies to the queries before it
    have come (gRPC would otherwise swallow it and cancel the call)."""

    def __init__(self, info: Info):
        self.info = info
        self.error: Optional[BaseException] = None

    def requests(self, queries: Iterable[Query]) -> Iterator[pb.IntersectRequest]:
        try:
            for i, q in enumerate(queries):
                yield intersect_request(self.info, q, request_id=i)
        except Exception as e:
            self.error = e

    async def async_requests(
            self, queries: Union[Iterable[Query], AsyncIterable[Query]],
    ) -> AsyncIterator[pb.IntersectRequest]:
        if not isinstance(queries, AsyncIterable):
            for r in self.requests(queries):
                yield r
            return
        try:
            i = 0
            async for q in queries:
                yield intersect_request(self.info, q, request_id=i)
                i += 1
        except Exception as e:
            self.error = e

    def raise_error(self) -> None:
        if self.error is not None:
            raise self.error
