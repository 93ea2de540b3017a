"""The Franka Panda and its gripper through franky-control.

Motions are franky Cartesian (linear) and joint motions. A guarded motion runs asynchronously
and its guard (the skills' wrist-force check) is polled at the sensor rate; when it trips, the
motion is preempted by franky's stop. The robot's own collision reflex is set above both guards
so the guard, not the reflex, ends a contact. Targets outside the configured workspace box, and
speeds beyond the configured limit, are refused before anything moves. A reflex or a lost
connection raises DeviceError with the robot's message; `recover()` clears it. A motion franky's
trajectory generator fails on runs once more from where the arm stopped, and a DeviceError after.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

import numpy as np

from core.config import GripperConfig, PandaConfig
from core.gripper import FinRayGripper
from robot.base import (
    GRASP_EPSILON,
    Device,
    DeviceError,
    Guard,
    MotionResult,
    MotionStopped,
    UnreachablePoseError,
    requires_connection,
)


def _franky() -> Any:  # imported on use: the simulator does not need libfranka
    try:
        import franky
    except ImportError:
        raise DeviceError("franky-control is not installed: pip install 'densepack[hardware]'") from None
    return franky


def connect_within(seconds: float, name: str, make: Callable[[], Any]) -> Any:
    """`make()`, a libfranka connection, or DeviceError after `seconds`: libfranka's handshake
    blocks in C++, past Ctrl-C, while a host accepts the connection and never answers (three
    minutes and more). The thread left waiting is a daemon; it ends with the process."""
    franky, result = _franky(), Future[Any]()

    def attempt() -> None:
        try:
            result.set_result(make())
        except BaseException as err:  # handed to the caller
            result.set_exception(err)

    threading.Thread(target=attempt, name=f"densepack-connect {name}", daemon=True).start()
    try:
        return result.result(timeout=seconds)
    except FutureTimeout:
        raise DeviceError(
            f"{name} did not answer within {seconds:g} s (hardware.panda.connect_timeout): check "
            "hardware.panda.host, that the robot is on with FCI active in Desk, and that no other "
            "program is connected to it"
        ) from None
    except franky.Exception as err:
        raise DeviceError(f"{name} is unreachable: {err}") from None


@contextlib.contextmanager
def franky_errors(name: str) -> Iterator[None]:
    """libfranka's exceptions (a network drop, a refused command) as the DeviceError the
    station turns into a fault for the operator."""
    franky = _franky()
    try:
        yield
    except franky.Exception as err:
        raise DeviceError(f"{name}: {err}") from None


#: the robot's own force reaction fires at most at this share of its collision reflex's force
REFLEX_SHARE = 0.9

#: how franky's trajectory generator (ruckig, run in the 1 kHz loop) reports a state it cannot
#: plan from: "error code -111" (its time synchronisation) came once in 120 moves on franky-sim
#: beside two busy processes (none alone). libfranka cancels the motion and the arm stops
PLANNER_FAILURE = "Motion planner failed with error code "
#: ruckig's numerical failures (execution time, synchronisation), which the same motion planned
#: again from a standstill does not repeat; the others (-100 invalid input, -102 position
#: limits, ...) fail the same way every time
NUMERICAL_FAILURES = (-110, -111)
#: how long a planner failure's standstill may take to settle into the robot's idle mode: at most,
#: not a wait (a Panda's brakes take milliseconds). franky-sim's position hold settles a motion
#: cut off at 1 rad/s in 0.5 s alone, up to 1.1 s beside three busy processes and 1.6 s beside six
#: on two cores; at 1 s, CI failed the retry with the joints still at 0.078 rad/s (stop 51)
SETTLE_S = 3.0
#: joint speed, rad/s, below which the arm counts as still
STILL_DQ = 0.01


class PlannerFailed(Exception):
    """franky's trajectory generator failed on a motion, which libfranka has cancelled."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        tail = message.removeprefix(PLANNER_FAILURE)
        self.code = int(tail) if tail.lstrip("-").isdigit() else None


