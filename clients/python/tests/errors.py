"""Bad input against a live advisor: the server's status codes, and ValueError before sending.

    python errors.py ADDR
"""
import math
import sys

from checks import outcome, report
from selftransfer_client import AdvisorClient

c = AdvisorClient(sys.argv[1], retries=0)
out = {}
out["nan"] = outcome(lambda: c.intersect([[math.nan, 0, 0]], [[0.0]], [[0.0]]))
out["too_many"] = outcome(lambda: c.intersect([[1, 0, 0]], [[0.0]], [[0.0]], candidates=10**7))
out["bad_log_std"] = outcome(lambda: c.intersect([1, 0, 0], [0.0], [5.0]))
out["width"] = outcome(lambda: c.intersect([[1, 0]], [[0.0]], [[0.0]]))
out["rows"] = outcome(lambda: c.intersect([[1, 0, 0]] * 2, [[0.0]] * 3, [[0.0]] * 2))
out["method"] = outcome(lambda: c.intersect([1, 0, 0], [0.0], [0.0], method="best"))
out["sample_width"] = outcome(lambda: c.sample_actions([1, 0, 0, 0]))
out["load_neither"] = outcome(lambda: c.load_advisor(1))
out["ok"] = outcome(lambda: c.intersect([[1, 0, 0]], [[0.0]], [[0.0]], seed=7))
a = c.intersect([[1, 0, 0]] * 3, [[0.0]] * 3, [[-1.0]] * 3, seed=7)
b = c.intersect([[1, 0, 0]] * 3, [[0.0]] * 3, [[-1.0]] * 3, seed=7)
out["reproducible"] = bool((a.actions == b.actions).all()) and a.actions.shape == (3, 1)
c.close()
out["dead"] = outcome(lambda: AdvisorClient(sys.argv[2], timeout_s=2.0).info())
report(out)
