"""Tests of scripts/export-torchscript on tiny runs trained here with the release binary.

    $(scripts/import-sb3 --python) scripts/sb3/test_export_torchscript.py [WORKDIR]

Trains a pendulum run (600 steps, hidden 32,32, a checkpoint every 300 steps, which lands at
the episode ends 400 and 600) and a hopper run (300 steps, hidden 16,16: 3-D actions) with
`selftransfer train`, converts them with the real entry point, and checks the scripted module
against what the Rust side gives: its state_dict holds the snapshot's weights; its
(mean, log_std) equals `selftransfer export`'s traced module on 100 random observations (1e-5);
the metadata round trip; the argument's name; `.to(dtype)`; `selftransfer eval` of the
converted file against eval of the run; refusals (corrupt, missing, wrong kind, not a
snapshot, a contradicting --env) with one line and exit 2.

The binary: $SELFTRANSFER_BIN, else ~/.cache/selftransfer/target/release/selftransfer. About a
minute on one core. Ends with 'N passed, N failed'; exit code 1 if any failed. It also prints
(without judging) what the binary itself does with metadata: `info` lines.
"""

import hashlib
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
TOOL = os.path.join(HERE, "..", "export-torchscript")
BIN = os.environ.get("SELFTRANSFER_BIN") or os.path.expanduser(
    "~/.cache/selftransfer/target/release/selftransfer")
META_KEYS = {"format", "version", "obs_dim", "act_dim", "action_low", "action_high", "env",
             "source"}

torch.set_num_threads(1)
RESULTS = []
INFO = []


def case(name):
    def wrap(f):
        try:
            f()
            RESULTS.append((name, None))
            print(f"ok      {name}", flush=True)
        except Exception as e:  # noqa: BLE001
            RESULTS.append((name, e))
            print(f"FAILED  {name}: {type(e).__name__}: {e}", flush=True)
        return f
    return wrap


def info(msg):
    INFO.append(msg)
    print(f"info    {msg}", flush=True)


def run(*cmd, check=True):
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(map(str, cmd))}: exit {p.returncode}\n{p.stderr[-2000:]}")
    return p


def tool(*args):
    return run(TOOL, *args, check=False)


def snapshot_tensors(path):
    """The tensors of an actor snapshot, parsed here independently of the tool."""
    import io

    b = open(path, "rb").read()
    assert b.startswith(b"SELFTRANSFER-BUNDLE\n")
    rest = b[20:]
    (n,) = struct.unpack("<I", rest[:4])
    header = json.loads(rest[4:4 + n])
    payload = rest[4 + n:]
    assert hashlib.sha256(payload).hexdigest() == header["sha256"]
    m = torch.jit.load(io.BytesIO(payload))
    return header["meta"], {k.replace("|", "."): v.detach() for k, v in m.named_parameters()}


def latest_actor(run_dir):
    steps = sorted(d for d in os.listdir(os.path.join(run_dir, "checkpoints")) if d.startswith("step-"))
    return os.path.join(run_dir, "checkpoints", steps[-1], "actor.st")


def read_meta(path):
    extra = {"selftransfer.json": ""}
    m = torch.jit.load(path, map_location="cpu", _extra_files=extra)
    return m, extra["selftransfer.json"]


def eval_json(checkpoint, *extra):
    p = run(BIN, "eval", "--checkpoint", checkpoint, "--episodes", 2, "--deterministic",
            "--json", *extra, check=False)
    return p


W = os.path.abspath(sys.argv[1]) if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="export-ts-test-")
os.makedirs(W, exist_ok=True)
print(f"work folder {W}; binary {BIN}", flush=True)
RUNS = {
    # name: (env, train args, act_dim, low, high)
    "pendulum": ("pendulum", ["--steps", 600, "--hidden", "32,32", "--checkpoint-every-steps", 300],
                 1, [-2.0], [2.0]),
    "hopper": ("hopper", ["--steps", 300, "--hidden", "16,16"], 3, [-1.0] * 3, [1.0] * 3),
}
OBS_DIM = {"pendulum": 3, "hopper": 15}
for name, (env, args, *_rest) in RUNS.items():
    d = os.path.join(W, name)
    if not os.path.isfile(os.path.join(d, "actor.st")):
        shutil.rmtree(d, ignore_errors=True)
        run(BIN, "train", "--env", env, "--method", "sac", *args, "--out", d, "--seed", 1,
            "--threads", 1)
    out = os.path.join(W, f"{name}.pt")
    p = tool(d, "--out", out)
    print(p.stdout + p.stderr, end="", flush=True)
    assert p.returncode == 0, f"converting {d}: exit {p.returncode}"
    run(BIN, "export", "--checkpoint", d, "--out", os.path.join(W, f"{name}-traced.pt"))


