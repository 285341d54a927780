"""Reading and smoothing the learning curves that this folder's plots draw."""
import csv

import numpy as np


def smooth(x, w=10):
    """Moving mean over the last `w` episodes (fewer at the start)."""
    return np.array([np.mean(x[max(0, i - w + 1): i + 1]) for i in range(len(x))])


def ours(path):
    """(steps, returns) from one of our runs' metrics.csv."""
    rows = list(csv.DictReader(open(path)))
    return np.array([float(r["step"]) for r in rows]), np.array([float(r["return"]) for r in rows])


def monitor(path):
    """(steps, returns) from an SB3 Monitor CSV (its first line is a JSON comment)."""
    rows = list(csv.DictReader(open(path).readlines()[1:]))
    return np.cumsum([int(r["l"]) for r in rows]), np.array([float(r["r"]) for r in rows])
