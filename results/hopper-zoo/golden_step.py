"""Golden values for envs' `one_step_in_flight_matches_pybullet` test: PyBullet's
HopperBulletEnv-v0 lifted 0.5 m (root z-slide), every joint at -0.3 rad at rest, one control
step under a constant action. Prints the joint velocities and the torso's pitch and COM
velocity, read with computeForwardKinematics=1 (pybullet's cached link poses can be one substep
old, see README.md)."""
import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401

env = gym.make("HopperBulletEnv-v0")
for action in ([2 / 3, 0, 0], [0, 2 / 3, 0], [0, 0, 2 / 3], [-0.66, 0.36, 0.33]):
    env.reset(seed=0)
    u = env.unwrapped
    c, r = u._p, u.robot
    for j in r.ordered_joints:
        j.reset_current_position(-0.3, 0)
    c.resetJointState(1, 1, 0.5)
    env.step(np.array(action, dtype=np.float32))
    qdot = [j.current_position()[1] for j in r.ordered_joints]
    torso = c.getLinkState(1, 3, computeLinkVelocity=1, computeForwardKinematics=1)
    pitch = c.getEulerFromQuaternion(torso[1])[1]
    print(np.round(action, 4).tolist(), "qdot", np.round(qdot, 4).tolist(),
          "pitch %.5f" % pitch, "torso v", np.round(torso[6], 4).tolist(),
          "torso w", np.round(torso[7], 4).tolist())