def is_planner_failure(err: BaseException) -> bool:
    """franky raises its trajectory generator's failure as a bare RuntimeError."""
    return type(err) is RuntimeError and str(err).startswith(PLANNER_FAILURE)


def force_reaction(axis: int, start: float, change: float) -> Any:
    """franky's condition for the external-force estimate along `axis` moving more than `change`
    from its value at the motion's start. Relative, as the wrist guard is: the estimate carries
    the held object's weight (the load the robot knows is the hand's), so an absolute limit would
    stop every descent with an object heavier than change / g."""
    measures = _franky().Measure
    measure = (measures.FORCE_X, measures.FORCE_Y, measures.FORCE_Z)[axis]
    return ((measure - start) > change) | ((measure - start) < -change)


class FrankyArm(Device):
    """Implements robot.base.Arm on a Panda (or franky-sim) at `config.host`."""

    def __init__(self, config: PandaConfig, gripper: GripperConfig, stack_height: float | None) -> None:
        """`stack_height`: flange to the hand through the wrist F/T sensor and its adapter plates
        (hardware.ft.stack_height); the tcp lies that much farther out than the hand alone puts it."""
        super().__init__()
        self.config = config
        self.name = f"Panda at {config.host}"
        self.stack_height = stack_height
        self.T_flange_tcp = FinRayGripper(gripper).T_flange_tcp()
        self.T_flange_tcp[2, 3] += stack_height or 0.0
        self.robot: Any = None
        self._stopped = threading.Event()  # set by stop() from any thread; the motion loop obeys

    # --- lifecycle -------------------------------------------------------------------------------
    def connect(self) -> None:
        franky, c = _franky(), self.config
        if c.host is None:
            raise DeviceError("Panda: hardware.panda.host is not set in the config")
        if self.stack_height is None:
            raise DeviceError(
                "Panda: hardware.ft.stack_height is not set in the config: measure the flange to the hand's "
                "mounting face through the F/T sensor and its adapter plates (m); every pose would be that far off"
            )
        realtime = franky.RealtimeConfig.Enforce if c.realtime else franky.RealtimeConfig.Ignore
        host = c.host
        self.robot = connect_within(c.connect_timeout, self.name, lambda: franky.Robot(host, realtime_config=realtime))
        try:
            self.robot.recover_from_errors()
            self.robot.relative_dynamics_factor = c.dynamics_factor
            self.robot.set_collision_behavior([c.collision_torque] * 7, [c.collision_force] * 6)
        except franky.Exception as err:
            self.robot = None
            raise DeviceError(f"{self.name} is unreachable: {err}") from None
        super().connect()

    def disconnect(self) -> None:
        self.robot = None
        super().disconnect()

    # --- frames ---------------------------------------------------------------------------------
    def _T_ee_tcp(self) -> np.ndarray:
        """The tcp in franky's configured end-effector frame (flange -> EE from the robot state)."""
        F_T_EE = np.asarray(self.robot.state.F_T_EE.matrix)
        return np.linalg.inv(F_T_EE) @ self.T_flange_tcp

    @requires_connection
    def tcp_pose(self) -> np.ndarray:
        with franky_errors(self.name):
            O_T_EE = np.asarray(self.robot.current_cartesian_state.pose.end_effector_pose.matrix)
            return O_T_EE @ self._T_ee_tcp()

    def reachable(self, T_base_tcp: np.ndarray) -> bool:
        """Inside the configured workspace box (the robot's own IK decides the rest)."""
        p = T_base_tcp[:3, 3]
        return bool(np.all(p >= self.config.workspace_lo) and np.all(p <= self.config.workspace_hi))

    def reaches(self, poses: Sequence[np.ndarray]) -> bool:
        """Every pose inside the workspace box, so every line between them too (the box is
        convex); libfranka's IK decides the rest when the motion runs."""
        return all(self.reachable(T) for T in poses)

    # --- motion ---------------------------------------------------------------------------------
    def _run(
        self,
        make_motion: Callable[[], Any],
        guard: Guard | None,
        goal: np.ndarray | None,
        touching: Callable[[], bool] | None = None,
    ) -> MotionResult:
        """Run the motion `make_motion()` builds, polling `guard`. `touching`: the robot's own force
        reaction has fired (move_linear's guarded lines). A motion franky's trajectory generator
        fails on numerically runs once more from the standstill libfranka leaves, unless a contact
        or an abort ended it or the robot is not idle and still."""
        if self._stopped.is_set():
            raise MotionStopped(f"{self.name}: stopped; motions are refused until clear_stop()")
        t0 = time.monotonic()
        try:
            stopped, aborted = self._follow(make_motion(), guard)
        except PlannerFailed as first:
            if self._stopped.is_set():
                raise MotionStopped(f"{self.name}: stopped by an abort") from None
            if (guard is not None and guard()) or (touching is not None and touching()):
                stopped, aborted = True, False  # in contact: what a guard stop is, not a motion to go on with
            else:
                self._retry_allowed(first, goal)
                if self._stopped.is_set():  # an abort while it settled
                    raise MotionStopped(f"{self.name}: stopped by an abort") from None
                try:
                    stopped, aborted = self._follow(make_motion(), guard)
                except PlannerFailed as again:
                    raise DeviceError(
                        f"{self.name}: franky's trajectory generator failed on this motion twice ({first}; then "
                        f"{again}); the arm stopped at {self._where(goal)}"
                    ) from None
        if aborted:
            raise MotionStopped(f"{self.name}: stopped by an abort")
        T = self.tcp_pose()
        reached = not stopped and (goal is None or float(np.linalg.norm(T[:3, 3] - goal[:3, 3])) < 0.002)
        if touching is not None and not reached:
            stopped = True  # the robot's own force reaction ended it short of the goal: a guard stop too
        return MotionResult(reached, stopped, T, time.monotonic() - t0)

    def _where(self, goal: np.ndarray | None) -> str:
        at = np.round(self.tcp_pose()[:3, 3], 3).tolist()
        return f"{at}" + (f" short of {np.round(goal[:3, 3], 3).tolist()}" if goal is not None else "")

    def _retry_allowed(self, failure: PlannerFailed, goal: np.ndarray | None) -> None:
        """DeviceError unless `failure` is numerical and the robot has settled idle and still
        within SETTLE_S: libfranka's cancel stops the motion generator, not the joints, and a
        motion the robot cut off may leave it in a reflex, where a new motion is refused."""
        franky = _franky()
        if failure.code not in NUMERICAL_FAILURES:
            raise DeviceError(
                f"{self.name}: franky's trajectory generator refused this motion ({failure}); the arm stopped "
                f"at {self._where(goal)}"
            )
        deadline = time.monotonic() + SETTLE_S
        while True:
            with franky_errors(self.name):
                state = self.robot.state
                mode, dq = state.robot_mode, float(np.max(np.abs(np.asarray(state.dq, dtype=float))))
            if (mode == franky.RobotMode.Idle and dq < STILL_DQ) or self._stopped.is_set():
                return  # (an abort is for the caller to raise)
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"{self.name}: franky's trajectory generator failed on this motion ({failure}) and the robot "
                    f"is in {getattr(mode, 'name', mode)} mode, joints at up to {dq:.3f} rad/s; the arm stopped at "
                    f"{self._where(goal)} (call recover() before the next motion)"
                )
            time.sleep(1.0 / self.config.guard_rate)

    def _follow(self, motion: Any, guard: Guard | None) -> tuple[bool, bool]:
        """Start `motion` and poll `guard` and the stop until it ends: (stopped, aborted)."""
        franky = _franky()

        def halt() -> None:  # a stop motion takes over from the running one (franky queues it seamlessly)
            joint = isinstance(motion, franky.JointMotion)
            try:
                self.robot.move(franky.JointStopMotion() if joint else franky.CartesianStopMotion())
            except RuntimeError as err:  # the stop's own plan failed and libfranka cancelled it: stopped too
                if not is_planner_failure(err):
                    raise

        try:
            self.robot.move(motion, asynchronous=True)
            # join with a timeout of one sensor period: the guard and the stop are checked between
            while not self.robot.join_motion(1.0 / self.config.guard_rate):
                aborted = self._stopped.is_set()
                if aborted or (guard is not None and guard()):
                    halt()
                    return True, aborted
        except franky.Exception as err:
            raise DeviceError(f"{self.name}: {err} (call recover() before the next motion)") from None
        except RuntimeError as err:
            if not is_planner_failure(err):
                with contextlib.suppress(franky.Exception):
                    halt()
                raise
            raise PlannerFailed(str(err)) from None  # libfranka cancelled the motion, nothing to stop
        except BaseException:
            # a guard that cannot read (a silent sensor), Ctrl-C: the motion runs on asynchronously
            # on the robot unless it is stopped here; nothing polls the stop once this loop is left.
            # A robot already in a reflex refuses the stop: the error that got here is the one to tell
            with contextlib.suppress(franky.Exception):
                halt()
            raise
        return False, False

    def _check(self, T_base_tcp: np.ndarray, speed: float) -> None:
        if not self.reachable(T_base_tcp):
            raise UnreachablePoseError(
                f"{self.name}: tcp position {np.round(T_base_tcp[:3, 3], 3).tolist()} is outside the workspace "
                f"{list(self.config.workspace_lo)}..{list(self.config.workspace_hi)}"
            )
        if speed > self.config.max_speed:
            raise UnreachablePoseError(f"{self.name}: {speed} m/s is above the configured {self.config.max_speed} m/s")

    @staticmethod
    def _stop_reaction(condition: Any, fired: threading.Event) -> Any:
        """A reaction that switches to a stop motion when `condition` holds, setting `fired`
        (franky calls back from its control loop with the state and two times)."""
        reaction = _franky().Reaction(condition, _franky().CartesianStopMotion())
        reaction.register_callback(lambda *_: fired.set())
        return reaction

    @requires_connection
    def move_linear(self, T_base_tcp: np.ndarray, speed: float, guard: Guard | None = None) -> MotionResult:
        franky = _franky()
        self._check(T_base_tcp, speed)
        T_ee = T_base_tcp @ np.linalg.inv(self._T_ee_tcp())
        # franky scales the robot's own translation limit, which depends on the libfranka it was
        # built for (3.0 m/s below 0.10, a Panda's; 1.7 m/s after): a fixed 1.7 ran a Panda 1.76x
        # as fast as commanded. A speed above dynamics_factor x that limit runs at it.
        with franky_errors(self.name):
            limit = float(self.robot.translation_velocity_limit.get())
        factor = min(speed / limit / self.config.dynamics_factor, 1.0)
        force_limit = getattr(guard, "force_limit", None)
        conditions: list[Any] = []
        # a reaction that fired has met something, whatever the force reads once the motion is
        # cancelled (an impact's spike falls back): a planner failure of its stop motion must not
        # run the line again into it
        fired = threading.Event()
        if force_limit is not None:
            # the fast guard: the robot's own external-force estimate switches to a stop motion in
            # its 1 kHz loop; the polled wrist reading is the slower, more precise one
            axes, threshold = force_limit
            with franky_errors(self.name):
                start = np.asarray(self.robot.state.O_F_ext_hat_K, dtype=float)
            # below the robot's own collision reflex: a heavy part's carry guard (the threshold plus
            # its inertia) times the margin could reach it, and the reflex faults the station
            # where the reaction would only have stopped the motion
            change = min(threshold * self.config.reaction_margin, REFLEX_SHARE * self.config.collision_force)
            conditions = [force_reaction(axis, float(start[axis]), change) for axis in axes]

            def touching() -> bool:  # a reaction fired, or what they test reads past its change now
                if fired.is_set():
                    return True
                with franky_errors(self.name):
                    now = np.asarray(self.robot.state.O_F_ext_hat_K, dtype=float)
                return bool(np.any(np.abs(now[list(axes)] - start[list(axes)]) > change))

        def line() -> Any:  # a fresh motion for each run (franky refuses to run one twice)
            motion = franky.CartesianMotion(
                franky.Affine(T_ee), franky.ReferenceType.Absolute, relative_dynamics_factor=factor
            )
            for condition in conditions:
                motion.add_reaction(self._stop_reaction(condition, fired))
            return motion

        return self._run(line, guard, T_base_tcp, touching if force_limit is not None else None)

    @requires_connection
    def move_to(
        self, T_base_tcp: np.ndarray, speed: float, guard: Guard | None = None, *, then: Sequence[np.ndarray] = ()
    ) -> MotionResult:
        """Free-space move at `speed` (a fraction of the joint limits, as for the simulator): franky
        runs it as a Cartesian motion and the robot solves the posture on its way (so `then`,
        the lines that follow, has nothing to choose here)."""
        linear = min(speed, 1.0) * self.config.max_speed
        return self.move_linear(T_base_tcp, linear, guard)

    @requires_connection
    def home(self, speed: float) -> MotionResult:
        franky = _franky()
        home = np.asarray(self.config.home)
        return self._run(lambda: franky.JointMotion(home, relative_dynamics_factor=min(speed, 1.0)), None, None)

    def stop(self) -> None:
        """Abort from any thread: the motion in progress hands over to a stop motion within one
        guard period, and later motions are refused until clear_stop()."""
        self._stopped.set()

    def clear_stop(self) -> None:
        self._stopped.clear()

    @requires_connection
    def recover(self) -> None:
        with franky_errors(self.name):
            self.robot.recover_from_errors()

    def joint_positions(self) -> np.ndarray:
        with franky_errors(self.name):
            return np.asarray(self.robot.current_joint_positions)


