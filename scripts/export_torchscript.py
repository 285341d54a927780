"""Converts one of our actor snapshots (actor.st) into a scripted TorchScript module.

Run it through `scripts/export-torchscript`, which provides the venv that `scripts/import-sb3`
sets up. docs/IMPORT_SB3.md ("Our actors as scripted TorchScript") is the manual.

`selftransfer export` (Rust, through tch) can only *trace* the actor: its weights become
constants (an empty state_dict), the device is fixed to cpu and the argument is `argument_1`.
This tool writes a `torch.jit.script` of an nn.Module instead: its weights are real parameters
(nn.Linear layers) that `.to(device)` / `.to(dtype)` convert, and it has

    forward(self, obs: Tensor) -> Tuple[Tensor, Tensor]    # mean, log_std: [B, act_dim] each

computing exactly what policy/src/actor.rs's GaussianActor::forward does: the hidden layers
with ReLU after each, one linear head of 2 act_dim outputs split into the pre-tanh mean and the
log_std, the latter clamped to [LOG_STD_MIN, LOG_STD_MAX] = [-20, 2]. The metadata that
policy/src/torchscript_meta.rs reads goes into `_extra_files={"selftransfer.json": ...}`.

The snapshot (policy/src/snapshot.rs): the magic line `SELFTRANSFER-BUNDLE\\n`, a u32 LE header
length, a JSON header {format, kind, meta, payload_len, sha256}, then the payload: the actor's
VarStore as tch's `save_to_stream` writes it, which is a TorchScript archive whose parameters
are named `fc0|weight`, `fc0|bias`, ..., `head|weight`, `head|bias` (tch writes `.` as `|`).
It is read with torch.jit.load (no pickle of arbitrary Python objects is involved), after the
checksum and the metadata have been verified. Whatever does not check out is refused: one line
on stderr, exit code 2.
"""

import argparse
import hashlib
import json
import os
import re
import struct
import sys
from typing import List, Tuple

from torchscript_files import (METADATA_FILE, METADATA_FORMAT, METADATA_VERSION, Refusal,
                               refuse, write_checked)

PROG = "export-torchscript"
# policy/src/snapshot.rs
MAGIC = b"SELFTRANSFER-BUNDLE\n"
BUNDLE_VERSION = 1
MAX_HEADER = 1 << 20
ACTOR_KIND = "gaussian-actor"
MAX_WIDTH = 1 << 16
MAX_HIDDEN_LAYERS = 64
# policy/src/actor.rs
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
# How many folders (the snapshot's own, then its parents) are searched for the run's
# config.toml, as `trained_env` in cli/src/eval.rs does: actor.st, step-N/, checkpoints/, run/.
CONFIG_SEARCH_DEPTH = 3
CHECK_SAMPLES = 100
TOLERANCE = 1e-6




# ---- which snapshot ---------------------------------------------------------------------------


def checkpoint_dirs(root: str) -> List[str]:
    """learner/sac/src/checkpoint.rs `list`: `step-*` folders (not `.tmp`) holding state.json,
    sorted by name (the step is zero-padded, so that is oldest first)."""
    try:
        names = os.listdir(root)
    except OSError:
        return []
    dirs = [os.path.join(root, n) for n in names
            if n.startswith("step-") and ".tmp" not in n
            and os.path.isfile(os.path.join(root, n, "state.json"))]
    return sorted(dirs)


def resolve_snapshot(path: str) -> str:
    """The actor snapshot that `path` names, as cli/src/eval.rs `load_actor` resolves it: a file
    is itself; a folder with `checkpoints/` (a run) or of `step-*` folders gives its latest
    checkpoint's actor.st; a folder without any (a checkpoint folder, a finished run without
    checkpoints) gives its own actor.st."""
    if not os.path.exists(path):
        refuse(f"{path}: no such file or folder")
    if not os.path.isdir(path):
        return path
    root = os.path.join(path, "checkpoints")
    if not os.path.isdir(root):
        root = path
    dirs = checkpoint_dirs(root)
    if dirs:
        return os.path.join(dirs[-1], "actor.st")
    if os.path.isfile(os.path.join(path, "actor.st")):
        return os.path.join(path, "actor.st")
    refuse(f"{path} holds no checkpoint (no checkpoints/step-*/ and no actor.st)")


