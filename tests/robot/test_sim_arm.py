"""The simulated arm's straight lines: IK within the joint limits where pybullet's own IK stalls."""

from __future__ import annotations

import numpy as np
import pytest

from robot.base import UnreachablePoseError
from robot.sim.drivers import IK_POSITION_TOL, MAX_JOINT_STEP, PandaKinematics, SimArm
from robot.sim.world import SimWorld

# Recorded in an episode (oracle seed 2, per-cell grounding): an L carried down to its goal near
# the robot's base with the hand tilted 28 deg, the elbow folded (joint 4 at -2.8 rad).
Q_START = [0.32571, -0.48522, -0.13418, -2.78410, 0.06232, 2.78518, 0.56819]
T_START = [
    [0.8276750, 0.3498481, 0.4388171, 0.4548735],
    [0.3054704, -0.9367786, 0.1706862, 0.1001438],
    [0.4707887, -0.0072271, -0.8822164, 0.2676488],
    [0.0, 0.0, 0.0, 1.0],
]
Z_GOAL = 0.11893


@pytest.fixture
def arm(sim_config):
    world = SimWorld(sim_config, seed=0)
    arm = SimArm(world)
    arm.connect()
    yield arm
    arm.disconnect()
    world.close()


def test_a_line_down_near_the_base_stays_within_the_joint_limits(arm, monkeypatch):
    start = np.asarray(T_START)
    goal = start.copy()
    goal[2, 3] = Z_GOAL
    q0 = np.asarray(Q_START)
    line = arm._line(start, goal, 0.05)
    with monkeypatch.context() as m:  # pybullet's IK alone: it stalls at a joint limit part way
        m.setattr(PandaKinematics, "_bounded_ik", lambda self, T, seed: None)
        with pytest.raises(UnreachablePoseError, match="no IK solution"):
            arm._line_path(line, q0, goal)
    path = np.asarray(arm._line_path(line, q0, goal))
    kin = arm.kin
    assert np.all(path >= kin.lower - 1e-9) and np.all(path <= kin.upper + 1e-9)
    assert np.abs(np.diff(np.r_[q0[None], path], axis=0)).max() < MAX_JOINT_STEP  # no jump
    for i in range(0, len(path), 25):  # the hand follows the line at its fixed rotation
        F = kin.fk(path[i])
        assert np.linalg.norm(F[:3, 3] - line[i][:3, 3]) < 2e-3
        assert np.degrees(np.arccos(np.clip(F[:3, 2] @ goal[:3, 2], -1, 1))) < 0.5
    assert np.linalg.norm(kin.fk(path[-1])[:3, 3] - goal[:3, 3]) < IK_POSITION_TOL
