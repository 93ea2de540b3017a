"""The franky driver's failure paths, on a scripted stand-in for franky.Robot and franky.Gripper
(franky-sim, in test_contract.py, cannot raise a reflex, drop the network or refuse the hand).
The motions, reactions and exceptions are franky's own."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import franky
import numpy as np
import pytest

from core.config import PandaConfig
from robot.base import Device, DeviceError, MotionStopped
from robot.real import panda
from robot.real.panda import FrankyArm, FrankyGripper, force_reaction

HOLDING = np.array([0.2, -0.1, 5.9, 0.0, 0.0, 0.0])


class ScriptedRobot:
    """Moves nowhere: `join_motion` says whether the motion has ended (after `ends_after` polls)."""

    def __init__(
        self,
        at: np.ndarray,
        ends_after: int | None = None,
        state_error: bool = False,
        speed_limit: float = 1.7,
        planner_failures: tuple[int, ...] = (),
    ) -> None:
        self.at, self.ends_after, self.state_error = at, ends_after, state_error
        # the error codes franky's trajectory generator fails with on the first poll of the next motions
        self.planner_failures = list(planner_failures)
        self.on_planner_failure = lambda: None  # what else happens as it fails (a contact, an abort)
        self.stop_fails = False  # a stop motion's own plan fails
        self.motions: list[str] = []
        self.sent: list = []
        self.translation_velocity_limit = SimpleNamespace(get=lambda: speed_limit)
        self.polls = 0
        # the robot's external-force estimate while it holds a 0.6 kg object the load model lacks
        self.state = SimpleNamespace(
            F_T_EE=SimpleNamespace(matrix=np.eye(4)),
            O_F_ext_hat_K=HOLDING,
            robot_mode=franky.RobotMode.Idle,
            dq=np.zeros(7),
        )

    @property
    def current_cartesian_state(self):
        if self.state_error:
            raise franky.NetworkException("libfranka: connection lost")
        return SimpleNamespace(pose=SimpleNamespace(end_effector_pose=SimpleNamespace(matrix=self.at)))

    def move(self, motion, asynchronous=False):
        self.motions.append(type(motion).__name__)
        self.sent.append(motion)
        if self.stop_fails and "Stop" in type(motion).__name__:
            raise RuntimeError("Motion planner failed with error code -111")

    def join_motion(self, timeout):
        self.polls += 1
        if self.planner_failures:
            self.on_planner_failure()
            raise RuntimeError(f"Motion planner failed with error code {self.planner_failures.pop(0)}")  # as franky
        return self.ends_after is not None and self.polls >= self.ends_after


def _arm(robot: ScriptedRobot, sim_config) -> FrankyArm:
    arm = FrankyArm(PandaConfig(host="127.0.0.1"), sim_config.gripper, 0.0)
    arm.robot = robot
    Device.connect(arm)  # connected to the stand-in, not to a robot
    return arm


def _start_and_goal(arm: FrankyArm) -> tuple[np.ndarray, np.ndarray]:
    start = np.eye(4)
    start[:3, :3] = np.diag([1.0, -1.0, -1.0])
    start[:3, 3] = [0.5, 0.0, 0.2]
    goal = start.copy()
    goal[2, 3] = 0.1
    return start @ np.linalg.inv(arm._T_ee_tcp()), goal


def test_the_tcp_lies_past_the_wrist_sensor_stack_and_an_unmeasured_stack_refuses_to_connect(sim_config):
    # the hand was taken as bolted to the flange: with a 35 mm sensor stack every pose, the
    # descent's end included, put the fingertips 35 mm lower than planned
    flange = np.eye(4)
    flange[:3, :3] = np.diag([1.0, -1.0, -1.0])  # the tool pointing down
    flange[:3, 3] = [0.5, 0.0, 0.4]
    bare, stacked = (FrankyArm(PandaConfig(host="127.0.0.1"), sim_config.gripper, h) for h in (0.0, 0.035))
    for arm in (bare, stacked):
        arm.robot = ScriptedRobot(flange)
        Device.connect(arm)
    drop = bare.tcp_pose()[:3, 3] - stacked.tcp_pose()[:3, 3]
    assert np.allclose(drop, [0.0, 0.0, 0.035], atol=1e-9)
    with pytest.raises(DeviceError, match=r"hardware\.ft\.stack_height is not set in the config: measure"):
        FrankyArm(PandaConfig(host="127.0.0.1"), sim_config.gripper, None).connect()


def test_check_hardware_says_an_arm_that_answers_still_needs_its_stack_height(sim_config):
    from robot.real.check import panda_probe

    arm = _arm(ScriptedRobot(np.eye(4)), sim_config)
    with pytest.raises(DeviceError, match=r"answers \(tcp at \[.*\]\), but hardware\.ft\.stack_height is not set"):
        panda_probe(arm, None)
    assert panda_probe(arm, 0.035) == "tcp at [0.0, 0.0, 0.152]"  # plain numbers, not np.float64(...)


class _InReflex(ScriptedRobot):
    """A robot already in a reflex: it refuses the stop motion."""

    def move(self, motion, asynchronous=False):
        super().move(motion, asynchronous)
        if type(motion).__name__ == "CartesianStopMotion":
            raise franky.ControlException("libfranka: cartesian_reflex")


@pytest.mark.parametrize("robot_kind", [ScriptedRobot, _InReflex])
@pytest.mark.parametrize(
    "ends_the_loop",
    [
        lambda: DeviceError("ATI Net F/T at 127.0.0.1:49152 stopped streaming: the newest sample is 0.31 s old"),
        KeyboardInterrupt,  # Ctrl-C
    ],
)
def test_whatever_ends_the_polling_loop_stops_the_motion_then_goes_up_itself(sim_config, robot_kind, ends_the_loop):
    # a guard that cannot read (a silent sensor) or Ctrl-C left the polling loop with franky's
    # asynchronous motion still running on the robot; and the franky error of a robot that
    # refused the stop replaced the one that needed it (a "station error", not a fault)
    robot = robot_kind(np.eye(4))
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    raised = ends_the_loop()

    def guard():
        raise raised

    with pytest.raises(type(raised)) as caught:
        arm.move_linear(goal, 0.02, guard)
    assert caught.value is raised
    assert robot.motions == ["CartesianMotion", "CartesianStopMotion"]


def test_a_stop_by_the_robots_own_force_reaction_is_a_guard_stop(sim_config):
    robot = ScriptedRobot(np.eye(4), ends_after=1)  # the reaction ends it at once, short of the goal
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)

    def guard():
        return False  # between two polls: the wrist never read the contact

    guard.force_limit = ((2,), 8.0)
    result = arm.move_linear(goal, 0.02, guard)
    assert not result.reached and result.stopped_by_guard
    # without a reaction, a motion that ends where it should is reached and not stopped
    robot.at = goal @ np.linalg.inv(arm._T_ee_tcp())
    done = arm.move_linear(goal, 0.02)
    assert done.reached and not done.stopped_by_guard


@pytest.mark.parametrize("failures", [1, 2])
def test_a_motion_the_trajectory_generator_fails_on_runs_once_more_and_twice_is_a_device_error(sim_config, failures):
    # franky's ruckig failed on a line back up on franky-sim (error -111, in CI): its RuntimeError
    # went up past the driver, a crash of the station instead of a fault for the operator
    robot = ScriptedRobot(np.eye(4), ends_after=failures + 1, planner_failures=(-111,) * failures)
    arm = _arm(robot, sim_config)
    start, goal = _start_and_goal(arm)
    if failures == 1:
        robot.at = goal @ np.linalg.inv(arm._T_ee_tcp())  # the second run arrives
        assert arm.move_linear(goal, 0.02).reached
    else:
        robot.at = start
        with pytest.raises(
            DeviceError,
            match=r"Panda at 127\.0\.0\.1: franky's trajectory generator failed on this motion twice \(Motion "
            r"planner failed with error code -111; then Motion planner failed with error code -111\); the arm "
            r"stopped at \[0\.5, 0\.0, 0\.2\] short of \[0\.5, 0\.0, 0\.1\]$",
        ):
            arm.move_linear(goal, 0.02)
    # a fresh motion each time (franky refuses to run one twice); no stop sent to a cancelled one
    assert robot.motions == ["CartesianMotion", "CartesianMotion"] and robot.sent[0] is not robot.sent[1]


def test_a_planner_failure_is_not_run_again_where_running_again_cannot_help(sim_config, monkeypatch):
    monkeypatch.setattr(panda, "SETTLE_S", 0.05)
    robot = ScriptedRobot(np.eye(4), ends_after=2, planner_failures=(-100,))  # invalid input: the same each time
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    with pytest.raises(DeviceError, match=r"refused this motion \(Motion planner failed with error code -100\)"):
        arm.move_linear(goal, 0.02)
    # the cut-off motion left the robot in a reflex (a Panda's may), where a new motion is refused
    robot.planner_failures, robot.state.robot_mode = [-111], franky.RobotMode.Reflex
    with pytest.raises(
        DeviceError,
        match=r"\(Motion planner failed with error code -111\) and the robot is in "
        r"Reflex mode, joints at up to 0\.000 rad/s; .*\(call recover\(\) before the next motion\)$",
    ):
        arm.move_linear(goal, 0.02)
    # idle, but the joints still braking past the settling time
    robot.planner_failures, robot.state.robot_mode, robot.state.dq = [-111], franky.RobotMode.Idle, np.full(7, 0.2)
    with pytest.raises(DeviceError, match=r"Idle mode, joints at up to 0\.200 rad/s"):
        arm.move_linear(goal, 0.02)
    assert robot.motions == ["CartesianMotion"] * 3  # not one run again


def test_a_planner_failure_in_contact_or_during_an_abort_ends_the_motion_there(sim_config):
    robot = ScriptedRobot(np.eye(4), ends_after=3, planner_failures=(-111,))
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    contact = threading.Event()

    def guard():
        return contact.is_set()

    robot.on_planner_failure = contact.set  # the descent met the part as it failed: the wrist reads it
    result = arm.move_linear(goal, 0.02, guard)
    assert result.stopped_by_guard and not result.reached and robot.motions == ["CartesianMotion"]

    # the robot's own force estimate moved past its reaction's change from the first run's start
    guard.force_limit = ((2,), 3.0)
    contact.clear()
    robot.planner_failures = [-111]
    robot.on_planner_failure = lambda: setattr(robot.state, "O_F_ext_hat_K", HOLDING + [0.0, 0.0, 6.5, 0, 0, 0])
    result = arm.move_linear(goal, 0.02, guard)
    assert result.stopped_by_guard and robot.motions == ["CartesianMotion"] * 2

    # clear of contact, the line runs again with its reactions built from the first run's start
    robot.state.O_F_ext_hat_K, robot.planner_failures = HOLDING, [-111]
    robot.on_planner_failure = lambda: setattr(robot.state, "O_F_ext_hat_K", HOLDING + [0.0, 0.0, 2.0, 0, 0, 0])
    robot.polls, robot.ends_after = 0, 2
    arm.move_linear(goal, 0.02, guard)
    assert robot.motions == ["CartesianMotion"] * 4 and len(robot.sent[3].reactions) == 1

    robot.planner_failures, robot.on_planner_failure = [-111], arm.stop  # an abort as it failed
    with pytest.raises(MotionStopped, match="stopped by an abort"):
        arm.move_linear(goal, 0.02)
    assert robot.motions == ["CartesianMotion"] * 5


def test_a_force_reaction_that_fired_before_a_planner_failure_is_contact_though_the_force_fell_back(
    sim_config, monkeypatch
):
    # the reaction's stop motion failed to plan after an impact whose spike had passed: the force
    # read under the reaction's change, and the line ran again into what it hit
    made: list[threading.Event] = []
    real = FrankyArm._stop_reaction
    monkeypatch.setattr(
        FrankyArm, "_stop_reaction", staticmethod(lambda c, fired: made.append(fired) or real(c, fired))
    )
    robot = ScriptedRobot(np.eye(4), ends_after=3, planner_failures=(-111,))
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    robot.on_planner_failure = lambda: made[-1].set()  # franky's callback, from its control loop

    def guard():
        return False

    guard.force_limit = ((2,), 3.0)
    result = arm.move_linear(goal, 0.02, guard)
    assert result.stopped_by_guard and not result.reached and robot.motions == ["CartesianMotion"]
    assert len(made) == 1 and len(robot.sent[0].reactions) == 1


def test_an_abort_while_a_planner_failure_settles_sends_no_motion_again(sim_config):
    robot = ScriptedRobot(np.eye(4), ends_after=3, planner_failures=(-111,))
    robot.state.dq = np.full(7, 0.2)  # still braking: the driver waits for it to settle
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    threading.Timer(0.1, arm.stop).start()
    t0 = time.monotonic()
    with pytest.raises(MotionStopped, match="stopped by an abort"):
        arm.move_linear(goal, 0.02)
    assert time.monotonic() - t0 < 0.5 and robot.motions.count("CartesianMotion") == 1


def test_a_stop_whose_own_plan_fails_has_stopped_and_another_runtime_error_still_stops(sim_config):
    robot = ScriptedRobot(np.eye(4))  # the motion runs on until stopped
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    robot.stop_fails = True  # libfranka cancelled the stop motion on its own planner failure: still
    result = arm.move_linear(goal, 0.02, lambda: True)
    assert result.stopped_by_guard and robot.motions == ["CartesianMotion", "CartesianStopMotion"]

    robot.stop_fails, robot.motions = False, []

    def join_motion(timeout):  # any other error out of franky's control thread
        raise RuntimeError("std::bad_alloc")

    robot.join_motion = join_motion
    with pytest.raises(RuntimeError, match="bad_alloc"):
        arm.move_linear(goal, 0.02)
    assert robot.motions == ["CartesianMotion", "CartesianStopMotion"]


def _reactions_built(sim_config, monkeypatch, force_limit) -> list[tuple]:
    """The (axis, start, change) of each franky force reaction a guarded line builds, for a guard
    that never trips with `force_limit` (axes, threshold N)."""
    built: list[tuple] = []
    monkeypatch.setattr(panda, "force_reaction", lambda *a: built.append(a) or force_reaction(*a))
    robot = ScriptedRobot(np.eye(4))
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    robot.ends_after = 1

    def guard():
        return False

    guard.force_limit = force_limit
    arm.move_linear(goal, 0.02, guard)
    return built


def test_the_robots_force_reaction_is_a_change_from_the_motions_start(sim_config, monkeypatch):
    """The fast guard at 2 x 3 N must not fire on the 5.9 N the held object already puts on
    the estimate: it compares the change, as the wrist guard does."""
    assert _reactions_built(sim_config, monkeypatch, ((2,), 3.0)) == [(2, 5.9, 6.0)]
    # franky's own rendering of the condition its 1 kHz loop evaluates
    assert str(force_reaction(2, 5.9, 6.0)) == "((F_z) - (5.900000) > 6.000000) || ((F_z) - (5.900000) < -6.000000)"
    assert str(force_reaction(0, 0.2, 6.0)).startswith("((F_x) - (0.200000) > 6.000000)")


def test_a_lost_connection_reading_the_pose_is_a_device_error(sim_config):
    arm = _arm(ScriptedRobot(np.eye(4), state_error=True), sim_config)
    with pytest.raises(DeviceError, match=r"Panda at 127\.0\.0\.1: libfranka: connection lost"):
        arm.tcp_pose()


class ScriptedHand:
    def __init__(self, moves: bool | Exception) -> None:
        self.moves, self.width, self.is_grasped = moves, 0.031, True

    def move(self, width, speed):
        if isinstance(self.moves, Exception):
            raise self.moves
        return self.moves

    def grasp(self, *args, **kwargs):
        raise franky.CommandException("libfranka gripper: command failed")


def _hand(hand: ScriptedHand, sim_config) -> FrankyGripper:
    gripper = FrankyGripper(PandaConfig(host="127.0.0.1"), sim_config.gripper)
    gripper.hand = hand
    Device.connect(gripper)
    return gripper


def test_a_hand_that_does_not_open_or_refuses_is_a_device_error(sim_config):
    with pytest.raises(DeviceError, match=r"Franka Hand at 127\.0\.0\.1: did not open to 70 mm \(at 31 mm\)"):
        _hand(ScriptedHand(False), sim_config).open(0.07)
    refused = _hand(ScriptedHand(franky.CommandException("libfranka gripper: command failed")), sim_config)
    with pytest.raises(DeviceError, match=r"Franka Hand at 127\.0\.0\.1: libfranka gripper: command failed"):
        refused.open(0.07)
    with pytest.raises(DeviceError, match="command failed"):
        refused.grasp(0.03, 20.0)
    _hand(ScriptedHand(True), sim_config).open(0.07)  # opened: no error


@pytest.mark.parametrize("speed_limit", [3.0, 1.7])  # franky built for libfranka < 0.10 (a Panda's), >= 0.10
def test_a_commanded_speed_is_a_fraction_of_the_robots_own_translation_limit(sim_config, speed_limit):
    # a fixed 1.7 m/s ran a Panda, whose franky has 3.0, 1.76 times as fast as commanded
    robot = ScriptedRobot(np.eye(4), ends_after=1, speed_limit=speed_limit)
    arm = _arm(robot, sim_config)
    robot.at, goal = _start_and_goal(arm)
    arm.move_linear(goal, 0.02)
    velocity = robot.sent[0].relative_dynamics_factor.velocity * arm.config.dynamics_factor * speed_limit
    assert velocity == pytest.approx(0.02, rel=1e-6)


def test_a_robot_that_accepts_and_never_answers_is_unreachable_after_the_connect_timeout(sim_config, monkeypatch):
    # libfranka's handshake blocked in C++ for minutes, past Ctrl-C: check-hardware printed nothing
    answer = threading.Event()

    class SilentFranky:
        Exception = franky.Exception
        RealtimeConfig = franky.RealtimeConfig

        @staticmethod
        def Robot(host, realtime_config):
            answer.wait(30)

        @staticmethod
        def Gripper(host):
            answer.wait(30)

    monkeypatch.setattr(panda, "_franky", lambda: SilentFranky)
    config = PandaConfig(host="127.0.0.1", connect_timeout=0.2)
    for device in (FrankyArm(config, sim_config.gripper, 0.0), FrankyGripper(config, sim_config.gripper)):
        t0 = time.monotonic()
        with pytest.raises(
            DeviceError, match=r"at 127\.0\.0\.1 did not answer within 0\.2 s \(hardware\.panda\.connect_timeout\)"
        ):
            device.connect()
        assert time.monotonic() - t0 < 2.0
        assert not device.is_connected
    answer.set()


def test_a_refused_connection_is_unreachable_with_libfrankas_reason(sim_config, monkeypatch):
    class RefusingFranky:
        Exception = franky.Exception
        RealtimeConfig = franky.RealtimeConfig

        @staticmethod
        def Robot(host, realtime_config):
            raise franky.NetworkException("libfranka: Connection to FCI refused")

    monkeypatch.setattr(panda, "_franky", lambda: RefusingFranky)
    refused = r"^Panda at 127\.0\.0\.1 is unreachable: libfranka: Connection to FCI refused$"
    with pytest.raises(DeviceError, match=refused):
        FrankyArm(PandaConfig(host="127.0.0.1"), sim_config.gripper, 0.0).connect()


@pytest.mark.xdist_group("libfranka-port")  # with test_contract.py's franky-sim
def test_real_franky_against_a_host_that_accepts_and_never_answers_gives_up_at_the_timeout(sim_config):
    # libfranka's own handshake, not a stand-in: it must leave the interpreter free to time out
    import socket

    silent = socket.socket()
    silent.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        silent.bind(("127.0.0.1", 1337))  # libfranka's command port
    except OSError:
        silent.close()
        pytest.skip("127.0.0.1:1337 is in use")
    silent.listen(1)
    try:
        arm = FrankyArm(PandaConfig(host="127.0.0.1", connect_timeout=0.5), sim_config.gripper, 0.0)
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=r"did not answer within 0\.5 s"):
            arm.connect()
        assert time.monotonic() - t0 < 3.0
    finally:
        silent.close()  # the handshake left waiting gets EOF and ends


def test_the_robots_force_reaction_stays_below_its_collision_reflex(sim_config, monkeypatch):
    # a 2.9 kg part's carry guard is 8 + 2.9 x 5 = 22.5 N; at the 2 x margin its reaction (45 N)
    # came above the 40 N reflex, which faults the station where the reaction only stops the motion
    built = _reactions_built(sim_config, monkeypatch, ((0, 1, 2), 22.5))
    reflex = sim_config.hardware.panda.collision_force
    assert [change for _, _, change in built] == [pytest.approx(0.9 * reflex)] * 3 and 0.9 * reflex < 45.0
