"""PyBullet's contact flag against the end-of-step height of each contact link of
HalfCheetahBulletEnv-v0 (the calibration behind envs' CONTACT_HEIGHT, docs/ENVIRONMENTS.md
"Contact flags"): EPISODES episodes (reset seeds 100..) of 300 uniform random-action steps;
per step and link, the lowest point of its collision capsule (from its pose) and whether
getContactPoints with the floor reports a point; then the flagged share per height bin.

    python pyb_flag_calib.py [EPISODES]
"""
import sys, numpy as np, gymnasium as gym, pybullet_envs_gymnasium  # noqa
env = gym.make("HalfCheetahBulletEnv-v0"); u = env.unwrapped
rng = np.random.default_rng(0)
rows = []
for ep in range(int(sys.argv[1]) if len(sys.argv) > 1 else 5):
    env.reset(seed=100 + ep)
    p = u._p; robot = u.robot
    body = robot.robot_body.bodies[robot.robot_body.bodyIndex]
    feet = robot.feet  # [ffoot, fshin, fthigh, bfoot, bshin, bthigh]
    shapes = {}
    for f in feet:
        for s in p.getCollisionShapeData(body, f.bodyPartIndex):
            shapes[f.bodyPartIndex] = s
    for t in range(300):
        a = rng.uniform(-1, 1, 6).astype(np.float32)
        env.step(a)
        for i, f in enumerate(feet):
            s = shapes[f.bodyPartIndex]
            geom, dims, lpos, lorn = s[2], s[3], s[5], s[6]
            ls = p.getLinkState(body, f.bodyPartIndex, computeForwardKinematics=1)
            # link frame = URDF link frame (ls[4], ls[5]); collision frame relative to it
            wpos, worn = p.multiplyTransforms(ls[4], ls[5], lpos, lorn)
            R = np.array(p.getMatrixFromQuaternion(worn)).reshape(3, 3)
            h, r = dims[0], dims[1]  # capsule: height, radius
            axis = R[:, 2]
            z = min(wpos[2] + 0.5 * h * axis[2], wpos[2] - 0.5 * h * axis[2]) - r
            pts = p.getContactPoints(bodyA=body, linkIndexA=f.bodyPartIndex)
            ground = [c for c in pts if c[2] != body]
            d = min((c[8] for c in ground), default=None)
            rows.append((i, z, int(bool(ground)), d if d is not None else np.nan))
a = np.array(rows)
print("geom", geom, "dims", dims)
for lo, hi in [(-0.02,0)]+[(x/1000,(x+1)/1000) for x in range(0,14)]+[(0.014,0.05)]:
    m = (a[:, 1] >= lo) & (a[:, 1] < hi)
    if m.sum():
        print(f"end-of-step lowest z in [{lo*1000:5.1f},{hi*1000:5.1f}) mm: n {m.sum():5d} flagged {a[m,2].mean():.3f}")
fl = a[a[:, 2] == 1]
print("flagged: max geometric z %.4f, reported d range %.4f..%.4f" % (fl[:, 1].max(), np.nanmin(fl[:, 3]), np.nanmax(fl[:, 3])))
