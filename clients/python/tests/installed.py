"""The client that the tests run is the installed package (as a user installs it), not the
source tree, it is the same as the source tree (scripts/bootstrap-python-client reinstalls it
when the sources change), and it is marked as typed (PEP 561).

    python installed.py CLIENT_DIR
"""
import filecmp
import os
import sys

import selftransfer.v1.advisor_pb2
import selftransfer_client

from checks import report

source = os.path.realpath(sys.argv[1])
installed = os.path.dirname(os.path.realpath(selftransfer_client.__file__))
site = os.path.dirname(installed)
stale = []
for pkg in ["selftransfer_client", "selftransfer", "selftransfer/v1"]:
    names = [n for n in os.listdir(os.path.join(source, pkg))
             if os.path.isfile(os.path.join(source, pkg, n)) and not n.endswith(".pyc")]
    _, mismatch, missing = filecmp.cmpfiles(os.path.join(source, pkg), os.path.join(site, pkg),
                                            names, shallow=False)
    stale += [f"{pkg}/{n}" for n in mismatch + missing]
report({
    "from_source_tree": installed.startswith(source + os.sep),
    "same_as_source": stale,
    "typed": [os.path.isfile(os.path.join(site, p)) for p in
              ["selftransfer_client/py.typed", "selftransfer/py.typed",
               "selftransfer/v1/advisor_pb2.pyi"]],
    "pb_next_to_client": os.path.dirname(selftransfer.v1.advisor_pb2.__file__).startswith(site),
    "version": selftransfer_client.__version__,
})
