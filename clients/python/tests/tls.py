"""The client against an advisor that serves TLS with a certificate (for localhost and
127.0.0.1) signed by a test CA: trusting that CA (a path, PEM bytes or PEM text) it is served,
by the blocking and the asyncio client; plaintext, another CA and a name that is not in the
certificate are refused.

    python tls.py ADDR CA_PEM OTHER_CA_PEM
"""
import asyncio
import pathlib
import sys

from checks import outcome, report
from selftransfer_client import AdvisorClient, AsyncAdvisorClient

addr, ca, other_ca = sys.argv[1:4]
pem = pathlib.Path(ca).read_bytes()


def info(**kwargs) -> str:
    def call():
        with AdvisorClient(kwargs.pop("addr", addr), timeout_s=3.0, **kwargs) as c:
            assert c.info().env == "pendulum"
            assert c.intersect([1.0, 0.0, 0.0], [0.0], [-1.0], seed=1).actions.shape == (1, 1)
    return outcome(call)


async def async_info() -> str:
    async with AsyncAdvisorClient(addr, root_certificates=pem) as c:
        r = await c.intersect([[1.0, 0.0, 0.0]] * 2, [[0.0]] * 2, [[-1.0]] * 2, seed=1)
        return f"{(await c.info()).env} {r.actions.shape}"


out = {
    "ca_path": info(root_certificates=ca),
    "ca_pathlib": info(root_certificates=pathlib.Path(ca)),
    "ca_bytes": info(root_certificates=pem),
    "ca_text": info(root_certificates=pem.decode()),
    "localhost": info(addr=addr.replace("127.0.0.1", "localhost"), root_certificates=ca),
    "wrong_name": info(root_certificates=ca, tls_server_name="example.org"),
    "plaintext": info(),
    "system_cas": info(tls=True),
    "other_ca": info(root_certificates=other_ca),
    "key_without_chain": info(root_certificates=ca, private_key=pem),
    "async": asyncio.run(async_info()),
}
report(out)
