#!/usr/bin/env python3
"""Regenerates the protobuf and gRPC modules under selftransfer/v1/ from ../../proto, with type
stubs (.pyi) for the protobuf ones.

    pip install grpcio-tools==1.86.0 && python generate.py [--out DIR]

The generated modules are committed (so that `pip install clients/python` needs no protoc);
the test suite regenerates them into a temporary folder and checks that nothing changed.
"""
import argparse
import os
import sys

from grpc_tools import protoc

HERE = os.path.dirname(os.path.abspath(__file__))
PROTO_ROOT = os.path.join(HERE, "..", "..", "proto")
FILES = ["selftransfer/v1/common.proto", "selftransfer/v1/advisor.proto"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default=HERE)
    out = parser.parse_args().out
    os.makedirs(os.path.join(out, "selftransfer", "v1"), exist_ok=True)
    args = ["grpc_tools.protoc", f"-I{PROTO_ROOT}", f"--python_out={out}", f"--pyi_out={out}"]
    # Only the advisor has a service; common.proto holds messages only.
    if protoc.main(args + [FILES[0]]) != 0:
        return 1
    if protoc.main(args + [f"--grpc_python_out={out}", FILES[1]]) != 0:
        return 1
    for pkg in ["selftransfer", "selftransfer/v1"]:
        open(os.path.join(out, pkg, "__init__.py"), "a").close()
    open(os.path.join(out, "selftransfer", "py.typed"), "a").close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
