"""What scripts/import_sb3.py and scripts/export_torchscript.py share: the advisor metadata
that policy/src/torchscript_meta.rs reads, the one-line refusal, and the checked, atomic write
of a TorchScript module."""
import json
import os
import shutil
import sys
import tempfile
from typing import Callable, Tuple

# policy/src/torchscript_meta.rs
METADATA_FILE = "selftransfer.json"
METADATA_FORMAT = "selftransfer-advisor"
METADATA_VERSION = 1


class Refusal(Exception):
    """An input the tool will not convert: printed as one line, exit code 2."""


def refuse(msg: str):
    raise Refusal(msg)


def fsync(path: str):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_checked(prog: str, module, out: str, shown: str, meta: dict,
                  check: Callable[[str], Tuple[bool, str]]) -> int:
    """Saves `module` with `meta` as its extra file into a fresh folder beside `out` (same file
    system, so the rename is atomic; same file name, so the archive inside is named as a direct
    save would name it), runs `check` on the written file (it returns ok and the line to
    print), and renames it onto `out` only if the check passes. Returns the exit code."""
    tmp_dir = tempfile.mkdtemp(prefix=f".{prog}-", dir=os.path.dirname(out))
    tmp = os.path.join(tmp_dir, os.path.basename(out))
    try:
        module.save(tmp, _extra_files={METADATA_FILE: json.dumps(meta)})
        fsync(tmp)
        ok, line = check(tmp)
        print(f"{prog}: {line}")
        if not ok:
            print(f"{prog}: check failed; {shown} not written", file=sys.stderr)
            return 1
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    print(f"{prog}: wrote {shown} ({os.path.getsize(out)} bytes)")
    return 0