for name, (env, _args, act_dim, low, high) in RUNS.items():
    d = os.path.join(W, name)
    out = os.path.join(W, f"{name}.pt")
    obs_dim = OBS_DIM[name]

    @case(f"{name}: the state_dict holds the snapshot's weights as parameters")
    def _():
        m, _ = read_meta(out)
        sd = m.state_dict()
        _, tensors = snapshot_tensors(latest_actor(d))
        assert len(sd) == len(tensors) > 0, (list(sd), list(tensors))
        for key, t in tensors.items():  # fc0.weight -> trunk.fc0.weight; head.* stays
            ours = sd[key if key.startswith("head.") else f"trunk.{key}"]
            assert torch.equal(ours, t), key
        names = {n for n, _ in m.named_parameters()}
        assert names == set(sd), (names, set(sd))
        assert sum(p.numel() for p in m.parameters()) == sum(t.numel() for t in tensors.values())

    @case(f"{name}: (mean, log_std) equals `selftransfer export`'s traced module (100 obs, 1e-5)")
    def _():
        m, _ = read_meta(out)
        traced = torch.jit.load(os.path.join(W, f"{name}-traced.pt"))
        g = torch.Generator().manual_seed(1)
        obs = torch.randn(100, obs_dim, generator=g) * 2.0
        with torch.no_grad():
            mean, log_std = m(obs)
            ref = traced(obs)
        assert mean.shape == log_std.shape == (100, act_dim), (mean.shape, log_std.shape)
        assert ref.shape == (100, 2 * act_dim), ref.shape
        dm = float((mean - ref[:, :act_dim]).abs().max())
        dl = float((log_std - ref[:, act_dim:]).abs().max())
        assert dm <= 1e-5 and dl <= 1e-5, (dm, dl)
        # The clamp: huge observations drive log_std to its bounds, as ours does.
        with torch.no_grad():
            _, big = m(obs * 1e6)
            ref_big = traced(obs * 1e6)[:, act_dim:]
        assert float(big.max()) <= 2.0 and float(big.min()) >= -20.0
        assert torch.allclose(big, ref_big, atol=1e-5 * 1e6)

    @case(f"{name}: metadata round trip (_extra_files selftransfer.json)")
    def _():
        _, text = read_meta(out)
        meta = json.loads(text)
        assert set(meta) == META_KEYS, sorted(meta)
        want = {"format": "selftransfer-advisor", "version": 1, "obs_dim": obs_dim,
                "act_dim": act_dim, "action_low": low, "action_high": high, "env": env}
        for k, v in want.items():
            assert meta[k] == v, (k, meta[k], v)
        assert "export-torchscript" in meta["source"] and "actor.st" in meta["source"], meta["source"]

    @case(f"{name}: forward's argument is named obs")
    def _():
        m, _ = read_meta(out)
        schema = str(m.forward.schema)
        assert "(__torch__.SelfTransferActor self, Tensor obs) -> ((Tensor, Tensor))" in schema, schema
        assert "obs: Tensor" in m.code and "argument_1" not in m.code, m.code

    @case(f"{name}: .to(torch.float64) converts the parameters; forward follows")
    def _():
        m, _ = read_meta(out)
        obs = torch.randn(7, obs_dim, generator=torch.Generator().manual_seed(2))
        with torch.no_grad():
            m32, l32 = m(obs)
            m.to(torch.float64)
            assert {t.dtype for t in m.state_dict().values()} == {torch.float64}
            m64, l64 = m(obs)  # float32 input: cast to the weights' dtype, as ours does
        assert m64.dtype == l64.dtype == torch.float64
        assert float((m64 - m32.double()).abs().max()) < 1e-5
        assert float((l64 - l32.double()).abs().max()) < 1e-5
        m.to("cpu")
        assert all(not p.requires_grad for p in m.parameters())

    @case(f"{name}: selftransfer eval of the converted file gives the run's returns")
    def _():
        ref = eval_json(d, "--env", env)
        assert ref.returncode == 0, ref.stderr
        want = json.loads(ref.stdout)["returns"]
        p = eval_json(out)
        how = "without --env"
        if p.returncode != 0:
            info(f"{name}: eval --checkpoint {os.path.basename(out)} without --env: exit "
                 f"{p.returncode}: {p.stderr.strip().splitlines()[0][:200]}")
            p = eval_json(out, "--env", env)
            how = f"with --env {env}"
        elif env == "pendulum":
            how = "without --env (the binary's default env is pendulum, so this proves nothing about metadata)"
        assert p.returncode == 0, p.stderr
        got = json.loads(p.stdout)["returns"]
        info(f"{name}: eval of the converted file worked {how}: returns {got}; run {want}")
        assert len(got) == len(want) == 2
        for a, b in zip(got, want):
            assert abs(a - b) <= 1e-3 * max(abs(b), 1e-9), (got, want)

    @case(f"{name}: the traced module of `selftransfer export`, read by torch.jit.load with _extra_files (reported)")
    def _():
        _, text = read_meta(os.path.join(W, f"{name}-traced.pt"))
        if text:
            meta = json.loads(text)
            info(f"{name}: selftransfer export's traced module carries metadata: {meta}")
            assert meta["format"] == "selftransfer-advisor" and meta["obs_dim"] == obs_dim
        else:
            info(f"{name}: selftransfer export's traced module carries no selftransfer.json "
                 f"(torch.jit.load returned {text!r}): this binary does not write it yet")


