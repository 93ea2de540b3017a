"""One contract for the driver protocols, run against the pybullet station and against the franky
driver talking to franky-sim (MuJoCo, libfranka's protocol on 127.0.0.1).

franky-sim reports no external wrench, so the guard here reads a virtual floor: a wrist sensor
whose z force grows like a stiff spring once the tcp is below a height. The guard, the polling and
the preemption are the real ones."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from core.config import DensepackConfig, PandaConfig
from robot.base import Arm, Gripper, MotionResult, MotionStopped, NotConnectedError, UnreachablePoseError, Wrench
from robot.episode import PhysicsEpisode
from robot.skills import force_guard

franky = pytest.importorskip("franky")
# franky-sim listens on libfranka's fixed command port: one worker runs every test that binds it
pytestmark = pytest.mark.xdist_group("libfranka-port")


class VirtualFloor:
    """A wrist sensor over a virtual floor at `z` (base): 3000 N/m below it, nothing above."""

    name, rate = "virtual floor", 100.0

    def __init__(self, arm: Arm, z: float) -> None:
        self.arm, self.z = arm, z

    def read(self) -> Wrench:
        depth = max(self.z - self.arm.tcp_pose()[2, 3], 0.0)
        return Wrench(np.array([0.0, 0.0, 3000.0 * depth]), np.zeros(3), time.monotonic())


@contextlib.contextmanager
def franky_sim() -> Iterator[str]:
    """A franky-sim server (MuJoCo) bound to 127.0.0.1; yields its address."""
    server = subprocess.Popen(
        [sys.executable, "-m", "franky_sim.run_server", "-s", "mujoco", "--hostname", "127.0.0.1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert server.stdout is not None
        deadline = time.monotonic() + 60
        for line in server.stdout:
            if "Connect to the server" in line:
                break
            assert time.monotonic() < deadline, "franky-sim did not start"
        else:
            pytest.fail(f"franky-sim exited with {server.wait()}")
        yield "127.0.0.1"
    finally:
        server.terminate()
        server.wait(10)
        if server.stdout is not None:
            server.stdout.close()


@pytest.fixture(params=["pybullet", "franky"], scope="module")
def drivers(request, printed, sim_config: DensepackConfig):
    if request.param == "pybullet":
        oracle = sim_config.model_copy(
            update={"perception": sim_config.perception.model_copy(update={"source": "oracle"})}
        )
        with PhysicsEpisode(printed, oracle, seed=0) as episode:
            yield episode.arm, episode.gripper
    else:
        from robot.real.panda import FrankyArm, FrankyGripper

        with franky_sim() as host:
            config = PandaConfig(host=host, dynamics_factor=0.3)
            arm, gripper = FrankyArm(config, sim_config.gripper, 0.0), FrankyGripper(config, sim_config.gripper)
            arm.connect()
            gripper.connect()
            yield arm, gripper
            arm.disconnect()
            gripper.disconnect()


def test_the_drivers_implement_the_protocols(drivers):
    arm, gripper = drivers
    assert isinstance(arm, Arm) and isinstance(gripper, Gripper)
    T = arm.tcp_pose()
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)


def test_a_linear_move_reaches_its_goal_and_keeps_the_rotation(drivers):
    arm, _ = drivers
    start = arm.tcp_pose()
    goal = start.copy()
    goal[:3, 3] += [0.02, -0.02, -0.03]
    result = arm.move_linear(goal, 0.05)
    assert result.reached and not result.stopped_by_guard
    end = arm.tcp_pose()
    assert np.linalg.norm(end[:3, 3] - goal[:3, 3]) < 0.002
    assert np.allclose(end[:3, :3], start[:3, :3], atol=0.01)
    assert result.duration > 0.04 / 0.05 * 0.8  # it went at about the speed asked, not faster


def test_a_free_move_told_the_line_after_it_arrives_where_that_line_goes_on(drivers):
    """`then` is the same call on every driver (the skills pass it at pick, place and push);
    what each does with it differs (the simulator picks its posture, the robot solves its own)."""
    arm, _ = drivers
    start = arm.tcp_pose()
    above = start.copy()
    above[:3, 3] += [0.03, 0.03, 0.0]
    down = above.copy()
    down[2, 3] -= 0.05
    assert arm.move_to(above, 0.3, then=(down,)).reached
    assert arm.move_linear(down, 0.05).reached
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - down[:3, 3]) < 0.002
    assert arm.move_linear(start, 0.05).reached


def test_the_guard_stops_a_descent_at_contact(drivers):
    arm, _ = drivers
    start = arm.tcp_pose()
    floor = VirtualFloor(arm, start[2, 3] - 0.02)
    goal = start.copy()
    goal[2, 3] -= 0.06
    result = arm.move_linear(goal, 0.02, force_guard(floor, floor.read(), 3.0, (2,)))
    assert result.stopped_by_guard and not result.reached
    z = arm.tcp_pose()[2, 3]
    assert start[2, 3] - 0.03 < z < start[2, 3] - 0.02  # stopped within a centimetre past the floor
    back = start.copy()
    assert arm.move_linear(back, 0.05).reached


def test_a_stop_from_another_thread_ends_the_motion_at_once_and_refuses_the_next(drivers):
    arm, _ = drivers
    start = arm.tcp_pose()
    goal = start.copy()
    goal[:3, 3] += [0.0, 0.12, 0.0]  # 12 s at 1 cm/s
    moving, stopped = threading.Event(), threading.Event()
    polls = 0

    def under_way() -> bool:  # a guard that never trips: it tells the test the arm is moving
        nonlocal polls
        polls += 1
        if polls == 20:
            moving.set()
            stopped.wait(5)  # the simulator waits for the stop; the real robot moves on meanwhile
        return False

    outcome: list[BaseException | MotionResult] = []
    mover = threading.Thread(target=lambda: outcome.append(_attempt(arm.move_linear, goal, 0.01, under_way)))
    mover.start()
    assert moving.wait(10)
    t_stop = time.monotonic()
    arm.stop()  # the operator's abort, from the API's thread
    stopped.set()
    mover.join(5)
    assert not mover.is_alive() and time.monotonic() - t_stop < 1.0
    assert isinstance(outcome[0], MotionStopped) and "stopped by an abort" in str(outcome[0])
    halted = arm.tcp_pose()
    assert np.linalg.norm(halted[:3, 3] - goal[:3, 3]) > 0.08  # it stopped near where it was told to
    with pytest.raises(MotionStopped, match="refused until clear_stop"):
        arm.move_linear(start, 0.05)
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - halted[:3, 3]) < 0.003  # nothing moved
    arm.clear_stop()
    assert arm.move_linear(start, 0.05).reached


def _attempt(move, *args):
    try:
        return move(*args)
    except BaseException as err:
        return err


def test_an_unreachable_pose_is_refused_before_moving(drivers):
    arm, _ = drivers
    before = arm.tcp_pose()
    far = before.copy()
    far[:3, 3] = [2.0, 0.0, 0.3]
    assert not arm.reachable(far)
    with pytest.raises(UnreachablePoseError):
        arm.move_linear(far, 0.05)
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - before[:3, 3]) < 0.001


def test_the_gripper_opens_and_reports_its_grasp(drivers, request):
    _, gripper = drivers
    gripper.open(0.07)
    assert gripper.width() == pytest.approx(0.07, abs=0.005)
    assert gripper.grasp(0.03, 20.0) == gripper.is_holding()
    if "pybullet" in request.node.callspec.id:
        # closing on nothing holds nothing (franky-sim's hand settles at the commanded width
        # instead of closing until contact, so it reports every grasp as a success)
        assert not gripper.is_holding() and gripper.width() < 0.01
    gripper.open(0.07)
    assert not gripper.is_holding()


def test_a_disconnected_driver_refuses_by_name(printed, sim_config):
    from robot.real.panda import FrankyArm

    arm = FrankyArm(PandaConfig(host="127.0.0.1"), sim_config.gripper, 0.0)
    with pytest.raises(NotConnectedError, match=r"Panda at 127\.0\.0\.1 is not connected"):
        arm.tcp_pose()
