"""Tests of scripts/import-sb3 on tiny models trained here (a few hundred steps of Pendulum-v1).

    $(scripts/import-sb3 --python) scripts/sb3/test_import_sb3.py [WORKDIR]

Runs the real entry point (scripts/import-sb3) on each model and checks its exit code and
output: a SAC that converts (with and without VecNormalize folded in) and every refusal. Also
checks the folded normalisation bit for bit against SB3's VecNormalize.normalize_obs, clip
included. Needs the tool's venv (the command above provides it); about a minute on one core.
Ends with 'N passed, N failed'; exit code 1 if any failed.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

HERE = os.path.dirname(os.path.abspath(__file__))
TOOL = os.path.join(HERE, "..", "import-sb3")
sys.path.insert(0, os.path.join(HERE, ".."))
sys.dont_write_bytecode = True  # no __pycache__ in the work tree
import import_sb3  # noqa: E402

torch.set_num_threads(1)
RESULTS = []


def case(name):
    def wrap(f):
        try:
            f()
            RESULTS.append((name, None))
            print(f"ok      {name}")
        except Exception as e:  # noqa: BLE001
            RESULTS.append((name, e))
            print(f"FAILED  {name}: {type(e).__name__}: {e}")
        return f
    return wrap


def run_tool(*args):
    p = subprocess.run([TOOL, *args], capture_output=True, text=True)
    return p.returncode, p.stdout, p.stderr


def expect_refusal(model, *words, extra=()):
    rc, out, err = run_tool(model, "--out", os.path.join(W, "refused.pt"), *extra)
    lines = err.strip().splitlines()
    assert rc == 2, f"exit {rc}, stderr {err!r}"
    assert len(lines) == 1 and lines[0].startswith("import-sb3: refused: "), err
    for w in words:
        assert w in lines[0], f"{w!r} not in {lines[0]!r}"
    assert not os.path.exists(os.path.join(W, "refused.pt"))
    return lines[0]


class Swish(torch.nn.Module):  # a custom activation class: not one the tool writes
    def forward(self, x):
        return x * torch.sigmoid(x)


class TwoLayers(BaseFeaturesExtractor):  # a custom features extractor
    def __init__(self, space):
        super().__init__(space, 8)
        self.net = torch.nn.Sequential(torch.nn.Linear(space.shape[0], 8), torch.nn.ReLU())

    def forward(self, obs):
        return self.net(obs)


def tiny_sac(path, env=None, **kw):
    model = SAC("MlpPolicy", env or gym.make("Pendulum-v1"), learning_starts=100, seed=0,
                device="cpu", policy_kwargs=kw.pop("policy_kwargs", dict(net_arch=[32, 32])), **kw)
    model.learn(300)
    model.save(path)
    return model


W = sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="import-sb3-test-")
os.makedirs(W, exist_ok=True)
for d in ("sac", "vn", "beside"):
    os.makedirs(os.path.join(W, d), exist_ok=True)

sac_path = os.path.join(W, "sac", "Pendulum-v1.zip")
tiny_sac(sac_path)


@case("a SAC on Pendulum-v1 converts, checks, and carries its metadata")
def _():
    out = os.path.join(W, "sac", "advisor.pt")
    rc, so, se = run_tool(sac_path, "--out", out)
    assert rc == 0, (rc, so, se)
    assert ": ok" in so and "wrote" in so, so
    extra = {"selftransfer.json": ""}
    m = torch.jit.load(out, _extra_files=extra)
    meta = json.loads(extra["selftransfer.json"])
    want = {"format": "selftransfer-advisor", "version": 1, "obs_dim": 3, "act_dim": 1,
            "action_low": [-2.0], "action_high": [2.0], "env": "Pendulum-v1",
            "obs_normalization": None}
    for k, v in want.items():
        assert meta[k] == v, (k, meta[k], v)
    assert meta["source"].startswith("stable-baselines3 2.") and meta["source"].endswith(
        " SAC Pendulum-v1.zip"), meta["source"]
    mean, log_std = m(torch.zeros(4, 3))
    assert mean.shape == (4, 1) and log_std.shape == (4, 1)
    assert "Tensor obs)" in str(m.forward.schema)
    import zipfile
    assert all(n.startswith("advisor/") for n in zipfile.ZipFile(out).namelist())
    assert len(list(m.parameters())) == 8  # weight and bias of 2 hidden layers, mu and log_std
    assert not [f for f in os.listdir(os.path.join(W, "sac")) if f.startswith(".import-sb3-")]


@case("env is null for a file name that is no Gymnasium id, and --env sets it")
def _():
    p = os.path.join(W, "sac", "model.zip")
    shutil.copy(sac_path, p)
    for args, env in (((), None), (("--env", "pendulum"), "pendulum")):
        out = os.path.join(W, "sac", "m.pt")
        rc, so, se = run_tool(p, "--out", out, *args)
        assert rc == 0, (rc, so, se)
        extra = {"selftransfer.json": ""}
        torch.jit.load(out, _extra_files=extra)
        assert json.loads(extra["selftransfer.json"])["env"] == env


@case("TD3 is refused, by name")
def _():
    p = os.path.join(W, "td3.zip")
    TD3("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=100, seed=0, device="cpu",
        policy_kwargs=dict(net_arch=[32, 32])).learn(200).save(p)
    expect_refusal(p, "TD3 model, not SAC")


@case("PPO is refused, by name")
def _():
    p = os.path.join(W, "ppo.zip")
    PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=64, batch_size=32, seed=0,
        device="cpu").learn(64).save(p)
    expect_refusal(p, "PPO model, not SAC")


@case("a gSDE SAC (use_sde=True) is refused")
def _():
    p = os.path.join(W, "sde.zip")
    tiny_sac(p, use_sde=True)
    expect_refusal(p, "gSDE", "use_sde=True")


@case("a custom activation class is refused")
def _():
    p = os.path.join(W, "swish.zip")
    tiny_sac(p, policy_kwargs=dict(net_arch=[16], activation_fn=Swish))
    expect_refusal(p, "latent_pi[1]", "Swish")


@case("a custom features extractor is refused")
def _():
    p = os.path.join(W, "fe.zip")
    tiny_sac(p, policy_kwargs=dict(net_arch=[16], features_extractor_class=TwoLayers))
    expect_refusal(p, "features extractor", "TwoLayers")


@case("a non-1-D observation space is refused")
def _():
    p = os.path.join(W, "obs2d.zip")
    env = gym.wrappers.TransformObservation(
        gym.make("Pendulum-v1"), lambda o: o.reshape(1, 3),
        gym.spaces.Box(-8.0, 8.0, (1, 3), np.float32))
    SAC("MlpPolicy", env, learning_starts=50, seed=0, device="cpu",
        policy_kwargs=dict(net_arch=[16])).learn(60).save(p)
    expect_refusal(p, "shape (1, 3), not 1-D")


@case("not a model file is refused")
def _():
    p = os.path.join(W, "junk.zip")
    with open(p, "wb") as f:
        f.write(b"junk")
    expect_refusal(p, "not a zip file")


# VecNormalize: a SAC trained behind it, clip_obs small so that the clip is exercised.
vn_model_path = os.path.join(W, "vn", "model.zip")
vn_path = os.path.join(W, "vn", "vecnormalize.pkl")
venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), clip_obs=1.5)
vn_model = tiny_sac(vn_model_path, env=venv)
venv.save(vn_path)


@case("a VecNormalize beside the model, not passed, is refused")
def _():
    line = expect_refusal(vn_model_path, "vecnormalize.pkl lies beside", "--vecnormalize")
    assert vn_path in line


@case("a VecNormalize passed with --vecnormalize is folded in and checks")
def _():
    out = os.path.join(W, "vn", "advisor.pt")
    rc, so, se = run_tool(vn_model_path, "--out", out, "--vecnormalize", vn_path)
    assert rc == 0, (rc, so, se)
    assert "folded in (clip_obs 1.5" in so and ": ok" in so, so
    extra = {"selftransfer.json": ""}
    torch.jit.load(out, _extra_files=extra)
    assert json.loads(extra["selftransfer.json"])["obs_normalization"] == {
        "from": "vecnormalize.pkl", "clip_obs": 1.5, "epsilon": 1e-8}


@case("the folded normalisation is VecNormalize.normalize_obs bit for bit, clip included")
def _():
    vn = VecNormalize.load(vn_path, DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    assert vn.obs_rms.count > 100  # statistics were really gathered
    m = torch.jit.load(os.path.join(W, "vn", "advisor.pt"))
    norm = import_sb3.ObsNormalization(vn, vn_path)
    obs = import_sb3.sample_observations(vn_model.observation_space, norm, 1000, seed=1)
    theirs = vn.normalize_obs(obs)
    assert np.mean(np.abs(theirs) == 1.5) > 0.01  # some entries clipped
    ours = torch.clamp((torch.from_numpy(obs).double() - m.obs_mean) / m.obs_std,
                       -m.clip_obs, m.clip_obs).float().numpy()
    assert np.array_equal(ours, theirs), np.max(np.abs(ours - theirs))
    with torch.no_grad():
        mean, log_std = m(torch.from_numpy(obs))
        ref_mean, ref_log_std, _ = vn_model.policy.actor.get_action_dist_params(
            torch.from_numpy(theirs))
    assert torch.equal(mean, ref_mean) and torch.equal(log_std, ref_log_std), (
        (mean - ref_mean).abs().max(), (log_std - ref_log_std).abs().max())


@case("the check catches an advisor that leaves the normalisation out, and writes nothing")
def _():
    out = os.path.join(W, "vn", "broken.pt")
    real = import_sb3.build_module
    import_sb3.build_module = lambda actor, norm, obs_dim: real(actor, None, obs_dim)
    try:
        rc = import_sb3.main([vn_model_path, "--out", out, "--vecnormalize", vn_path])
    finally:
        import_sb3.build_module = real
    assert rc == 1, rc
    assert not os.path.exists(out)
    assert not [f for f in os.listdir(os.path.join(W, "vn")) if f.startswith(".import-sb3-")]


@case("a VecNormalize for other observations is refused")
def _():
    other = VecNormalize(DummyVecEnv([lambda: gym.make("MountainCarContinuous-v0")]))
    p = os.path.join(W, "other-vn.pkl")
    other.save(p)
    expect_refusal(sac_path, "shape (2,)", extra=("--vecnormalize", p))


@case("the weights and normalisation statistics are parameters and buffers that .to() moves")
def _():
    m = torch.jit.load(os.path.join(W, "vn", "advisor.pt"))
    assert len(list(m.parameters())) == 8 and len(list(m.buffers())) == 2
    m.to(torch.float64)  # constants baked into the code would not follow
    assert all(t.dtype == torch.float64 for t in list(m.parameters()) + list(m.buffers()))
    if torch.cuda.is_available():
        m = torch.jit.load(os.path.join(W, "vn", "advisor.pt"), map_location="cuda")
        m(torch.zeros(2, 3, device="cuda"))


failed = sum(e is not None for _, e in RESULTS)
print(f"{len(RESULTS) - failed} passed, {failed} failed")
sys.exit(1 if failed else 0)
