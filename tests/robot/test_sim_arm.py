"""The simulated arm's straight lines: IK within the joint limits where pybullet's own IK stalls,
and joint speeds within the limits where the IK swings through the shoulder singularity."""

from __future__ import annotations

import numpy as np
import pytest

from robot.base import UnreachablePoseError
from robot.sim.drivers import IK_POSITION_TOL, LINE_JOINT_SPEED, MAX_JOINT_STEP, PandaKinematics, SimArm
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

# Recorded in an episode (oracle seed 7): duck_1 carried straight down above its goal with joint 2
# near 0 (joints 1 and 3 turn about one axis) and the wrist at its limit; the IK swings joints 1
# and 3 1.8 rad apart on the way. Full precision: rounded to 4 decimals, the line has no IK.
Q_SINGULAR = [
    0.33674307753111204,
    -0.2807682707266051,
    -0.23379751851250757,
    -2.4228740809504354,
    -0.07656328668201885,
    2.147886612533698,
    -2.955980055709792,
]
Z_SINGULAR_GOAL = 0.0713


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
    a, d = start[:3, 3], goal[:3, 3] - start[:3, 3]
    for q in path[::25]:  # the hand follows the line (slower where a joint would be too fast) at its fixed rotation
        F = kin.fk(q)
        assert np.linalg.norm(F[:3, 3] - a - d * np.clip((F[:3, 3] - a) @ d / (d @ d), 0, 1)) < 2e-3
        assert np.degrees(np.arccos(np.clip(F[:3, 2] @ goal[:3, 2], -1, 1))) < 0.5
    assert np.linalg.norm(kin.fk(path[-1])[:3, 3] - goal[:3, 3]) < IK_POSITION_TOL


def _stand_at(arm: SimArm, q: list[float]) -> None:
    world = arm.world
    for j, v in zip(world.arm_joints, q, strict=True):
        world.p.resetJointState(world.robot, j, v)
    arm._q_cmd = np.asarray(q)
    world.hold_arm(arm._q_cmd)


def test_a_line_through_the_shoulder_singularity_keeps_every_joint_within_its_speed(arm):
    q0 = np.asarray(Q_SINGULAR)
    world = arm.world
    start = arm.kin.fk(q0)
    goal = start.copy()
    goal[2, 3] = Z_SINGULAR_GOAL
    line = arm._line(start, goal, 0.05)
    path = np.asarray(arm._line_path(line, q0, goal))
    tick = world.steps_per_sample * world.dt
    speed = np.abs(np.diff(np.r_[q0[None], path], axis=0)).max(axis=0) / tick  # (7,) rad/s
    assert abs(path[-1, 0] - q0[0]) > 1.0  # the swing this case is about: joint 1 turns over 1 rad
    assert np.all(speed <= LINE_JOINT_SPEED * world.q_velocity + 1e-6)  # untimed: joint 1 at 3.2x its limit
    assert np.linalg.norm(arm.kin.fk(path[-1])[:3, 3] - goal[:3, 3]) < IK_POSITION_TOL


def test_a_carry_through_the_shoulder_singularity_does_not_lurch_the_held_object(arm, printed):
    """Joints asked beyond their speed lag, then stop out of step: the tcp lurched at 63 m/s^2
    (0.7 m/s in a 0.05 m/s move), 11 N on the 0.18 kg duck, and the 8 N guard stopped a carry
    that touched nothing."""
    world = arm.world
    _stand_at(arm, Q_SINGULAR)
    velocity = []

    def sample() -> bool:
        velocity.append(world.p.getLinkState(world.robot, world.tcp_link, computeLinkVelocity=True)[6])
        return False

    goal = world.tcp_pose()
    goal[2, 3] = Z_SINGULAR_GOAL
    assert arm.move_linear(goal, 0.05, sample).reached
    tick = world.steps_per_sample * world.dt
    v = np.asarray(velocity)  # (T, 3) m/s, base
    acceleration = np.linalg.norm(np.diff(v, axis=0), axis=1).max() / tick  # m/s^2
    assert np.linalg.norm(v, axis=1).max() < 0.06  # m/s: the line's own speed, no more
    assert acceleration < 6.0
    assert printed["duck_1"].mass * acceleration < world.config.execution.collision_force_threshold / 4


def test_reaches_tells_before_anything_moves_whether_the_lines_will_run(arm):
    start = np.asarray(T_START)
    goal = start.copy()
    goal[2, 3] = Z_GOAL
    out = start.copy()
    out[0, 3] = 0.95  # past the Panda's 0.855 m reach
    here, q = arm.tcp_pose(), arm._q_cmd.copy()
    assert arm.reaches([start, goal])
    assert not arm.reaches([start, out]) and not arm.reaches([out])
    assert np.array_equal(arm._q_cmd, q) and np.allclose(arm.tcp_pose(), here)  # a check, not a motion
    # and the motions bear it out
    assert arm.move_to(start, 0.5, then=[goal]).reached
    assert arm.move_linear(goal, 0.05).reached
    arm.move_linear(start, 0.05)
    with pytest.raises(UnreachablePoseError):
        arm.move_linear(out, 0.05)


# Recorded in a paper-bench trial (A2 no push, seed 8): vase_2 carried to above its goal, the arm
# arriving from where the carry left it, in a posture whose wrist stands 0.01 rad inside its limit.
# move_to checked the straight lines down at 4 mm steps (no IK) and at 0.3 mm (IK all the way);
# the approach at 0.05 m/s, its IK points 0.8 mm apart, drifted along the null space into the
# limit part-way down, and the placement failed as `unreachable pose` after the plan-time reach
# check had passed it.
Q_CARRIED = [
    0.43719570982053796,
    0.1352251300446814,
    0.32291664826491856,
    -1.929457218236632,
    -0.049687943223908314,
    2.056335077310491,
    0.003642355895144037,
]
T_ABOVE = [
    [-0.3982499395707108, -0.9172767223881321, 4.65180492028594e-05, 0.4542158787932745],
    [-0.9172767223881321, 0.39824993957071075, -2.8922913770657033e-05, 0.11316326593590928],
    [8.004503588946598e-06, -5.418848628177286e-05, -1.0, 0.2697997855717055],
    [0.0, 0.0, 0.0, 1.0],
]
Z_STANDOFF, Z_DESCENT_END = 0.08704902856461949, 0.0320490285646195


def test_the_lines_move_to_checked_run_at_their_own_speeds(arm):
    _stand_at(arm, Q_CARRIED)
    above = np.asarray(T_ABOVE)
    standoff, end = above.copy(), above.copy()
    standoff[2, 3], end[2, 3] = Z_STANDOFF, Z_DESCENT_END
    assert arm.reaches([above, standoff, end])
    assert arm.move_to(above, 0.5, then=[standoff, end]).reached
    q = arm._q_cmd.copy()
    line = arm._line(arm.tcp_pose(), standoff, 0.05)
    with pytest.raises(UnreachablePoseError, match="no IK solution"):  # on its own steps
        arm._line_solutions(line, q, standoff)
    assert arm.move_linear(standoff, 0.05).reached  # near the postures move_to checked
    assert arm.move_linear(end, 0.02).reached
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - end[:3, 3]) < 2e-3
