"""What the test scripts beside this file share. Each script is run by
tests/tests/python_client.rs with the venv's python (the client installed as a package, not
imported from the source tree) and prints one JSON line of outcomes for the Rust test to check."""
import json
from typing import Any, Callable, Dict

from selftransfer_client import AdvisorError


def outcome(f: Callable[[], Any]) -> str:
    """"OK", the gRPC status code's name of an AdvisorError, or "ValueError"."""
    try:
        f()
        return "OK"
    except AdvisorError as e:
        return e.code.name
    except ValueError:
        return "ValueError"


def report(out: Dict[str, Any]) -> None:
    print(json.dumps(out))
