"""Episode return against environment steps after the session-7 friction fix: our SAC (zoo
preset) on our Hopper, seeds 0 and 1 (fixed-s*-metrics.csv, copies of the runs' metrics.csv),
beside the same SAC before the fix (curves.csv, the 2-seed mean) and SB3's SAC with the same
settings on PyBullet's Hopper (sb3-pybullet-s0-monitor.csv). Each curve is a moving mean of 10
episodes.

    python plot_after_fix.py OUT.png   (run from results/hopper-zoo/)
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from curves import monitor, ours, smooth

fig, ax = plt.subplots(figsize=(9, 4.5))
for s, color in [(0, "tab:blue"), (1, "tab:cyan")]:
    x, y = ours(f"fixed-s{s}-metrics.csv")
    ax.plot(x, smooth(y), color=color, label=f"ours after the fix: SAC zoo on rapier3d hopper+time, seed {s}")
rows = [r for r in csv.DictReader(open("curves.csv")) if r["method"] == "sac"]
ax.plot([float(r["step"]) for r in rows], [float(r["mean_return"]) for r in rows], color="grey",
        label="ours before the fix (mean of seeds 0, 1): stands")
x, y = monitor("sb3-pybullet-s0-monitor.csv")
ax.plot(x, smooth(y), color="tab:red", label="SB3 SAC (same settings) on PyBullet HopperBulletEnv-v0, seed 0")
ax.axhline(1000, color="grey", lw=0.8, ls="--")
ax.set_xlabel("environment steps")
ax.set_ylabel("episode return (moving mean of 10 episodes)")
ax.set_title("Hopper: with the foot's friction fixed, SAC hops on our env too")
ax.legend(fontsize=8, loc="upper left")
ax.grid(alpha=0.3)
fig.tight_layout()
fig.savefig(sys.argv[1], dpi=110)