class FrankyGripper(Device):
    """Implements robot.base.Gripper on the Franka Hand through franky.Gripper."""

    def __init__(self, config: PandaConfig, gripper: GripperConfig) -> None:
        super().__init__()
        self.config, self.gripper_config = config, gripper
        self.name = f"Franka Hand at {config.host}"
        self.hand: Any = None

    def connect(self) -> None:
        franky = _franky()
        if self.config.host is None:
            raise DeviceError("Franka Hand: hardware.panda.host is not set in the config")
        host = self.config.host
        self.hand = connect_within(self.config.connect_timeout, self.name, lambda: franky.Gripper(host))
        super().connect()

    def disconnect(self) -> None:
        self.hand = None
        super().disconnect()

    @requires_connection
    def open(self, width: float) -> None:
        """DeviceError when the hand does not get there: a release that did not open must not
        be taken for one (the retract would lift the object back out)."""
        target = min(width, self.gripper_config.max_opening)
        with franky_errors(self.name):
            moved = self.hand.move(target, self.config.gripper_speed)
        if not moved:
            raise DeviceError(f"{self.name}: did not open to {target * 1000:.0f} mm (at {self.width() * 1000:.0f} mm)")

    @requires_connection
    def grasp(self, width: float, force: float) -> bool:
        with franky_errors(self.name):
            return bool(
                self.hand.grasp(
                    width, self.config.gripper_speed, force, epsilon_inner=GRASP_EPSILON, epsilon_outer=GRASP_EPSILON
                )
            )

    @requires_connection
    def is_holding(self) -> bool:
        with franky_errors(self.name):
            return bool(self.hand.is_grasped)

    @requires_connection
    def width(self) -> float:
        with franky_errors(self.name):
            return float(self.hand.width)
