"""Open-loop A/B of the two simulators for HalfCheetah (results/hopper-zoo/replay_on_pybullet.py,
adapted): takes the first episode of a trace written by `selftransfer eval --env halfcheetah
--trace OURS.csv`, starts PyBullet's HalfCheetahBulletEnv-v0 in the same joint angles (read
back from the trace's first observation, zero velocities, as both resets leave them), replays
the trace's actions open loop, and writes PyBullet's trace in the same layout (episode, t,
reward, observation before the step, action). Then compares the two observations step by step:
prints, for the first STEPS steps, each entry's RMS difference, and the first step at which
each entry differs by more than TOL (default 0.05, in observation units).

    python replay_on_pybullet.py OURS.csv PYBULLET.csv [STEPS] [TOL]
"""
import csv
import json
import sys

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401

ours_path, out_path = sys.argv[1], sys.argv[2]
steps = int(sys.argv[3]) if len(sys.argv) > 3 else 1000
tol = float(sys.argv[4]) if len(sys.argv) > 4 else 0.05
rows = [r for r in csv.DictReader(open(ours_path)) if r["episode"] == "0"][:steps]
obs_keys = sorted((k for k in rows[0] if k.startswith("obs")), key=lambda k: int(k[3:]))
act_keys = sorted((k for k in rows[0] if k.startswith("action")), key=lambda k: int(k[6:]))

NAMES = (["dz", "sin", "cos", "vx", "vy", "vz", "roll", "pitch"]
         + [f"{kind} {j}" for j in ["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"] for kind in ("p", "s")]
         + [f"c {f}" for f in ["ffoot", "fshin", "fthigh", "bfoot", "bshin", "bthigh"]])

env = gym.make("HalfCheetahBulletEnv-v0")
env.reset(seed=0)
env.reset(seed=0)  # the second reset: the floor is in body_x from now on, as in ours
unwrapped = env.unwrapped
robot = unwrapped.robot
first = [float(rows[0][k]) for k in obs_keys]
for i, joint in enumerate(robot.ordered_joints):
    lo, hi = joint.lowerLimit, joint.upperLimit
    p = first[8 + 2 * i]
    joint.reset_current_position(0.5 * (lo + hi) + 0.5 * p * (hi - lo), 0.0)
robot.feet_contact[:] = 0.0
robot.initial_z = None
state = robot.calc_state()
unwrapped.potential = robot.calc_potential()


def simulated_pose():
    """The torso's pose from forward kinematics (PyBullet's cached copy, which calc_state
    reads, can be a substep old after resetJointState: see docs/ENVIRONMENTS.md)."""
    body = robot.robot_body
    link = unwrapped._p.getLinkState(body.bodies[body.bodyIndex], body.bodyPartIndex, computeForwardKinematics=1)
    return link[0], unwrapped._p.getEulerFromQuaternion(link[1])


with open(out_path, "w") as out:
    out.write("episode,t,reward," + ",".join([f"obs{i}" for i in range(len(obs_keys))]
                                             + [f"action{i}" for i in range(len(act_keys))]) + "\n")
    obs = np.asarray(state, dtype=np.float64)
    stale = []
    for t, row in enumerate(rows):
        action = np.array([float(row[k]) for k in act_keys], dtype=np.float32)
        before = obs
        obs, reward, terminated, truncated, _ = env.step(action)
        obs = np.asarray(obs, dtype=np.float64).copy()
        xyz, rpy = simulated_pose()
        stale.append(abs(obs[7] - rpy[1]))
        obs[0] += xyz[2] - robot.body_real_xyz[2]
        obs[6], obs[7] = rpy[0], rpy[1]
        out.write(",".join(map(str, [0, t, reward, *before, *action])) + "\n")

theirs = list(csv.DictReader(open(out_path)))
n = min(len(rows), len(theirs))
a = np.array([[float(r[k]) for k in obs_keys] for r in rows[:n]])
b = np.array([[float(r[k]) for k in obs_keys] for r in theirs[:n]])
ra = np.array([float(r["reward"]) for r in rows[:n]])
rb = np.array([float(r["reward"]) for r in theirs[:n]])
diff = np.abs(a - b)
first_over = {}
for i, name in enumerate(NAMES):
    over = np.nonzero(diff[:, i] > tol)[0]
    first_over[name] = int(over[0]) if len(over) else None
order = sorted(range(len(NAMES)), key=lambda i: (first_over[NAMES[i]] is None, first_over[NAMES[i]] or 0))
print(f"{n} steps replayed; reward sum ours {ra.sum():.1f}, PyBullet {rb.sum():.1f}")
print(f"{'entry':10s} {'first t |d|>' + str(tol):>14s} {'RMS 0-9':>8s} {'RMS 0-49':>9s} {'RMS all':>8s}")
for i in order:
    name = NAMES[i]
    print(f"{name:10s} {str(first_over[name]):>14s} {np.sqrt(np.mean(diff[:10, i] ** 2)):8.3f} "
          f"{np.sqrt(np.mean(diff[:50, i] ** 2)):9.3f} {np.sqrt(np.mean(diff[:, i] ** 2)):8.3f}")
print(f"largest gap between PyBullet's cached and simulated torso pitch: {max(stale):.4f} rad")
json.dump({"steps": n, "tol": tol, "first_step_over_tol": first_over,
           "rms_first_10": dict(zip(NAMES, np.sqrt(np.mean(diff[:10] ** 2, axis=0)).round(4).tolist())),
           "rms_first_50": dict(zip(NAMES, np.sqrt(np.mean(diff[:50] ** 2, axis=0)).round(4).tolist())),
           "reward_sum_ours": float(ra.sum()), "reward_sum_pybullet": float(rb.sum())},
          open(out_path + ".json", "w"), indent=1)
