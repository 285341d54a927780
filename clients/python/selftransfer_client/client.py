"""The blocking client."""
from __future__ import annotations

from typing import Any, Iterable, Iterator, Optional

import grpc
import numpy.typing as npt

from selftransfer.v1 import advisor_pb2 as pb

from . import _common as c
from ._common import Actions, Blob, Info, Intersection, Loaded, Query, Samples, StreamReply


class AdvisorClient(c.ClientBase):
    """A channel to one advisor service.

        AdvisorClient(addr, *, timeout_s=5.0, retries=4, token=None, tls=False,
                      root_certificates=None, private_key=None, certificate_chain=None,
                      tls_server_name=None)

    `addr` is host:port. TLS: `root_certificates` (the CA: PEM bytes, PEM text or a path), or
    `tls=True` for the system's CAs; `private_key` and `certificate_chain` for a client
    certificate; `tls_server_name` to check another name than the host dialled. `token` is sent
    as `authorization: Bearer <token>` (LoadAdvisor needs the admin token). Each unary call has
    a deadline of `timeout_s`, within which gRPC retries UNAVAILABLE and RESOURCE_EXHAUSTED up to
    `retries` (0..=4) times with exponential backoff."""

    _api = grpc

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> AdvisorClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, method: Any, request: Any, timeout_s: Optional[float] = None) -> Any:
        try:
            return method(request, timeout=timeout_s or self._timeout, metadata=self._metadata)
        except grpc.RpcError as e:
            raise c.error(e) from None

    def _shapes(self) -> Info:
        return self._info or self.info()

    def info(self) -> Info:
        """The environment, its dimensions and bounds, the advisor's version and the limits."""
        self._info = c.parse_info(self._call(self._stub.Info, pb.InfoRequest()))
        return self._info

    def intersect(self, obs: npt.ArrayLike, mean: npt.ArrayLike, log_std: npt.ArrayLike, *,
                  method: str = "sampled", candidates: Optional[int] = None,
                  psi: Optional[float] = None, seed: Optional[int] = None,
                  request_id: Optional[int] = None) -> Intersection:
        """Continuous Policy Intersection of the learner's pre-tanh Gaussian (mean, log_std)
        with the advisor's, per state. 1-D arrays are one state, 2-D ones a batch of rows."""
        info = self._shapes()
        req = c.intersect_request(info, Query(obs, mean, log_std, method, candidates, psi, seed,
                                              request_id))
        return c.parse_intersection(info, self._call(self._stub.Intersect, req))

    def intersect_stream(self, queries: Iterable[Query],
                         timeout_s: Optional[float] = None) -> Iterator[StreamReply]:
        """`IntersectStream`: one reply per query, in order, as they come. A query that the
        server refuses gets a reply with `error` set, and the stream goes on. No deadline unless
        `timeout_s`; leaving the loop early cancels the call."""
        info = self._shapes()
        box = c.Outbox(info)
        call = self._stub.IntersectStream(box.requests(queries), timeout=timeout_s,
                                          metadata=self._metadata)
        try:
            for r in call:
                yield c.parse_stream_reply(info, r)
        except grpc.RpcError as e:
            box.raise_error()
            raise c.error(e) from None
        finally:
            call.cancel()
        box.raise_error()

    def sample_actions(self, obs: npt.ArrayLike, count: Optional[int] = None,
                       seed: Optional[int] = None) -> Samples:
        """`count` actions drawn from the advisor for one observation."""
        info = self._shapes()
        req = c.sample_request(info, obs, count, seed)
        return c.parse_samples(info, self._call(self._stub.SampleActions, req))

    def act(self, obs: npt.ArrayLike, deterministic: bool = False,
            seed: Optional[int] = None) -> Actions:
        """The advisor's own actions (squashed into [-1, 1]) and Gaussians, per state."""
        info = self._shapes()
        req = c.act_request(info, obs, deterministic, seed)
        return c.parse_actions(info, self._call(self._stub.Act, req))

    def load_advisor(self, version: int, *, snapshot: Optional[Blob] = None,
                     torchscript: Optional[Blob] = None,
                     timeout_s: Optional[float] = 60.0) -> Loaded:
        """Replaces the advisor with a snapshot (`actor.st`) or a TorchScript module (bytes or
        a path) as `version`, which must exceed the current one. Needs the admin `token`."""
        req = c.load_request(version, snapshot, torchscript)
        return c.parse_loaded(self._call(self._stub.LoadAdvisor, req, timeout_s))
