"""Episode return against environment steps: our SAC on our Hopper (runs/hopper-zoo-s*) beside
SB3's SAC on PyBullet's Hopper (runs/pyb-sb3-*), each smoothed over 10 episodes."""
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from curves import monitor, ours, smooth

fig, ax = plt.subplots(figsize=(9, 4.5))
for s, color in [(0, "tab:blue"), (1, "tab:cyan")]:
    x, y = ours(f"runs/hopper-zoo-s{s}/metrics.csv")
    ax.plot(x, smooth(y), color=color, label=f"ours: SAC zoo on rapier3d hopper+time, seed {s}")
x, y = monitor("runs/pyb-sb3-s0/monitor.csv")
ax.plot(x, smooth(y), color="tab:red", label="SB3 SAC (same settings) on PyBullet HopperBulletEnv-v0, seed 0")
x, y = monitor("runs/pyb-sb3-sde-s0/monitor.csv")
ax.plot(x, smooth(y), color="tab:orange", label="SB3 SAC + gSDE (the zoo's exact setting), seed 0 (stopped at 80k)")
ax.axhline(1000, color="grey", lw=0.8, ls="--")
ax.set_xlabel("environment steps")
ax.set_ylabel("episode return (moving mean of 10 episodes)")
ax.set_title("Hopper, 100k steps, before the foot-friction fix: our env stands, PyBullet's hops")
ax.legend(fontsize=8, loc="upper left")
ax.grid(alpha=0.3)
fig.tight_layout()
fig.savefig(sys.argv[1], dpi=110)
