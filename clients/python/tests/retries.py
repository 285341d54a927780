"""The client's retries are gRPC's own (the channel's service config), against a stand-in
AdvisorService in this process whose Info fails a set number of times with a given code before
it answers: UNAVAILABLE and RESOURCE_EXHAUSTED are retried up to `retries` times, other codes
and `retries=0` are not, and the blocking and asyncio clients behave alike.

    python retries.py
"""
import asyncio
from concurrent import futures

import grpc

from checks import outcome, report
from selftransfer.v1 import advisor_pb2 as pb
from selftransfer.v1 import advisor_pb2_grpc as pb_grpc
from selftransfer_client import AdvisorClient, AdvisorError, AsyncAdvisorClient


class Flaky(pb_grpc.AdvisorServiceServicer):
    def __init__(self):
        self.failures, self.code, self.calls, self.metadata = 0, grpc.StatusCode.OK, 0, []

    def arm(self, failures: int, code: grpc.StatusCode) -> None:
        self.failures, self.code, self.calls = failures, code, 0

    def Info(self, request, context):
        self.calls += 1
        self.metadata.append(dict(context.invocation_metadata()).get("authorization"))
        if self.calls <= self.failures:
            context.abort(self.code, f"failure {self.calls}")
        return pb.InfoResponse(obs_dim=3, act_dim=1, advisor_version=self.calls)


flaky = Flaky()
server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
pb_grpc.add_AdvisorServiceServicer_to_server(flaky, server)
port = server.add_insecure_port("127.0.0.1:0")
server.start()
addr = f"127.0.0.1:{port}"


def attempts(failures: int, code: grpc.StatusCode, retries: int = 4) -> str:
    flaky.arm(failures, code)
    with AdvisorClient(addr, retries=retries, token="t0ken") as c:
        result = outcome(c.info)
    return f"{result} after {flaky.calls}"


async def async_attempts(failures: int, code: grpc.StatusCode) -> str:
    flaky.arm(failures, code)
    async with AsyncAdvisorClient(addr) as c:
        try:
            await c.info()
            result = "OK"
        except AdvisorError as e:
            result = e.code.name
    return f"{result} after {flaky.calls}"


U, R = grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.RESOURCE_EXHAUSTED
out = {
    "unavailable_twice": attempts(2, U),
    "exhausted_four_times": attempts(4, R),
    "exhausted_always": attempts(100, R),
    "no_retries": attempts(1, R, retries=0),
    "two_retries": attempts(100, U, retries=2),
    "invalid_argument": attempts(3, grpc.StatusCode.INVALID_ARGUMENT),
    "async_exhausted_twice": asyncio.run(async_attempts(2, R)),
    "too_many_retries": outcome(lambda: AdvisorClient(addr, retries=5)),
    "authorization": sorted(set(m for m in flaky.metadata if m)),
}
server.stop(None)
report(out)
