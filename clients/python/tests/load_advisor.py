"""LoadAdvisor through the client against an advisor with an admin token: refused without the
token and with a wrong one (UNAUTHENTICATED), a snapshot that is not one is INVALID_ARGUMENT,
a real one (a path, then bytes) is loaded, answers carry its version, and a version that does
not increase is FAILED_PRECONDITION.

    python load_advisor.py ADDR TOKEN SNAPSHOT_PATH
"""
import pathlib
import sys

from checks import outcome, report
from selftransfer_client import AdvisorClient

addr, token, snapshot = sys.argv[1:4]
out = {}
with AdvisorClient(addr) as anonymous, AdvisorClient(addr, token="guess") as wrong, \
        AdvisorClient(addr, token=token) as admin:
    out["no_token"] = outcome(lambda: anonymous.load_advisor(1, snapshot=snapshot))
    out["wrong_token"] = outcome(lambda: wrong.load_advisor(1, snapshot=snapshot))
    out["garbage"] = outcome(lambda: admin.load_advisor(1, snapshot=b"not a snapshot"))
    out["version_before"] = anonymous.info().advisor_version
    loaded = admin.load_advisor(5, snapshot=snapshot)
    out["loaded"] = [loaded.advisor_version, loaded.previous_version]
    info = anonymous.info()
    out["info"] = [info.advisor_version, info.advisor_origin]
    out["answer_version"] = anonymous.intersect([1.0, 0.0, 0.0], [0.0], [-1.0]).advisor_version
    out["stale"] = outcome(lambda: admin.load_advisor(3, snapshot=pathlib.Path(snapshot)))
    again = admin.load_advisor(6, snapshot=pathlib.Path(snapshot).read_bytes())
    out["bytes"] = [again.advisor_version, again.previous_version]
report(out)