P = os.path.join(W, "pendulum")


def expect_refusal(args, *words, out=None):
    out = out or os.path.join(W, "refused.pt")
    before = open(out, "rb").read() if os.path.exists(out) else None
    p = tool(*args, "--out", out)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, f"exit {p.returncode}, stderr {p.stderr!r}"
    assert len(lines) == 1 and lines[0].startswith("export-torchscript: refused: "), p.stderr
    for w in words:
        assert w in lines[0], f"{w!r} not in {lines[0]!r}"
    after = open(out, "rb").read() if os.path.exists(out) else None
    assert after == before, "the output changed"
    assert not [f for f in os.listdir(os.path.dirname(out)) if f.startswith(".export-torchscript-")]
    return lines[0]


@case("a flipped byte in the payload: refused, checksum mismatch, exit 2, nothing written")
def _():
    bad = os.path.join(W, "corrupt.st")
    b = bytearray(open(os.path.join(P, "actor.st"), "rb").read())
    b[-10] ^= 0xFF
    open(bad, "wb").write(bytes(b))
    print("        " + expect_refusal([bad], "corrupt: checksum mismatch"))


@case("a flipped byte in the header, a truncated file: refused, exit 2")
def _():
    src = open(os.path.join(P, "actor.st"), "rb").read()
    bad = os.path.join(W, "corrupt-header.st")
    b = bytearray(src)
    b[25] ^= 0xFF  # inside the JSON header
    open(bad, "wb").write(bytes(b))
    print("        " + expect_refusal([bad], "corrupt"))
    open(bad, "wb").write(src[: len(src) // 2])
    print("        " + expect_refusal([bad], "payload is"))


@case("an existing --out is left as it was when refused")
def _():
    keep = os.path.join(W, "keep.pt")
    shutil.copy(os.path.join(W, "pendulum.pt"), keep)
    expect_refusal([os.path.join(W, "corrupt.st")], "checksum mismatch", out=keep)


@case("a missing file or folder: refused, exit 2")
def _():
    print("        " + expect_refusal([os.path.join(W, "no-such.st")], "no such file"))


@case("a run folder without checkpoints or actor.st: refused, exit 2")
def _():
    empty = os.path.join(W, "empty-run")
    os.makedirs(empty, exist_ok=True)
    print("        " + expect_refusal([empty], "holds no checkpoint"))


@case("the wrong kind (agent.st), not a snapshot (a TorchScript file): refused, exit 2")
def _():
    agent = os.path.join(os.path.dirname(latest_actor(P)), "agent.st")
    print("        " + expect_refusal([agent], "'sac-agent'", "expected a 'gaussian-actor'"))
    print("        " + expect_refusal([os.path.join(W, "pendulum-traced.pt")], "bad magic"))


@case("a run folder converts its latest checkpoint; a final actor.st and a checkpoint folder convert too")
def _():
    m, text = read_meta(os.path.join(W, "pendulum.pt"))
    meta = json.loads(text)
    assert "step-0000000600" in meta["source"], meta["source"]
    steps = sorted(os.listdir(os.path.join(P, "checkpoints")))
    assert len(steps) >= 2 and steps[-1] == "step-0000000600", steps  # an older one to pass over
    for src in [os.path.join(P, "actor.st"), os.path.dirname(latest_actor(P))]:
        out = os.path.join(W, "other.pt")
        p = tool(src, "--out", out)
        assert p.returncode == 0, p.stderr
        _, t = read_meta(out)
        assert json.loads(t)["env"] == "pendulum", t


@case("env: null outside a run folder, --env there, a contradicting --env refused")
def _():
    lone = os.path.join(W, "lone")
    os.makedirs(lone, exist_ok=True)
    shutil.copy(os.path.join(P, "actor.st"), os.path.join(lone, "actor.st"))
    out = os.path.join(W, "lone.pt")
    assert tool(os.path.join(lone, "actor.st"), "--out", out).returncode == 0
    assert json.loads(read_meta(out)[1])["env"] is None
    assert tool(os.path.join(lone, "actor.st"), "--out", out, "--env", "pendulum").returncode == 0
    assert json.loads(read_meta(out)[1])["env"] == "pendulum"
    assert tool(P, "--out", out, "--env", "pendulum").returncode == 0
    print("        " + expect_refusal([P, "--env", "hopper"], "contradicts", "config.toml"))


@case("--help needs no venv (system python3); no --out is a usage error, exit 2")
def _():
    p = subprocess.run([TOOL, "--help"], capture_output=True, text=True,
                       env={**os.environ, "PATH": "/usr/bin:/bin"})
    assert p.returncode == 0 and "--out" in p.stdout, p.stderr
    p = tool(P)
    assert p.returncode == 2 and "--out" in p.stderr, p.stderr


failed = sum(1 for _, e in RESULTS if e is not None)
print(f"{len(RESULTS) - failed} passed, {failed} failed")
sys.exit(1 if failed else 0)
