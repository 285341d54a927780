"""Converts a Stable-Baselines3 SAC model (model.zip) into a TorchScript advisor for selftransfer.

Run it through `scripts/import-sb3`, which provides the pinned venv. docs/IMPORT_SB3.md is the
manual. The module it writes has `forward(obs [B, obs_dim]) -> (mean, log_std)`, each
[B, act_dim]: the pre-tanh Gaussian of SB3's actor in the squashed [-1, 1] action space, as
policy/src/advisor.rs loads it; a VecNormalize's observation normalisation can be folded in.
Whatever it cannot reproduce exactly it refuses: one line on stderr, exit code 2.
"""

import argparse
import copy
import glob
import json
import os
import re
import sys
import zipfile
from typing import Tuple

from torchscript_files import (METADATA_FILE, METADATA_FORMAT, METADATA_VERSION, Refusal,
                               refuse, write_checked)

TOLERANCE = 1e-4
CHECK_SAMPLES = 100
# Box dimensions wider than this are sampled like unbounded ones (e.g. bounds at float32's max).
WIDE = 1e6




# ---- what the zip says, read without unpickling anything ----------------------------------


def read_zip_data(path: str) -> Tuple[dict, str | None]:
    """The model's `data` JSON and the SB3 version that saved it (None if not recorded)."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            if "data" not in names:
                refuse(f"{path} is a zip file but not a Stable-Baselines3 model (no 'data' entry)")
            data = json.loads(z.read("data"))
            version = None
            if "_stable_baselines3_version" in names:
                version = z.read("_stable_baselines3_version").decode().strip() or None
            return data, version
    except zipfile.BadZipFile:
        refuse(f"{path} is not a Stable-Baselines3 model (not a zip file)")
    except (json.JSONDecodeError, UnicodeDecodeError):
        refuse(f"{path}: its 'data' entry is not the JSON that Stable-Baselines3 writes")


def policy_class_name(data: dict) -> Tuple[str, str]:
    """(module, class name) of the saved policy class, from its JSON description."""
    pc = data.get("policy_class")
    if not isinstance(pc, dict):
        return "", ""
    module = pc.get("__module__", "") or ""
    name = ""
    for key in ("__init__", "forward", "_build", "_predict"):
        m = re.match(r"<function (\w+)\.", str(pc.get(key, "")))
        if m:
            name = m.group(1)
            break
    return module, name


def algorithm_of(data: dict) -> str:
    """Which algorithm saved the model, from the policy class's module (and, where two
    algorithms share a policy class, from their hyperparameters)."""
    module, name = policy_class_name(data)
    if module == "stable_baselines3.sac.policies":
        return "SAC"
    if module == "stable_baselines3.td3.policies":
        # DDPG is TD3 with policy_delay 1 and no target smoothing noise.
        if data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0:
            return "DDPG"
        return "TD3"
    if module == "stable_baselines3.dqn.policies":
        return "DQN"
    if module == "stable_baselines3.common.policies":
        if "clip_range" in data:
            return "PPO"
        if "rms_prop_eps" in data or "use_rms_prop" in data:
            return "A2C"
        return f"an on-policy actor-critic ({name or 'ActorCriticPolicy'})"
    m = re.match(r"sb3_contrib\.(\w+)\.policies$", module)
    if m:
        return {"tqc": "TQC (sb3-contrib)", "qrdqn": "QR-DQN (sb3-contrib)",
                "crossq": "CrossQ (sb3-contrib)", "trpo": "TRPO (sb3-contrib)",
                "ars": "ARS (sb3-contrib)"}.get(m.group(1), f"{m.group(1)} (sb3-contrib)")
    if module.startswith("sb3_contrib."):
        if "recurrent" in module:
            return "RecurrentPPO (sb3-contrib)"
        if "maskable" in module:
            return "MaskablePPO (sb3-contrib)"
        return f"an sb3-contrib algorithm (policy {module}.{name})"
    if module or name:
        return f"an unknown algorithm (policy class {module}.{name})"
    return "an unknown algorithm (no policy class recorded)"


WHY_NOT = {
    "TD3": "its actor is deterministic, with no (mean, log_std) Gaussian",
    "DDPG": "its actor is deterministic, with no (mean, log_std) Gaussian",
    "PPO": "its Gaussian is not tanh-squashed (SB3 clips its actions) and its log_std is one "
           "state-independent vector",
    "A2C": "its Gaussian is not tanh-squashed (SB3 clips its actions) and its log_std is one "
           "state-independent vector",
    "DQN": "it acts on a discrete action space",
}


# ---- checks on the loaded model -------------------------------------------------------------


def box_1d(space, what: str, path: str):
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        refuse(f"{path}: the {what} space is {type(space).__name__}, not a Box "
               f"(only 1-D Box observations and actions convert)")
    if len(space.shape) != 1:
        refuse(f"{path}: the {what} space has shape {tuple(space.shape)}, not 1-D "
               f"(only 1-D Box observations and actions convert)")


ACTIVATIONS = (
    "ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid", "Softplus", "Mish", "SELU",
    "CELU", "Hardtanh", "ReLU6", "Hardswish", "Hardsigmoid", "Softsign", "Tanhshrink", "Identity",
)


def check_mlp(seq, what: str, path: str):
    """latent_pi must be an nn.Sequential of Linear layers and standard torch.nn activations:
    modules that TorchScript writes as they are. Anything else (a custom activation class, a
    dropout or a normalisation layer) is refused."""
    import torch.nn as nn

    if not isinstance(seq, nn.Sequential):
        refuse(f"{path}: the actor's {what} is {type(seq).__module__}.{type(seq).__name__}, "
               f"not an nn.Sequential of Linear layers and activations")
    allowed = tuple(getattr(nn, a) for a in ACTIVATIONS)
    for i, layer in enumerate(seq):
        t = type(layer)
        if t is nn.Linear:
            continue
        if t in allowed:  # exactly these classes: a subclass may compute something else
            continue
        refuse(f"{path}: the actor's {what}[{i}] is {t.__module__}.{t.__name__}, which this tool "
               f"cannot write faithfully (Linear and the standard torch.nn activations "
               f"{', '.join(ACTIVATIONS)} only)")


def describe_mlp(seq) -> str:
    import torch.nn as nn

    sizes = [m.out_features for m in seq if isinstance(m, nn.Linear)]
    acts = sorted({type(m).__name__ for m in seq if not isinstance(m, nn.Linear)})
    return f"net {sizes} {'/'.join(acts) or 'linear'}"


def check_sac(model, path: str):
    import torch.nn as nn
    from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from stable_baselines3.sac import policies as sac_policies

    box_1d(model.observation_space, "observation", path)
    box_1d(model.action_space, "action", path)
    import numpy as np

    low, high = model.action_space.low, model.action_space.high
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        refuse(f"{path}: the action space is not bounded ({low}..{high}); SAC's tanh squashing "
               f"needs finite bounds")
    policy = model.policy
    if not isinstance(policy, sac_policies.SACPolicy):
        t = type(policy)
        refuse(f"{path}: the policy is {t.__module__}.{t.__name__}, not SB3's SACPolicy")
    actor = policy.actor
    if type(actor) is not sac_policies.Actor:
        t = type(actor)
        refuse(f"{path}: the actor is {t.__module__}.{t.__name__}, not SB3's SAC Actor "
               f"(a subclass may compute its Gaussian differently)")
    if getattr(actor, "use_sde", False) or getattr(model, "use_sde", False):
        refuse(f"{path}: trained with gSDE (use_sde=True); its noise comes from a sampled "
               f"exploration matrix, not a per-state (mean, log_std), so it does not convert")
    if not isinstance(actor.action_dist, SquashedDiagGaussianDistribution):
        refuse(f"{path}: the actor's distribution is {type(actor.action_dist).__name__}, not "
               f"the tanh-squashed diagonal Gaussian")
    fe = actor.features_extractor
    if type(fe) is not FlattenExtractor:
        t = type(fe)
        refuse(f"{path}: the actor's features extractor is {t.__module__}.{t.__name__}; only "
               f"FlattenExtractor converts")
    check_mlp(actor.latent_pi, "latent_pi", path)
    for what in ("mu", "log_std"):
        layer = getattr(actor, what)
        if type(layer) is not nn.Linear:
            t = type(layer)
            refuse(f"{path}: the actor's {what} head is {t.__module__}.{t.__name__}, not a "
                   f"Linear layer")
    if not policy.squash_output:
        refuse(f"{path}: the policy does not squash its actions with tanh")


# ---- VecNormalize -------------------------------------------------------------------------


def vecnormalize_beside(model_path: str) -> list[str]:
    """VecNormalize statistics files next to the model: SB3's and rl-baselines3-zoo's names
    (vecnormalize.pkl in the model's folder or in a folder named after the model, as the zoo
    saves them; CheckpointCallback's rl_model_vecnormalize_<n>_steps.pkl)."""
    folder = os.path.dirname(os.path.abspath(model_path))
    stem = os.path.splitext(os.path.basename(model_path))[0]
    found = []
    for d in (folder, os.path.join(folder, stem)):
        for f in sorted(glob.glob(os.path.join(d, "*.pkl"))):
            if re.search(r"vec_?normali[sz]e", os.path.basename(f), re.IGNORECASE):
                found.append(f)
    return found


class ObsNormalization:
    """The observation normalisation of a VecNormalize, as its normalize_obs computes it:
    clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs) in float64, then float32."""

    def __init__(self, vn, path: str):
        import numpy as np

        self.path = path
        self.vn = vn
        self.enabled = bool(vn.norm_obs)
        self.mean = np.asarray(vn.obs_rms.mean, dtype=np.float64)
        self.std = np.sqrt(np.asarray(vn.obs_rms.var, dtype=np.float64) + vn.epsilon)
        self.clip_obs = float(vn.clip_obs)
        self.epsilon = float(vn.epsilon)


def load_vecnormalize(path: str, model, model_path: str) -> ObsNormalization:
    import pickle

    import numpy as np
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with open(path, "rb") as f:
            vn = pickle.load(f)
    except OSError as e:
        raise SystemExit(f"import-sb3: cannot read {path}: {e.strerror}")
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a refusal
        refuse(f"{path}: not a VecNormalize file SB3 {sb3_version()} can read ({type(e).__name__}: {e})")
    if not isinstance(vn, VecNormalize):
        refuse(f"{path}: holds a {type(vn).__name__}, not a VecNormalize")
    if vn.norm_obs and not isinstance(vn.obs_rms, RunningMeanStd):
        refuse(f"{path}: normalises a dict of observations; only 1-D Box observations convert")
    norm = ObsNormalization(vn, path)
    obs_dim = model.observation_space.shape[0]
    if norm.enabled and norm.mean.shape != (obs_dim,):
        refuse(f"{path}: its statistics are for observations of shape {norm.mean.shape}, "
               f"{model_path} takes ({obs_dim},)")
    if norm.enabled and not (np.all(np.isfinite(norm.mean)) and np.all(np.isfinite(norm.std))):
        refuse(f"{path}: its observation statistics are not finite")
    return norm


# ---- the module that is written --------------------------------------------------------------


def build_module(actor, norm: ObsNormalization | None, obs_dim: int):
    import numpy as np
    import torch
    import torch.nn as nn
    from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN

    class SB3SACAdvisor(nn.Module):
        """SB3's SAC actor: forward(obs [B, obs_dim]) -> (mean, log_std), each [B, act_dim], of
        the pre-tanh Gaussian; with `normalize`, VecNormalize's obs normalisation first."""

        normalize: bool
        clip_obs: float
        log_std_min: float
        log_std_max: float

        def __init__(self):
            super().__init__()
            self.latent_pi = copy.deepcopy(actor.latent_pi)
            self.mu = copy.deepcopy(actor.mu)
            self.log_std = copy.deepcopy(actor.log_std)
            on = norm is not None and norm.enabled
            self.normalize = on
            mean = norm.mean if on else np.zeros(obs_dim)
            std = norm.std if on else np.ones(obs_dim)
            # float64, as VecNormalize computes; buffers, so that .to(device) moves them.
            self.register_buffer("obs_mean", torch.tensor(mean, dtype=torch.float64))
            self.register_buffer("obs_std", torch.tensor(std, dtype=torch.float64))
            self.clip_obs = norm.clip_obs if on else 0.0
            self.log_std_min = float(LOG_STD_MIN)
            self.log_std_max = float(LOG_STD_MAX)

        def forward(self, obs: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
            x = torch.flatten(obs, 1)  # FlattenExtractor
            if self.normalize:
                x = torch.clamp((x.to(torch.float64) - self.obs_mean) / self.obs_std,
                                -self.clip_obs, self.clip_obs)
            x = x.to(torch.float32)  # SB3's preprocess_obs: obs.float()
            h = self.latent_pi(x)
            log_std = torch.clamp(self.log_std(h), self.log_std_min, self.log_std_max)
            return self.mu(h), log_std

    m = SB3SACAdvisor().eval()
    for p in m.parameters():
        p.requires_grad_(False)
    return torch.jit.script(m)


# ---- the check ---------------------------------------------------------------------------------


def sample_observations(space, norm: ObsNormalization | None, n: int, seed: int = 0):
    """n observations: uniform within the Box where both bounds are finite (and not absurdly
    wide), a normal sample elsewhere (around VecNormalize's mean, at its spread, when one is
    folded in). With a VecNormalize, 10 more rows lie beyond clip_obs to exercise the clip."""
    import numpy as np

    rng = np.random.default_rng(seed)
    low = np.asarray(space.low, dtype=np.float64)
    high = np.asarray(space.high, dtype=np.float64)
    bounded = np.isfinite(low) & np.isfinite(high) & ((high - low) <= WIDE)
    on = norm is not None and norm.enabled
    centre = norm.mean if on else np.zeros_like(low)
    spread = norm.std if on else np.ones_like(low)
    normal = centre + spread * rng.standard_normal((n, low.size))
    uniform = rng.uniform(np.where(bounded, low, 0.0), np.where(bounded, high, 1.0), (n, low.size))
    obs = np.where(bounded, uniform, normal)
    if on:
        signs = rng.choice([-1.0, 1.0], (10, low.size))
        obs = np.concatenate([obs, norm.mean + signs * (norm.clip_obs + 2.0) * norm.std])
    return obs.astype(np.float32)


def check(tmp_path: str, model, norm: ObsNormalization | None, meta: dict) -> dict:
    """Reloads the written file and compares it with SB3 on sample observations."""
    import numpy as np
    import torch

    extra = {METADATA_FILE: ""}
    m = torch.jit.load(tmp_path, map_location="cpu", _extra_files=extra)
    if json.loads(extra[METADATA_FILE]) != meta:
        raise SystemExit("import-sb3: check failed: the metadata read back differs from what was written")
    schema = str(m.forward.schema)
    if "Tensor obs)" not in schema:
        raise SystemExit(f"import-sb3: check failed: forward's schema is {schema}")
    n_params = sum(p.numel() for p in m.parameters())
    expected = sum(p.numel() for p in model.policy.actor.latent_pi.parameters()) + sum(
        p.numel() for p in model.policy.actor.mu.parameters()) + sum(
        p.numel() for p in model.policy.actor.log_std.parameters())
    if n_params != expected:
        raise SystemExit(f"import-sb3: check failed: {n_params} parameters written, the actor has {expected}")

    raw = sample_observations(model.observation_space, norm, CHECK_SAMPLES)
    sb3_obs = norm.vn.normalize_obs(raw) if (norm is not None and norm.enabled) else raw
    with torch.no_grad():
        mean, log_std = m(torch.from_numpy(raw))
        ref_mean, ref_log_std, _ = model.policy.actor.get_action_dist_params(
            torch.from_numpy(np.asarray(sb3_obs, dtype=np.float32)))
    low = model.action_space.low.astype(np.float64)
    high = model.action_space.high.astype(np.float64)
    ours = low + 0.5 * (np.tanh(mean.numpy().astype(np.float64)) + 1.0) * (high - low)
    theirs, _ = model.predict(sb3_obs, deterministic=True)
    result = {
        "observations": int(raw.shape[0]),
        "action": float(np.max(np.abs(ours - theirs))),
        "mean": float((mean - ref_mean).abs().max()),
        "log_std": float((log_std - ref_log_std).abs().max()),
    }
    return result


# ---- main ------------------------------------------------------------------------------------------


def sb3_version() -> str:
    import stable_baselines3

    return stable_baselines3.__version__


def env_id(arg: str | None, model_path: str, model) -> str | None:
    """--env if given; else the model's file name if it is a registered Gymnasium id whose
    spaces match the model's (rl-baselines3-zoo names its models so, e.g. Pendulum-v1.zip)."""
    if arg is not None:
        return arg
    import gymnasium

    stem = os.path.splitext(os.path.basename(model_path))[0]
    if stem not in gymnasium.envs.registry:
        return None
    try:
        env = gymnasium.make(stem)
    except Exception:  # noqa: BLE001 - its dependencies may be missing here
        return None
    try:
        same = (env.observation_space.shape == model.observation_space.shape
                and env.action_space.shape == model.action_space.shape)
    finally:
        env.close()
    return stem if same else None



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="import-sb3",
        description="Converts a Stable-Baselines3 SAC model.zip into a selftransfer TorchScript "
                    "advisor, then checks it against SB3's predict(). Exit 2: refused (one line "
                    "says why) or bad usage; 1: the check failed or an I/O error.")
    ap.add_argument("model", metavar="MODEL.zip", help="an SB3 SAC model saved with model.save()")
    ap.add_argument("--out", required=True, metavar="ADVISOR.pt", help="the TorchScript file to write")
    ap.add_argument("--vecnormalize", metavar="PATH",
                    help="VecNormalize statistics (vecnormalize.pkl) the model was trained "
                         "behind: its observation normalisation is folded into the advisor")
    ap.add_argument("--env", metavar="GYM_ID",
                    help="the environment id to record in the metadata (default: the model's "
                         "file name if it is a registered Gymnasium id, else null)")
    a = ap.parse_args(argv)

    model_path = a.model
    if not os.path.isfile(model_path):
        print(f"import-sb3: {model_path}: no such file", file=sys.stderr)
        return 1
    out = os.path.abspath(a.out)
    if not os.path.isdir(os.path.dirname(out)):
        print(f"import-sb3: {os.path.dirname(out)}: no such folder for --out", file=sys.stderr)
        return 1

    try:
        data, saved_version = read_zip_data(model_path)
        algo = algorithm_of(data)
        if algo != "SAC":
            why = WHY_NOT.get(algo, "only SAC's tanh-squashed Gaussian actor converts")
            what = f"is {algo}" if algo.startswith("an ") else f"is a {algo} model"
            refuse(f"{model_path} {what}, not SAC: {why}")
        if data.get("use_sde"):
            refuse(f"{model_path}: trained with gSDE (use_sde=True); its noise comes from a "
                   f"sampled exploration matrix, not a per-state (mean, log_std), so it does not convert")
        if a.vecnormalize is None:
            beside = vecnormalize_beside(model_path)
            if beside:
                refuse(f"{beside[0]} lies beside {model_path}: the model likely expects "
                       f"normalised observations; pass --vecnormalize {beside[0]} to fold it in "
                       f"(or move the file away if it is not this model's)")

        import torch
        from stable_baselines3 import SAC

        torch.set_num_threads(1)
        try:
            model = SAC.load(model_path, device="cpu")
        except Exception as e:  # noqa: BLE001 - e.g. a policy class from a module not installed
            refuse(f"{model_path}: stable-baselines3 {sb3_version()} cannot load it "
                   f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})")
        check_sac(model, model_path)
        norm = load_vecnormalize(a.vecnormalize, model, model_path) if a.vecnormalize else None
    except Refusal as r:
        print(f"import-sb3: refused: {r}", file=sys.stderr)
        return 2

    obs_dim = int(model.observation_space.shape[0])
    act_dim = int(model.action_space.shape[0])
    version = saved_version or sb3_version()
    meta = {
        "format": METADATA_FORMAT,
        "version": METADATA_VERSION,
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "action_low": [float(x) for x in model.action_space.low],
        "action_high": [float(x) for x in model.action_space.high],
        "env": env_id(a.env, model_path, model),
        "source": f"stable-baselines3 {version} SAC {os.path.basename(model_path)}",
        "obs_normalization": None if norm is None or not norm.enabled else {
            "from": os.path.basename(norm.path),
            "clip_obs": norm.clip_obs,
            "epsilon": norm.epsilon,
        },
    }
    print(f"import-sb3: {os.path.basename(model_path)}: SAC saved by stable-baselines3 {version} "
          f"(loaded with {sb3_version()}), obs_dim {obs_dim}, act_dim {act_dim}, actions in "
          f"{meta['action_low']}..{meta['action_high']}, {describe_mlp(model.policy.actor.latent_pi)}")
    if norm is not None:
        print(f"import-sb3: {os.path.basename(norm.path)}: " + (
            f"observation normalisation folded in (clip_obs {norm.clip_obs}, epsilon {norm.epsilon})"
            if norm.enabled else "norm_obs is off: nothing to fold in"))

    module = build_module(model.policy.actor, norm, obs_dim)

    def checked(tmp: str) -> Tuple[bool, str]:
        diff = check(tmp, model, norm, meta)
        ok = max(diff["action"], diff["mean"], diff["log_std"]) <= TOLERANCE
        return ok, (f"check on {diff['observations']} observations: max |action - SB3 "
                    f"predict(deterministic=True)| = {diff['action']:.3g}, max |mean - SB3| = "
                    f"{diff['mean']:.3g}, max |log_std - SB3| = {diff['log_std']:.3g} "
                    f"(tolerance {TOLERANCE:g}): {'ok' if ok else 'FAILED'}")

    return write_checked("import-sb3", module, out, a.out, meta, checked)


if __name__ == "__main__":
    sys.exit(main())
