"""Open-loop A/B check of the two simulators: takes the first episode of a trace written by
`selftransfer eval --env hopper+time --trace OURS.csv`, starts PyBullet's HopperBulletEnv-v0 in
the same joint angles (read back from the trace's first observation), replays the trace's
actions, and writes PyBullet's trace in the same layout (episode, t, reward, observation before
the step, action). Then prints both side by side for the entries that matter.

    python replay_on_pybullet.py OURS.csv PYBULLET.csv [STEPS]
"""
import csv
import sys

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401

ours_path, out_path = sys.argv[1], sys.argv[2]
steps = int(sys.argv[3]) if len(sys.argv) > 3 else 10**9
rows = [r for r in csv.DictReader(open(ours_path)) if r["episode"] == "0"][:steps]
obs_keys = sorted((k for k in rows[0] if k.startswith("obs")), key=lambda k: int(k[3:]))
act_keys = sorted((k for k in rows[0] if k.startswith("action")), key=lambda k: int(k[6:]))

env = gym.make("HopperBulletEnv-v0")
env.reset(seed=0)
unwrapped = env.unwrapped
robot = unwrapped.robot
# p = 2 (q - mid) / (hi - lo), the interleaved joint block starts at obs8 (spec §1.6).
first = [float(rows[0][k]) for k in obs_keys]
for i, joint in enumerate(robot.ordered_joints):
    lo, hi = joint.lowerLimit, joint.upperLimit
    p = first[8 + 2 * i]
    joint.reset_current_position(0.5 * (lo + hi) + 0.5 * p * (hi - lo), 0.0)
state = robot.calc_state()
unwrapped.potential = robot.calc_potential()
robot.initial_z = None  # calc_state re-reads it on the next call, as at reset
state = robot.calc_state()

time_feature = len(obs_keys) > len(state)
limit = 1000
lows = []
stale_gap = []
feet = []
forces = []
with open(out_path, "w") as out:
    names = [f"obs{i}" for i in range(len(obs_keys))] + [f"action{i}" for i in range(len(act_keys))]
    out.write("episode,t,reward," + ",".join(names) + "\n")
    obs = np.asarray(state)
    for t, row in enumerate(rows):
        action = np.array([float(row[k]) for k in act_keys], dtype=np.float32)
        before = list(obs) + ([1.0 - t / limit] if time_feature else [])
        obs, reward, terminated, truncated, _ = env.step(action)
        # pybullet's cached torso pose can be one substep old after resetJointState (see
        # README.md); compare the simulated state, not the stale copy.
        torso = unwrapped._p.getLinkState(robot.robot_body.bodies[robot.robot_body.bodyIndex],
                                          robot.robot_body.bodyPartIndex,
                                          computeForwardKinematics=1)
        stale = obs[7]
        obs = obs.copy()
        obs[7] = unwrapped._p.getEulerFromQuaternion(torso[1])[1]
        obs[0] += torso[0][2] - robot.body_real_xyz[2]
        stale_gap.append(abs(stale - obs[7]))
        foot = unwrapped._p.getLinkState(1, robot.parts["foot"].bodyPartIndex, computeForwardKinematics=1)
        axis = np.array(unwrapped._p.getMatrixFromQuaternion(foot[1])).reshape(3, 3)[:, 0]
        cps = unwrapped._p.getContactPoints(1, 0)
        forces.append(" ".join(f"N={cp[9]:.1f} f1={cp[10]:.1f} f2={cp[12]:.1f} d={cp[8]:.4f} L{cp[3]}" for cp in cps))
        feet.append((np.array(foot[0]) - 0.195 * axis, np.array(foot[0]) + 0.195 * axis))
        # The lowest point's height: the nearest floor distance of any link (negative: sunk).
        near = unwrapped._p.getClosestPoints(robot.objects[0] if isinstance(robot.objects, (list, tuple)) else robot.objects, 0, 0.5)
        lows.append(min((pt[8] for pt in near), default=float("nan")))
        out.write(",".join(map(str, [0, t, reward, *before, *action])) + "\n")
        if terminated:
            break

theirs = [r for r in csv.DictReader(open(out_path))]
print("t   | reward        | z             | pitch         | p thigh       | p knee        | p foot        | contact")
for a, b, low, (heel, toe) in zip(rows, theirs, lows, feet):
    cols = [("reward", "reward"), ("obs0", "z"), ("obs7", "pitch"), ("obs8", "th"),
            ("obs10", "knee"), ("obs12", "foot"), ("obs14", "c")]
    cells = " | ".join(f"{float(a[k]):6.2f}/{float(b[k]):6.2f}" for k, _ in cols)
    print(f"{int(a['t']):3d} | {cells} | low {low:6.3f} foot {heel[0]:6.3f},{heel[2]:6.3f} {toe[0]:6.3f},{toe[2]:6.3f}")
print(f"largest gap between pybullet's cached and simulated torso pitch: {max(stale_gap):.4f} rad")
if len(sys.argv) > 4:
    for t, f in enumerate(forces[:int(sys.argv[4])]):
        print(t, f)