# ---- the snapshot ------------------------------------------------------------------------------


def read_bundle(path: str, data: bytes, kind: str) -> Tuple[dict, bytes]:
    """policy/src/snapshot.rs `parse_bundle`: verifies magic, header, kind, length and SHA-256;
    returns (meta, payload). Its error messages are the Rust side's."""
    if not data.startswith(MAGIC):
        if data.startswith(b"PK\x03\x04"):
            refuse(f"{path}: not a selftransfer file (bad magic); it is a zip archive, perhaps "
                   f"already a TorchScript module")
        refuse(f"{path}: not a selftransfer file (bad magic)")
    rest = data[len(MAGIC):]
    if len(rest) < 4:
        refuse(f"{path}: corrupt: truncated header length")
    (header_len,) = struct.unpack("<I", rest[:4])
    if header_len > MAX_HEADER or len(rest) < 4 + header_len:
        refuse(f"{path}: corrupt: header length {header_len} does not fit the file")
    try:
        header = json.loads(rest[4:4 + header_len].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        refuse(f"{path}: corrupt: unreadable header: {e}")
    if not isinstance(header, dict):
        refuse(f"{path}: corrupt: unreadable header: not a JSON object")
    fmt, hkind = header.get("format"), header.get("kind")
    plen, sha = header.get("payload_len"), header.get("sha256")
    if not (isinstance(fmt, int) and isinstance(hkind, str) and isinstance(plen, int)
            and isinstance(sha, str) and "meta" in header):
        refuse(f"{path}: corrupt: unreadable header: it lacks format, kind, meta, payload_len "
               f"or sha256")
    if fmt > BUNDLE_VERSION:
        refuse(f"{path}: format version {fmt} is newer than this tool understands "
               f"({BUNDLE_VERSION})")
    if hkind != kind:
        refuse(f"{path}: holds a {hkind!r}, expected a {kind!r}"
               + (" (use the checkpoint's actor.st)" if hkind == "sac-agent" else ""))
    payload = rest[4 + header_len:]
    if len(payload) != plen:
        refuse(f"{path}: corrupt: payload is {len(payload)} bytes, header says {plen}")
    if hashlib.sha256(payload).hexdigest() != sha:
        refuse(f"{path}: corrupt: checksum mismatch")
    return header["meta"], payload


def actor_config(path: str, meta) -> dict:
    """The ActorConfig of a snapshot's metadata, checked as policy/src/snapshot.rs
    `check_actor_shape` checks it (before anything is allocated)."""
    def bad(reason):
        refuse(f"{path}: invalid actor metadata: {reason}")

    actor = meta.get("actor") if isinstance(meta, dict) else None
    if not isinstance(actor, dict):
        refuse(f"{path}: corrupt: bad actor metadata: no actor configuration")
    obs_dim, act_dim, hidden = actor.get("obs_dim"), actor.get("act_dim"), actor.get("hidden")
    scale = actor.get("action_scale")
    ints = [obs_dim, act_dim] + (hidden if isinstance(hidden, list) else [])
    if not (isinstance(hidden, list) and all(type(x) is int for x in ints)
            and isinstance(scale, dict) and isinstance(scale.get("low"), list)
            and isinstance(scale.get("high"), list)):
        refuse(f"{path}: corrupt: bad actor metadata: obs_dim, act_dim, hidden or action_scale "
               f"missing or of the wrong type")
    for name, w in [("obs_dim", obs_dim), ("act_dim", act_dim)]:
        if not 1 <= w <= MAX_WIDTH:
            bad(f"{name} is {w}; it must be in 1..={MAX_WIDTH}")
    if len(hidden) > MAX_HIDDEN_LAYERS:
        bad(f"{len(hidden)} hidden layers; at most {MAX_HIDDEN_LAYERS} are allowed")
    for i, h in enumerate(hidden):
        if not 1 <= h <= MAX_WIDTH:
            bad(f"hidden layer {i}'s width is {h}; it must be in 1..={MAX_WIDTH}")
    low, high = scale["low"], scale["high"]
    if len(low) != act_dim or len(high) != act_dim:
        bad(f"action_scale has {len(low)} low and {len(high)} high bounds for act_dim {act_dim}")
    import math
    for i, (lo, hi) in enumerate(zip(low, high)):
        ok = (isinstance(lo, (int, float)) and isinstance(hi, (int, float))
              and math.isfinite(lo) and math.isfinite(hi) and lo < hi)
        if not ok:
            bad(f"action_scale bound {i} is [{lo}, {hi}]; bounds must be finite with low < high")
    return {"obs_dim": obs_dim, "act_dim": act_dim, "hidden": list(hidden),
            "low": [float(x) for x in low], "high": [float(x) for x in high]}


def layer_names(config: dict) -> List[str]:
    return [f"fc{i}" for i in range(len(config["hidden"]))] + ["head"]


def layer_shapes(config: dict) -> List[Tuple[int, int]]:
    """(fan_out, fan_in) of each layer, as GaussianActor::new builds them."""
    widths = [config["obs_dim"]] + config["hidden"] + [2 * config["act_dim"]]
    return [(widths[i + 1], widths[i]) for i in range(len(widths) - 1)]


def load_weights(path: str, payload: bytes, config: dict) -> dict:
    """The payload's tensors, by our VarStore names (`fc0.weight`, ..., `head.bias`), checked
    against the architecture the metadata declares."""
    import io

    import torch

    params = 0
    for out_f, in_f in layer_shapes(config):
        params += out_f * in_f + out_f
    if params * 4 > len(payload):
        refuse(f"{path}: invalid actor metadata: the metadata describes {params} parameters "
               f"({params * 4} bytes of f32); the payload holds {len(payload)} bytes")
    try:
        archive = torch.jit.load(io.BytesIO(payload), map_location="cpu")
    except Exception as e:  # noqa: BLE001 - any failure to read the payload is a refusal
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        refuse(f"{path}: weights do not fit: the payload is not tch's tensor archive ({first})")
    found = {}
    for name, t in list(archive.named_parameters()) + list(archive.named_buffers()):
        found[name.replace("|", ".")] = t.detach().clone()
    want = {}
    for name, (out_f, in_f) in zip(layer_names(config), layer_shapes(config)):
        want[f"{name}.weight"] = (out_f, in_f)
        want[f"{name}.bias"] = (out_f,)
    if set(found) != set(want):
        missing = sorted(set(want) - set(found))
        extra = sorted(set(found) - set(want))
        refuse(f"{path}: weights do not fit: the payload holds {sorted(found)}; the metadata's "
               f"architecture needs {sorted(want)}"
               + (f" (missing {missing})" if missing else "")
               + (f" (unexpected {extra})" if extra else ""))
    for name, shape in want.items():
        t = found[name]
        if tuple(t.shape) != shape:
            refuse(f"{path}: weights do not fit: {name} is {list(t.shape)}, the metadata's "
                   f"architecture needs {list(shape)}")
        if t.dtype != torch.float32:
            refuse(f"{path}: weights do not fit: {name} is {t.dtype}, not float32")
        if not bool(torch.isfinite(t).all()):
            refuse(f"{path}: weights do not fit: {name} holds non-finite values")
    return found


# ---- the env --------------------------------------------------------------------------------


def config_env(snapshot: str) -> Tuple[str | None, str | None]:
    """(env, config.toml path) from the run's config.toml: the first `config.toml` with an `env`
    key in the snapshot's folder or its parents (CONFIG_SEARCH_DEPTH folders in all), as
    cli/src/eval.rs `trained_env` looks. (None, None) where there is none; an unreadable
    config.toml is a Refusal (the caller may fall back on --env)."""
    import tomllib

    d = os.path.dirname(os.path.abspath(snapshot))
    for _ in range(CONFIG_SEARCH_DEPTH):
        cfg = os.path.join(d, "config.toml")
        if os.path.isfile(cfg):
            try:
                with open(cfg, "rb") as f:
                    table = tomllib.load(f)
            except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
                refuse(f"{cfg}: cannot read the run's env from it ({e})")
            env = table.get("env")
            if isinstance(env, str):
                return env, cfg
        parent = os.path.dirname(d)
        if parent == d:
            break
        d = parent
    return None, None


def choose_env(snapshot: str, arg: str | None) -> Tuple[str | None, str]:
    """(env, where it came from): the run's config.toml, else --env, else None. A --env that
    contradicts the run's config.toml is refused."""
    try:
        env, cfg = config_env(snapshot)
    except Refusal as r:
        if arg is None:
            refuse(f"{r}; pass --env to name the env")
        print(f"{PROG}: warning: {r}; using --env {arg}", file=sys.stderr)
        return arg, "--env"
    if env is not None:
        if arg is not None and arg != env:
            refuse(f"--env {arg} contradicts {cfg}, which says env = {env!r}")
        return env, cfg
    if arg is not None:
        return arg, "--env"
    return None, "none known (no config.toml with env, no --env)"


# ---- the module -----------------------------------------------------------------------------


def build_module(config: dict, weights: dict):
    """A torch.jit.script of the actor, with its weights as nn.Linear parameters (state_dict
    keys `trunk.fc0.weight`, ..., `head.weight`, `head.bias`)."""
    from collections import OrderedDict

    import torch
    import torch.nn as nn

    class SelfTransferActor(nn.Module):
        """selftransfer's Gaussian actor (policy/src/actor.rs): forward(obs [B, obs_dim]) ->
        (mean, log_std), each [B, act_dim], of the pre-tanh Gaussian; log_std clamped to
        [log_std_min, log_std_max]. The input is cast to the weights' dtype, as ours does."""

        log_std_min: float
        log_std_max: float
        act_dim: int

        def __init__(self):
            super().__init__()
            layers = []
            for i, (out_f, in_f) in enumerate(layer_shapes(config)[:-1]):
                layers.append((f"fc{i}", nn.Linear(in_f, out_f)))
                layers.append((f"relu{i}", nn.ReLU()))
            self.trunk = nn.Sequential(OrderedDict(layers))
            out_f, in_f = layer_shapes(config)[-1]
            self.head = nn.Linear(in_f, out_f)
            self.log_std_min = LOG_STD_MIN
            self.log_std_max = LOG_STD_MAX
            self.act_dim = config["act_dim"]

        def forward(self, obs: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
            h = self.trunk(obs.to(self.head.weight.dtype))
            out = self.head(h)
            mean = out[..., : self.act_dim]
            log_std = torch.clamp(out[..., self.act_dim:], self.log_std_min, self.log_std_max)
            return mean, log_std

    m = SelfTransferActor()
    with torch.no_grad():
        for name in layer_names(config):
            layer = m.head if name == "head" else getattr(m.trunk, name)
            layer.weight.copy_(weights[f"{name}.weight"])
            layer.bias.copy_(weights[f"{name}.bias"])
    m.eval()
    for p in m.parameters():
        p.requires_grad_(False)
    return torch.jit.script(m)


def reference_forward(config: dict, weights: dict, obs):
    """GaussianActor::forward_layers with the snapshot's tensors, written independently of
    the module (the check compares the two)."""
    import torch

    h = obs
    names = layer_names(config)
    for name in names[:-1]:
        h = torch.relu(torch.nn.functional.linear(h, weights[f"{name}.weight"],
                                                  weights[f"{name}.bias"]))
    out = torch.nn.functional.linear(h, weights["head.weight"], weights["head.bias"])
    mean, log_std = out.chunk(2, -1)
    return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


def check(tmp: str, config: dict, weights: dict, meta: dict) -> float:
    """Reloads the written file: metadata, argument name, parameters, and (mean, log_std) on
    CHECK_SAMPLES observations against the snapshot's own forward. Returns the largest
    difference; a structural mismatch raises SystemExit."""
    import torch

    extra = {METADATA_FILE: ""}
    m = torch.jit.load(tmp, map_location="cpu", _extra_files=extra)
    if json.loads(extra[METADATA_FILE]) != meta:
        raise SystemExit(f"{PROG}: check failed: the metadata read back differs from what was written")
    schema = str(m.forward.schema)
    if not re.search(r"\(\S+ self, Tensor obs\) -> \(?\(Tensor, Tensor\)\)?$", schema):
        raise SystemExit(f"{PROG}: check failed: forward's schema is {schema}")
    sd = m.state_dict()
    for name in layer_names(config):
        prefix = "head" if name == "head" else f"trunk.{name}"
        for p in ("weight", "bias"):
            if not torch.equal(sd[f"{prefix}.{p}"], weights[f"{name}.{p}"]):
                raise SystemExit(f"{PROG}: check failed: {prefix}.{p} differs from the snapshot's {name}.{p}")
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(CHECK_SAMPLES, config["obs_dim"], generator=g) * 3.0
    with torch.no_grad():
        mean, log_std = m(obs)
        ref_mean, ref_log_std = reference_forward(config, weights, obs)
    if mean.shape != (CHECK_SAMPLES, config["act_dim"]) or log_std.shape != mean.shape:
        raise SystemExit(f"{PROG}: check failed: forward gives {list(mean.shape)} and "
                         f"{list(log_std.shape)}")
    return max(float((mean - ref_mean).abs().max()), float((log_std - ref_log_std).abs().max()))



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog=PROG,
        description="Converts a selftransfer actor snapshot (actor.st, a checkpoint folder, or a "
                    "run folder: its latest checkpoint) into a scripted TorchScript module with "
                    "real parameters: forward(obs) -> (mean, log_std) of the pre-tanh Gaussian, "
                    "metadata in the extra file selftransfer.json. Exit 2: refused (one line "
                    "says why) or bad usage; 1: the check failed or an I/O error.")
    ap.add_argument("checkpoint", metavar="CHECKPOINT",
                    help="an actor snapshot (actor.st), a checkpoint folder, or a run folder")
    ap.add_argument("--out", required=True, metavar="ACTOR.pt", help="the TorchScript file to write")
    ap.add_argument("--env", metavar="ENV",
                    help="the env to record in the metadata where the snapshot has no run "
                         "config.toml naming it (default there: null)")
    a = ap.parse_args(argv)

    out = os.path.abspath(a.out)
    if os.path.isdir(out):
        print(f"{PROG}: --out {a.out} is a folder", file=sys.stderr)
        return 2
    if not os.path.isdir(os.path.dirname(out)):
        print(f"{PROG}: {os.path.dirname(out)}: no such folder for --out", file=sys.stderr)
        return 2

    try:
        snapshot = resolve_snapshot(a.checkpoint)
        try:
            with open(snapshot, "rb") as f:
                data = f.read()
        except FileNotFoundError:
            refuse(f"{snapshot}: no such file")
        except OSError as e:
            print(f"{PROG}: {snapshot}: {e.strerror}", file=sys.stderr)
            return 1
        bundle_meta, payload = read_bundle(snapshot, data, ACTOR_KIND)
        config = actor_config(snapshot, bundle_meta)

        import torch

        torch.set_num_threads(1)
        weights = load_weights(snapshot, payload, config)
        env, env_from = choose_env(snapshot, a.env)
    except Refusal as r:
        print(f"{PROG}: refused: {r}", file=sys.stderr)
        return 2

    version = bundle_meta.get("policy_version")
    note = bundle_meta.get("note") or ""
    meta = {
        "format": METADATA_FORMAT,
        "version": METADATA_VERSION,
        "obs_dim": config["obs_dim"],
        "act_dim": config["act_dim"],
        "action_low": config["low"],
        "action_high": config["high"],
        "env": env,
        "source": f"selftransfer scripts/{PROG} of {snapshot} (policy_version {version}"
                  + (f", {note}" if note else "") + ")",
    }
    print(f"{PROG}: {snapshot}: obs_dim {config['obs_dim']}, act_dim {config['act_dim']}, "
          f"hidden {config['hidden']} ReLU, actions in {config['low']}..{config['high']}, "
          f"policy_version {version}; env {env!r} (from {env_from})")

    module = build_module(config, weights)

    def checked(tmp: str) -> Tuple[bool, str]:
        diff = check(tmp, config, weights, meta)
        ok = diff <= TOLERANCE
        return ok, (f"check on {CHECK_SAMPLES} observations: max |(mean, log_std) - the "
                    f"snapshot's| = {diff:.3g} (tolerance {TOLERANCE:g}): "
                    f"{'ok' if ok else 'FAILED'}")

    return write_checked(PROG, module, out, a.out, meta, checked)


if __name__ == "__main__":
    sys.exit(main())
