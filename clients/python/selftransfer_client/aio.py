"""The asyncio client (grpc.aio): the blocking client's methods as coroutines."""
from __future__ import annotations

from typing import Any, AsyncIterable, AsyncIterator, Iterable, Optional, Union

import grpc
import grpc.aio
import numpy.typing as npt

from selftransfer.v1 import advisor_pb2 as pb

from . import _common as c
from ._common import Actions, Blob, Info, Intersection, Loaded, Query, Samples, StreamReply


class AsyncAdvisorClient(c.ClientBase):
    """`AdvisorClient` for asyncio: the same arguments and methods, awaited; `intersect_stream`
    is an async iterator and takes an iterable or an async iterable of queries. Create it in the
    event loop that uses it.

        async with AsyncAdvisorClient("127.0.0.1:50051") as advisor:
            r = await advisor.intersect(obs, mean, log_std)
    """

    _api = grpc.aio

    async def close(self) -> None:
        await self._channel.close()

    async def __aenter__(self) -> AsyncAdvisorClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _call(self, method: Any, request: Any, timeout_s: Optional[float] = None) -> Any:
        try:
            return await method(request, timeout=timeout_s or self._timeout,
                                metadata=self._metadata)
        except grpc.RpcError as e:
            raise c.error(e) from None

    async def _shapes(self) -> Info:
        return self._info or await self.info()

    async def info(self) -> Info:
        self._info = c.parse_info(await self._call(self._stub.Info, pb.InfoRequest()))
        return self._info

    async def intersect(self, obs: npt.ArrayLike, mean: npt.ArrayLike, log_std: npt.ArrayLike,
                        *, method: str = "sampled", candidates: Optional[int] = None,
                        psi: Optional[float] = None, seed: Optional[int] = None,
                        request_id: Optional[int] = None) -> Intersection:
        info = await self._shapes()
        req = c.intersect_request(info, Query(obs, mean, log_std, method, candidates, psi, seed,
                                              request_id))
        return c.parse_intersection(info, await self._call(self._stub.Intersect, req))

    async def intersect_stream(self, queries: Union[Iterable[Query], AsyncIterable[Query]],
                               timeout_s: Optional[float] = None) -> AsyncIterator[StreamReply]:
        info = await self._shapes()
        box = c.Outbox(info)
        call = self._stub.IntersectStream(box.async_requests(queries), timeout=timeout_s,
                                          metadata=self._metadata)
        try:
            async for r in call:
                yield c.parse_stream_reply(info, r)
        except grpc.RpcError as e:
            box.raise_error()
            raise c.error(e) from None
        finally:
            call.cancel()
        box.raise_error()

    async def sample_actions(self, obs: npt.ArrayLike, count: Optional[int] = None,
                             seed: Optional[int] = None) -> Samples:
        info = await self._shapes()
        req = c.sample_request(info, obs, count, seed)
        return c.parse_samples(info, await self._call(self._stub.SampleActions, req))

    async def act(self, obs: npt.ArrayLike, deterministic: bool = False,
                  seed: Optional[int] = None) -> Actions:
        info = await self._shapes()
        req = c.act_request(info, obs, deterministic, seed)
        return c.parse_actions(info, await self._call(self._stub.Act, req))

    async def load_advisor(self, version: int, *, snapshot: Optional[Blob] = None,
                           torchscript: Optional[Blob] = None,
                           timeout_s: Optional[float] = 60.0) -> Loaded:
        req = c.load_request(version, snapshot, torchscript)
        return c.parse_loaded(await self._call(self._stub.LoadAdvisor, req, timeout_s))
