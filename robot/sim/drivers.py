"""Simulated drivers: the Arm, Gripper and ForceTorqueSensor protocols on one SimWorld.

Cartesian-linear motion (the stand-in for the paper's Pilz LIN planner) is a line of tcp poses
at the sensor rate, each solved by IK on a kinematic copy of the robot (so reachability is
known before anything moves), then tracked by velocity-limited joint position control.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from robot.base import (
    GRASP_EPSILON,
    Device,
    Guard,
    MotionResult,
    MotionStopped,
    UnreachablePoseError,
    Wrench,
    requires_connection,
)
from robot.sim.world import HOME_Q, SimWorld, connect, matrix_to_pose, pose_to_matrix, rotation_angle

#: IK acceptance: position (m) and rotation (rad) residuals
IK_POSITION_TOL = 5e-4
IK_ROTATION_TOL = 5e-3
#: slerp rate limit for the tcp rotation during a linear move, rad/s
MAX_ROTATION_SPEED = 1.0
#: a free-space move whose tcp would dip more than this (m) below both ends goes linearly instead,
#: at this speed (m/s)
MAX_JOINT_MOVE_DIP = 0.02
LINEAR_FALLBACK_SPEED = 0.25
#: metres a via waypoint lies above the start or the goal of a joint move that would dip
VIA_RISE = 0.15
#: joint speed (fraction of the limits) of a change of IK branch before a straight line
REBRANCH_SPEED = 0.3
#: m/s at which move_to checks the straight lines that follow it (`then`): an IK point every 4 mm.
#: Lines that fail there are checked again at FINE_CHECK_SPEED (0.3 mm, as fine as the descent)
#: before the posture changes: the coarse steps can jump where a line's own steps do not
CHECK_SPEED = 0.25
FINE_CHECK_SPEED = 0.02
#: a joint move that would dip is lifted: Gauss-Newton steps per configuration, and metres aimed
#: above the floor so that they converge in a few
LIFT_ITERATIONS = 10
LIFT_MARGIN = 1e-3
#: random IK seeds tried after the structured ones fail
RANDOM_SEEDS = 12
#: how much a turn of the last joint (the wrist) counts against an IK solution, against the arm's joints
WRIST_WEIGHT = 0.1
#: largest joint change (rad) between two IK points of a linear move
MAX_JOINT_STEP = 0.2
#: IK is solved every this many sensor ticks; joint targets are interpolated in between
IK_STRIDE = 2
#: a line's joint targets ask no joint for more than this fraction of its velocity limit; where
#: they would (near the shoulder singularity, joint 2 at 0, joints 1 and 3 swing oppositely to
#: hold the tcp), the line slows down, its speed changing by at most LINE_SPEED_RAMP of the
#: planned speed per IK point. Untimed, joint 1 was asked for 3.2x its limit, lagged, then stopped
#: short of joint 3: the tcp lurched at 63 m/s^2 and the held duck tripped the force guard
LINE_JOINT_SPEED = 0.5
LINE_SPEED_RAMP = 0.05
#: settle: after the last waypoint, wait at most this long for the tcp to arrive
SETTLE_SECONDS = 1.0
#: bounded least-squares IK: metres a radian of rotation error counts as, the pull toward the
#: seed (m per rad), and the most residual evaluations
ROTATION_WEIGHT = 0.1
SEED_PULL = 1e-3
LSQ_EVALS = 400


def _strided(n: int) -> list[tuple[int, int]]:
    """The ticks of an n-tick path at which IK is solved (every IK_STRIDE-th, and the last), each
    with the ticks since the one before."""
    ends = [min(i, n - 1) + 1 for i in range(IK_STRIDE - 1, n + IK_STRIDE - 1, IK_STRIDE)]
    return [(end - 1, end - start) for start, end in itertools.pairwise([0, *ends])]


@dataclass(frozen=True)
class _CheckedLine:
    """A straight line move_to checked for the motions after it (`then`): its IK points. A line
    run later to the same goal that fails on its own steps (they differ with its speed, and near
    a joint limit the arm's null space drifts differently) follows these postures instead."""

    goal: np.ndarray  # (4, 4)
    points: np.ndarray  # (N, 3) tcp positions
    solutions: np.ndarray  # (N, 7)

    def serves(self, T_goal: np.ndarray) -> bool:
        return bool(np.abs(self.goal - T_goal).max() < 1e-6)  # the same pose, as the skills compute it

    def posture_near(self, position: np.ndarray) -> np.ndarray:
        return self.solutions[int(np.argmin(np.linalg.norm(self.points - position, axis=1)))]


class PandaKinematics:
    """IK/FK on a private, collision-free copy of the station's Panda."""

    def __init__(self, world: SimWorld) -> None:
        self.p = connect()
        self.robot = self.p.loadURDF(str(world.urdf), useFixedBase=True)
        self.joints = world.arm_joints
        self.tcp = world.tcp_link
        self.lower, self.upper = world.q_lower, world.q_upper
        #: every joint pybullet's Jacobian asks positions for (the fingers too)
        self.movable = [
            j
            for j in range(self.p.getNumJoints(self.robot))
            if self.p.getJointInfo(self.robot, j)[2] != self.p.JOINT_FIXED
        ]

    def fk(self, q: np.ndarray) -> np.ndarray:
        for j, v in zip(self.joints, q, strict=True):
            self.p.resetJointState(self.robot, j, float(v))
        s = self.p.getLinkState(self.robot, self.tcp, computeForwardKinematics=True)
        return pose_to_matrix(s[4], s[5])

    def ik(self, T: np.ndarray, seed: np.ndarray, *, bounded: bool = False) -> np.ndarray | None:
        """Joint angles reaching T (4, 4) near `seed`, or None. `bounded`: where pybullet's IK
        fails, try bounded least squares from the seed (a straight line's next point)."""
        pos, quat = matrix_to_pose(T)
        q = seed.copy()
        F = self.fk(q)
        if np.linalg.norm(F[:3, 3] - T[:3, 3]) < IK_POSITION_TOL / 4 and rotation_angle(F[:3, :3], T[:3, :3]) < 1e-4:
            return q
        for _ in range(4):
            sol = self.p.calculateInverseKinematics(
                self.robot,
                self.tcp,
                pos,
                quat,
                lowerLimits=list(self.lower),
                upperLimits=list(self.upper),
                jointRanges=list(self.upper - self.lower),
                restPoses=list(seed),
                maxNumIterations=50,
                residualThreshold=1e-5,
            )
            q = np.clip(np.asarray(sol[: len(self.joints)]), self.lower, self.upper)
            F = self.fk(q)
            dp = np.linalg.norm(F[:3, 3] - T[:3, 3])
            dr = rotation_angle(F[:3, :3], T[:3, :3])
            if dp < IK_POSITION_TOL and dr < IK_ROTATION_TOL:
                return q
        return self._bounded_ik(T, seed) if bounded else None

    def _bounded_ik(self, T: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """Bounded least squares from `seed` (scipy's trust-region reflective): pybullet's IK
        clips at the joint limits and stalls there, e.g. with the elbow folded near the base,
        where solutions within the limits exist. A small pull toward the seed keeps the arm from
        drifting along its null space, so a line stays continuous."""
        lo, hi = self.lower, self.upper

        def residual(q: np.ndarray) -> np.ndarray:
            F = self.fk(q)
            turn = Rotation.from_matrix(T[:3, :3].T @ F[:3, :3]).as_rotvec()
            return np.r_[F[:3, 3] - T[:3, 3], ROTATION_WEIGHT * turn, SEED_PULL * (q - seed)]

        x0 = np.clip(seed, lo + 1e-6, hi - 1e-6)
        fit = least_squares(residual, x0, bounds=(lo, hi), diff_step=1e-5, xtol=1e-10, ftol=1e-10, max_nfev=LSQ_EVALS)
        F = self.fk(fit.x)
        if (
            np.linalg.norm(F[:3, 3] - T[:3, 3]) < IK_POSITION_TOL
            and rotation_angle(F[:3, :3], T[:3, :3]) < IK_ROTATION_TOL
        ):
            return np.asarray(fit.x)
        return None

    def lifted(self, q: np.ndarray, z_min: float) -> np.ndarray | None:
        """q moved by the least joint change (Gauss-Newton on the tcp height's Jacobian row) until
        the tcp is at least z_min high, within the joint limits; None where that does not get there."""
        x = q.copy()
        for _ in range(LIFT_ITERATIONS):
            lack = z_min - self.fk(x)[2, 3]
            if lack <= 0:
                return x
            dofs = [s[0] for s in self.p.getJointStates(self.robot, self.movable)]
            linear, _ = self.p.calculateJacobian(
                self.robot, self.tcp, [0.0, 0.0, 0.0], dofs, [0.0] * len(dofs), [0.0] * len(dofs)
            )
            jz = np.asarray(linear)[2, : len(self.joints)]
            free = ~(((x <= self.lower) & (jz < 0)) | ((x >= self.upper) & (jz > 0)))  # not pushing into a limit
            jz = jz * free
            if jz @ jz < 1e-12:
                return None
            x = np.clip(x + jz * (lack + LIFT_MARGIN) / (jz @ jz), self.lower, self.upper)
        return None

    def wrist_turns(self, T: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
        """`q` with the last joint turned by the tcp's change of yaw to T, each way round that
        stays within its limits, the shorter turn first: the same arm branch, only the wrist
        moves (the hand points down, so joint 7 turns the yaw the other way)."""
        F = self.fk(q)
        d = float(np.angle(np.exp(1j * (np.arctan2(F[1, 0], F[0, 0]) - np.arctan2(T[1, 0], T[0, 0])))))
        out = []
        for turn in sorted((d, d - 2 * np.pi, d + 2 * np.pi), key=abs):
            seed = q.copy()
            seed[6] += turn
            if self.lower[6] <= seed[6] <= self.upper[6]:
                out.append(seed)
        return out

    def seeds(self, T: np.ndarray, current: np.ndarray) -> list[np.ndarray]:
        """IK seeds for T, most promising first: current, current with the wrist turned toward
        T's yaw, home turned toward the target (wrist turned), then random configurations (other
        elbow and wrist branches reach yaws the home branch cannot)."""
        home = HOME_Q.copy()
        home[0] = np.arctan2(T[1, 3], T[0, 3])
        seeds = [current, *self.wrist_turns(T, current)]
        seeds += [home + np.r_[np.zeros(6), d] for d in (0, -np.pi / 2, np.pi / 2, -np.pi / 4, np.pi / 4)]
        rng = np.random.default_rng(0)
        seeds += list(rng.uniform(self.lower, self.upper, (RANDOM_SEEDS, len(self.lower))))
        return [np.clip(q, self.lower, self.upper) for q in seeds]

    def ik_anywhere(self, T: np.ndarray, current: np.ndarray) -> np.ndarray | None:
        """A solution from several seeds (current, and current with the wrist turned toward T's
        yaw; home turned toward the target, wrist turned), the one nearest to `current`: nearest
        in the arm's joints first, since the wrist turns without moving the hand elsewhere, while
        a change of arm branch can swing the hand low."""

        def distance(q: np.ndarray) -> float:
            d = np.abs(q - current)
            return float(d[:6].max() + WRIST_WEIGHT * d[6])

        best: np.ndarray | None = None
        for seed in self.seeds(T, current):
            q = self.ik(T, seed)
            if q is None:
                continue
            if distance(q) < np.pi / 2:
                return q  # near the current configuration: no need to look further
            if best is None or distance(q) < distance(best):
                best = q
        return best

    def close(self) -> None:
        self.p.disconnect()


class SimArm(Device):
    name = "sim arm"

    def __init__(self, world: SimWorld) -> None:
        super().__init__()
        self.world = world
        self.kin: PandaKinematics | None = None
        self._q_cmd = world.arm_q()
        self._stopped = threading.Event()  # set by stop() from any thread; the motion loop obeys
        self._free_pose: np.ndarray | None = None  # where the last free-space move arrived
        self._checked: list[_CheckedLine] = []  # the lines the last move_to checked (`then`)

    def connect(self) -> None:
        self.kin = PandaKinematics(self.world)
        self._q_cmd = self.world.arm_q()
        super().connect()

    def disconnect(self) -> None:
        if self.kin is not None:
            self.kin.close()
            self.kin = None
        super().disconnect()

    @requires_connection
    def tcp_pose(self) -> np.ndarray:
        return self.world.tcp_pose()

    def _line(self, start: np.ndarray, goal: np.ndarray, speed: float) -> list[np.ndarray]:
        tick = self.world.steps_per_sample * self.world.dt
        dist = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        angle = rotation_angle(start[:3, :3], goal[:3, :3])
        n = max(int(np.ceil(max(dist / speed, angle / MAX_ROTATION_SPEED) / tick)), 1)
        s = np.linspace(0.0, 1.0, n + 1)[1:]
        u = s * s * (3 - 2 * s)  # smoothstep timing: zero speed at both ends, like a LIN trapezoid
        if angle > 1e-6:
            R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], goal[:3, :3]])))(u).as_matrix()
        else:
            R = np.repeat(goal[None, :3, :3], n, axis=0)
        poses = np.repeat(np.eye(4)[None], n, axis=0)
        poses[:, :3, :3] = R
        poses[:, :3, 3] = start[:3, 3] + u[:, None] * (goal[:3, 3] - start[:3, 3])
        return list(poses)

    @requires_connection
    def move_linear(self, T_base_tcp: np.ndarray, speed: float, guard: Guard | None = None) -> MotionResult:
        assert self.kin is not None
        if speed <= 0:
            raise ValueError(f"speed must be positive, got {speed}")
        world = self.world
        start_time = world.time
        here = world.tcp_pose()
        line = self._line(here, T_base_tcp, speed)
        # standing where a free-space move put it, the arm may still change branch here first
        free = self._free_pose is not None and np.linalg.norm(here[:3, 3] - self._free_pose[:3, 3]) < 2e-3
        try:
            path = self._line_path(line, self._q_cmd, T_base_tcp)
        except UnreachablePoseError:
            rebranched = self._rebranched_line(line, T_base_tcp) if free else None
            if rebranched is None:
                raise
            path = rebranched
        return self._track(path, T_base_tcp, guard, start_time)

    def _line_path(self, line: list[np.ndarray], q: np.ndarray, T_goal: np.ndarray) -> list[np.ndarray]:
        """Joint targets, one per tick, along `line` from configuration q, IK'd every IK_STRIDE
        ticks, slower than planned where a joint would exceed LINE_JOINT_SPEED of its limit;
        UnreachablePoseError where the line leaves the joint limits or would need a jump. A line
        the last move_to checked, failing on its own steps, is solved again near the checked
        postures."""
        try:
            solutions, ticks = self._line_solutions(line, q, T_goal)
        except UnreachablePoseError:
            checked = next((c for c in self._checked if c.serves(T_goal)), None)
            if checked is None:
                raise
            solutions, ticks = self._line_solutions(line, q, T_goal, checked)
        return self._timed(q, solutions, np.asarray(ticks))

    def _line_solutions(
        self, line: list[np.ndarray], q: np.ndarray, T_goal: np.ndarray, near: _CheckedLine | None = None
    ) -> tuple[list[np.ndarray], list[int]]:
        """IK points along `line` from q, each seeded by the one before (or by the checked
        posture `near` it), and the ticks between them."""
        assert self.kin is not None
        solutions: list[np.ndarray] = []
        ticks: list[int] = []  # the line's ticks from the previous IK point to this one
        for i, n in _strided(len(line)):
            T = line[i]
            if near is None:
                sol = self.kin.ik(T, q, bounded=True)
            else:  # the checked posture's branch, where it continues from this line's last point
                sol = self.kin.ik(T, near.posture_near(T[:3, 3]), bounded=True)
                sol = sol if sol is not None and np.abs(sol - q).max() < MAX_JOINT_STEP else None
            if sol is None:  # other seeds, but only a solution that keeps the motion continuous
                sol = self.kin.ik_anywhere(T, q)
                sol = sol if sol is not None and np.abs(sol - q).max() < MAX_JOINT_STEP else None
            if sol is None:
                raise UnreachablePoseError(
                    f"{self.name}: tcp position {np.round(T[:3, 3], 3).tolist()} on the line to "
                    f"{np.round(T_goal[:3, 3], 3).tolist()} has no IK solution within the joint limits"
                )
            solutions.append(sol)
            ticks.append(n)
            q = sol
        return solutions, ticks

    def _timed(self, q: np.ndarray, solutions: list[np.ndarray], ticks: np.ndarray) -> list[np.ndarray]:
        """Joint targets, one per tick, through `solutions` from q: the planned `ticks` between
        them (N,), stretched where a joint would run faster than LINE_JOINT_SPEED of its limit,
        the speed ramping into and out of each slow stretch."""
        tick = self.world.steps_per_sample * self.world.dt
        steps = np.abs(np.diff(np.stack([q, *solutions]), axis=0))  # (N, 7) rad
        needed = (steps / (LINE_JOINT_SPEED * self.world.q_velocity)).max(axis=1) / tick
        speed = np.minimum(1.0, ticks / np.maximum(needed, 1e-12))  # fraction of the planned speed
        for order in (slice(None), slice(None, None, -1)):  # forward, then backward: bounded ramps
            s = speed[order]
            for j in range(1, len(s)):
                s[j] = min(s[j], s[j - 1] + LINE_SPEED_RAMP)
        path: list[np.ndarray] = []
        for sol, n in zip(solutions, np.ceil(ticks / speed - 1e-9).astype(int), strict=True):
            path.extend(q + (sol - q) * (k + 1) / n for k in range(n))
            q = sol
        return path

    def _rebranched_line(self, line: list[np.ndarray], T_goal: np.ndarray) -> list[np.ndarray] | None:
        """The line from another IK branch: walked back from each solution at its end to the start,
        then joined by a joint move at the start (where the last free-space move arrived, so
        still in free space) that keeps the hand from dipping; None where no branch serves."""
        here = self.world.tcp_pose()
        for q in self._walked_back(line, T_goal, here):
            turn = self._joint_path(q, REBRANCH_SPEED)
            if self._dips(turn, here[2, 3] - MAX_JOINT_MOVE_DIP):
                continue
            try:
                return turn + self._line_path(line, q, T_goal)
            except UnreachablePoseError:
                continue
        return None

    def _walked_back(self, line: list[np.ndarray], T_end: np.ndarray, start: np.ndarray) -> Iterator[np.ndarray]:
        """Configurations at `start` from which `line` (the poses after start, ending at T_end) has
        continuous IK: one per IK solution at T_end, walked back every IK_STRIDE ticks, where no
        step jumps more than MAX_JOINT_STEP."""
        assert self.kin is not None
        back = [line[i] for i in range(len(line) - 1, -1, -IK_STRIDE)][1:] + [start]
        for seed in self.kin.seeds(T_end, self._q_cmd):
            q = self.kin.ik(T_end, seed)
            for T in back:
                if q is None:
                    break
                prev, q = q, self.kin.ik(T, q, bounded=True)
                q = q if q is not None and np.abs(q - prev).max() < MAX_JOINT_STEP else None
            if q is not None:
                yield q

    @requires_connection
    def move_to(
        self, T_base_tcp: np.ndarray, speed: float, guard: Guard | None = None, *, then: Sequence[np.ndarray] = ()
    ) -> MotionResult:
        assert self.kin is not None
        if not 0 < speed <= 1:
            raise ValueError(f"speed must be a fraction of the joint limits in (0, 1], got {speed}")
        world = self.world
        start_time = world.time
        goal = self.kin.ik_anywhere(T_base_tcp, self._q_cmd)
        if goal is None:
            raise UnreachablePoseError(
                f"{self.name}: tcp pose at {np.round(T_base_tcp[:3, 3], 3).tolist()} has no IK solution within the "
                "joint limits"
            )
        # a joint move between distant branches can swing the hand low: then go in a straight line,
        # and where the line has no IK (the wrist turning far), through the home configuration
        low = min(world.tcp_pose()[2, 3], T_base_tcp[2, 3]) - MAX_JOINT_MOVE_DIP
        path: list[np.ndarray] | None = None
        checked: list[_CheckedLine] | None = None
        if then:
            checked = self._lines_from(goal, T_base_tcp, then)
            if checked is None:
                # e.g. near the base the elbow folds to its limit part-way down a descent that another
                # posture makes: take that posture up here, in free space, rather than fail down there
                served = self._serving_path(T_base_tcp, then, speed, low)
                if served is not None:
                    path, checked = served
        self._checked = checked or []
        result: MotionResult | None = None
        if path is None:
            path = self._joint_path(goal, speed)
            if self._dips(path, low):
                try:
                    result = self.move_linear(T_base_tcp, LINEAR_FALLBACK_SPEED, guard)
                except UnreachablePoseError:
                    via = self._via_home(T_base_tcp, speed, low)
                    if via is None:
                        raise
                    path = via
        if result is None:
            result = self._track(path, T_base_tcp, guard, start_time)
        self._free_pose = T_base_tcp if result.reached else None
        return result

    def _lines_from(
        self, q: np.ndarray, T_base_tcp: np.ndarray, then: Sequence[np.ndarray]
    ) -> list[_CheckedLine] | None:
        """The straight lines from T_base_tcp through `then` from posture q, tracked as move_linear
        tracks them, checked at CHECK_SPEED and, where they fail there, at FINE_CHECK_SPEED; None
        where they leave the joint limits."""
        return self._checked_lines(q, T_base_tcp, then) or self._checked_lines(q, T_base_tcp, then, fine=True)

    def _checked_lines(
        self, q: np.ndarray, T_base_tcp: np.ndarray, then: Sequence[np.ndarray], fine: bool = False
    ) -> list[_CheckedLine] | None:
        """The lines from T_base_tcp through `then` from posture q, with their IK points; None
        where one leaves the joint limits."""
        poses = [T_base_tcp, *then]
        speed = FINE_CHECK_SPEED if fine else CHECK_SPEED
        out = []
        for a, b in itertools.pairwise(poses):
            line = self._line(a, b, speed)
            try:
                solutions, _ = self._line_solutions(line, q, b)
            except UnreachablePoseError:
                return None
            points = np.array([line[i][:3, 3] for i, _ in _strided(len(line))])
            out.append(_CheckedLine(b, points, np.array(solutions)))
            q = solutions[-1]
        return out

    def _serving_path(
        self, T_base_tcp: np.ndarray, then: Sequence[np.ndarray], speed: float, low: float
    ) -> tuple[list[np.ndarray], list[_CheckedLine]] | None:
        """Joint targets to a posture at T_base_tcp from which the lines through `then` continue
        (and those lines): found by walking the lines back from each IK solution at their end,
        reached by a joint move lifted where it would dip below `low`; None where no posture serves."""
        for q, checked in self._serving_postures(T_base_tcp, then):
            path = self._joint_path(q, speed)
            if not self._dips(path, low):
                return path, checked
            lifted = self._lifted(path, low)
            if lifted is not None:
                return lifted, checked
        return None

    def _serving_postures(
        self, T_base_tcp: np.ndarray, then: Sequence[np.ndarray]
    ) -> Iterator[tuple[np.ndarray, list[_CheckedLine]]]:
        """Postures at T_base_tcp from which the lines through `then` stay within the joint limits
        (with the lines checked from each), found by walking the lines back from each IK solution
        at their end."""
        poses = [T_base_tcp, *then]
        whole = [T for a, b in itertools.pairwise(poses) for T in self._line(a, b, CHECK_SPEED)]
        for q in self._walked_back(whole, poses[-1], T_base_tcp):
            checked = self._checked_lines(q, T_base_tcp, then, fine=True)
            if checked is not None:
                yield q, checked

    def _lifted(self, path: list[np.ndarray], low: float) -> list[np.ndarray] | None:
        """`path` with each configuration whose hand would dip below `low` moved to the nearest
        one that keeps it at `low` + MAX_JOINT_MOVE_DIP / 2, timed within LINE_JOINT_SPEED of the
        limits; None where a configuration cannot be lifted or the lifted path jumps."""
        assert self.kin is not None
        floor = low + MAX_JOINT_MOVE_DIP / 2
        solutions: list[np.ndarray] = []
        ticks: list[int] = []
        prev = self._q_cmd
        for i, n in _strided(len(path)):
            q = path[i]
            if self.kin.fk(q)[2, 3] < floor:
                up = self.kin.lifted(q, floor)
                if up is None or np.abs(up - prev).max() > MAX_JOINT_STEP:
                    return None
                q = up
            solutions.append(q)
            ticks.append(n)
            prev = q
        out = self._timed(self._q_cmd, solutions, np.asarray(ticks))
        return None if self._dips(out, low) else out

    def _dips(self, path: list[np.ndarray], low: float) -> bool:
        assert self.kin is not None
        return any(self.kin.fk(q)[2, 3] < low for q in path[:: max(len(path) // 20, 1)])

    def _via_home(self, T_base_tcp: np.ndarray, speed: float, low: float) -> list[np.ndarray] | None:
        """Joint targets through a waypoint (HOME_Q, or the start or the goal raised by
        VIA_RISE) and on to the pose, or None where every such path dips below `low`."""
        assert self.kin is not None
        here = self.kin.fk(self._q_cmd)
        waypoints = [HOME_Q]
        for T in (here, T_base_tcp):
            up = T.copy()
            up[2, 3] += VIA_RISE
            q = self.kin.ik_anywhere(up, self._q_cmd)
            if q is not None:
                waypoints.append(q)
        for via in waypoints:
            goal = self.kin.ik_anywhere(T_base_tcp, via)
            if goal is None:
                continue
            path = self._joint_path(via, speed) + self._joint_path(goal, speed, q0=via)
            if not self._dips(path, low):
                return path
        return None

    def _track(
        self, path: list[np.ndarray], T_base_tcp: np.ndarray, guard: Guard | None, start_time: float
    ) -> MotionResult:
        """Follow joint targets one sensor tick each, polling the guard and the stop; then settle
        on the goal."""
        world = self.world
        self._refuse_if_stopped()
        self._free_pose = None  # the arm moves: only move_to says it arrived in free space
        for q in path:
            self._q_cmd = q
            world.hold_arm(q)
            world.step(world.steps_per_sample)
            if self._stopped.is_set():
                self._hold()
                raise MotionStopped(f"{self.name}: stopped by an abort")
            if guard is not None and guard():
                self._hold()
                return MotionResult(False, True, world.tcp_pose(), world.time - start_time)
        for _ in range(int(SETTLE_SECONDS / (world.steps_per_sample * world.dt))):
            T = world.tcp_pose()
            if np.linalg.norm(T[:3, 3] - T_base_tcp[:3, 3]) < 5e-4:
                break
            world.step(world.steps_per_sample)
            if guard is not None and guard():
                self._hold()
                return MotionResult(False, True, world.tcp_pose(), world.time - start_time)
        T = world.tcp_pose()
        reached = bool(np.linalg.norm(T[:3, 3] - T_base_tcp[:3, 3]) < 2e-3)
        return MotionResult(reached, False, T, world.time - start_time)

    @requires_connection
    def home(self, speed: float) -> MotionResult:
        assert self.kin is not None
        return self._track(self._joint_path(HOME_Q, speed), self.kin.fk(HOME_Q), None, self.world.time)

    def _joint_path(self, goal: np.ndarray, speed: float, q0: np.ndarray | None = None) -> list[np.ndarray]:
        """Joint targets, one per sensor tick, from q0 (default: the commanded configuration) to
        `goal` with smoothstep timing; the slowest joint runs at about `speed` of its velocity limit."""
        world = self.world
        q0 = self._q_cmd if q0 is None else q0
        tick = world.steps_per_sample * world.dt
        n = max(int(np.ceil(float(np.max(np.abs(goal - q0) / (world.q_velocity * speed))) * 1.5 / tick)), 1)
        return [q0 + (goal - q0) * (u * u * (3 - 2 * u)) for u in np.linspace(0.0, 1.0, n + 1)[1:]]

    @requires_connection
    def reachable(self, T_base_tcp: np.ndarray) -> bool:
        assert self.kin is not None
        return self.kin.ik_anywhere(T_base_tcp, self._q_cmd) is not None

    @requires_connection
    def reaches(self, poses: Sequence[np.ndarray]) -> bool:
        # as move_to chooses: the nearest posture, else one found by walking the lines back
        assert self.kin is not None
        first, then = poses[0], list(poses[1:])
        q = self.kin.ik_anywhere(first, self._q_cmd)
        if q is None:
            return False
        if not then or self._lines_from(q, first, then) is not None:
            return True
        return next(self._serving_postures(first, then), None) is not None

    @requires_connection
    def _hold(self) -> None:
        """Hold the measured configuration (the joint targets jump to where the arm is)."""
        self._q_cmd = self.world.arm_q()
        self.world.hold_arm(self._q_cmd)
        self.world.step(self.world.steps_per_sample)

    def _refuse_if_stopped(self) -> None:
        if self._stopped.is_set():
            raise MotionStopped(f"{self.name}: stopped; motions are refused until clear_stop()")

    def stop(self) -> None:
        """Abort from any thread: a motion in progress holds where it is within one sensor tick
        (the simulator is only stepped by the thread that moves the arm)."""
        self._stopped.set()

    def clear_stop(self) -> None:
        self._stopped.clear()


class SimGripper(Device):
    name = "sim gripper"

    #: jaw widths (m) below which nothing is between the fingers
    EMPTY_WIDTH = 0.002

    def __init__(self, world: SimWorld) -> None:
        super().__init__()
        self.world = world
        self._target = world.config.gripper.max_opening
        self._holds: list[int] = []  # grasp constraints, one per held body
        self._held: list[int] = []  # the bodies they hold
        self._grasp_width: float | None = None  # what the last grasp closed towards

    def _settle(self, max_seconds: float = 1.5) -> None:
        world = self.world
        still = 0
        prev = world.finger_q()
        for _ in range(int(max_seconds / (world.dt * 4))):
            world.step(4)
            q = world.finger_q()
            still = still + 1 if np.abs(q - prev).max() < 2e-5 else 0
            prev = q
            if still >= 5:
                break

    @requires_connection
    def open(self, width: float) -> None:
        cfg = self.world.config.gripper
        if not 0 <= width <= cfg.max_opening + 1e-9:
            raise ValueError(f"{self.name}: width {width * 1000:.1f} mm outside 0-{cfg.max_opening * 1000:.0f} mm")
        self._target = width
        for cid in self._holds:
            self.world.detach(cid)
        self._holds = []
        self.world.hold_fingers(width, cfg.grasp_force)
        self._settle()
        if self._held:  # the hold is over: anchors back on, so a part at rest does not creep
            self.world.anchor_friction(self._held, True)
            self._held = []

    @requires_connection
    def grasp(self, width: float, force: float) -> bool:
        # squeeze past the nominal width so the force limit, not the position target, holds it
        self._target, self._grasp_width = 0.0, width
        self.world.hold_fingers(0.0, force)
        self._settle()
        # what both pads squeeze is held as the pads' friction allows; a miss holds nothing
        friction = self.world.config.sim.finger_friction
        for body in self.world.squeezed_bodies():
            mu = friction * self.world.p.getDynamicsInfo(body, -1)[1]
            self._holds.append(self.world.attach(body, max_force=2 * force * mu))
            self._held.append(body)
        # The constraint holds the part, so its pad contacts need no friction anchors. Bullet keeps
        # an anchored point while its friction stays in the cone (the whole carry, under the rigid
        # hold) with its normal frozen in the world: an L carried through a 174 deg turn (oracle
        # seed 5) had its pad normals pointing out of the jaws, opening read as growing
        # penetration, the pads pressed it with 24 N each and the retract lifted it 154 mm.
        if self._held:
            self.world.anchor_friction(self._held, False)
        holding = self.is_holding()
        if not holding:  # the Panda hand's grasp failed: it says so until the next grasp, wherever the jaws go
            self._grasp_width = None
        return holding

    @requires_connection
    def width(self) -> float:
        return float(self.world.finger_q().sum())

    @requires_connection
    def is_holding(self) -> bool:
        if self._target != 0.0 or self._grasp_width is None:
            return False
        # as the Panda hand judges it: jaws stopped within GRASP_EPSILON of the grasp's width (a
        # finger on the table held a lying capsule's jaws at 68 mm with nothing between them)
        width = self.width()
        return width > self.EMPTY_WIDTH and abs(width - self._grasp_width) <= GRASP_EPSILON


class SimForceTorqueSensor(Device):
    name = "sim wrist F/T"

    def __init__(self, world: SimWorld) -> None:
        super().__init__()
        self.world = world
        self.rate = world.config.sim.ft_rate
        self._bias = Wrench(np.zeros(3), np.zeros(3), 0.0)

    def _latest(self) -> Wrench:
        if not self.world.ft_samples:
            self.world.step(self.world.steps_per_sample)
        return self.world.ft_samples[-1]

    @requires_connection
    def read(self) -> Wrench:
        return self._latest() - self._bias

    @requires_connection
    def samples(self, count: int) -> list[Wrench]:
        self.world.step(self.world.steps_per_sample * count)
        return [s - self._bias for s in list(self.world.ft_samples)[-count:]]

    @requires_connection
    def bias(self) -> None:
        self._bias = Wrench.mean(list(self.world.ft_samples)[-10:]) if self.world.ft_samples else self._latest()
