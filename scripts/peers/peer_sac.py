"""The peer's SAC class, loaded for a thread count: SB3's (PyTorch) or SBX's (JAX), with the
library versions as one string. Shared by sac_updates.py and sac_train.py."""

import os
import sys


def load_sac(lib: str, threads: int):
    """Returns (SAC class, version string); `threads` libtorch or XLA threads."""
    if lib == "sb3":
        import stable_baselines3
        import torch

        torch.set_num_threads(threads)
        return stable_baselines3.SAC, f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}"
    # XLA's CPU client uses every core; one thread is its known single-threaded recipe (the
    # flag must be set before jax loads).
    if threads == 1:
        os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    elif threads != os.cpu_count():
        sys.exit("sbx: --threads must be 1 or the number of cores")
    import jax
    import sbx

    return sbx.SAC, f"sbx {sbx.__version__}, jax {jax.__version__} ({jax.default_backend()})"
