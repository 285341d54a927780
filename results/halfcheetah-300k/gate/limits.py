"""Joint-limit check behind README.md's "what differs".

    python limits.py OURS_TRACE.csv PYBULLET_REPLAY.csv [TRACE10.csv ...]

1. For the first episode of OURS_TRACE (`selftransfer eval --trace`) and its open-loop replay on
   PyBullet (replay_on_pybullet.py), prints every 2nd step from 38 to 100: the back shin's angle
   past its lower limit (rad, negative = beyond it) on both, the action on the back shin, and
   the back-foot contact flags.
2. For each further trace (all episodes), prints each episode's smallest and largest scaled
   joint position p (+-1 at the limits), in action order.
Limits from PyBullet's half_cheetah.xml (also in docs/ENVIRONMENTS.md's joint table order).
"""
import csv
import sys

import numpy as np

LIMITS = {"bthigh": (-0.52, 1.05), "bshin": (-0.785, 0.785), "bfoot": (-0.4, 0.785),
          "fthigh": (-1.5, 0.8), "fshin": (-1.2, 1.1), "ffoot": (-3.1, -0.3)}
NAMES = list(LIMITS)


def q(name, p):
    lo, hi = LIMITS[name]
    return 0.5 * (lo + hi) + 0.5 * p * (hi - lo)


ours = [r for r in csv.DictReader(open(sys.argv[1])) if r["episode"] == "0"]
theirs = [r for r in csv.DictReader(open(sys.argv[2])) if r["episode"] == "0"]
lo = LIMITS["bshin"][0]
print("t    bshin past lower limit ours / PyBullet (rad)   action bshin   contact bfoot ours / PyBullet")
for t in range(38, min(101, len(ours), len(theirs)), 2):
    a, b = ours[t], theirs[t]
    print(f"{t:3d}  {q('bshin', float(a['obs10'])) - lo:+.3f} / {q('bshin', float(b['obs10'])) - lo:+.3f}"
          f"{float(a['action1']):+18.2f}{float(a['obs23']):12.0f} / {float(b['obs23']):.0f}")
for path in sys.argv[3:]:
    rows = list(csv.DictReader(open(path)))
    ep = np.array([int(r["episode"]) for r in rows])
    p = np.array([[float(r[f"obs{i}"]) for i in range(8, 20, 2)] for r in rows])
    print(path, "joints", " ".join(NAMES))
    for e in sorted(set(ep)):
        m = p[ep == e]
        print(f"  episode {e}: min p {np.round(m.min(0), 2)}  max p {np.round(m.max(0), 2)}")
