"""Execution skills, written once against the driver protocols (paper Sec. Closed-Loop Execution).

pick -> move_above -> guarded_descent -> release -> retract -> consolidation_push. Poses are
T_base_tcp (4, 4), metres; the station's T_base_ws maps the workspace into base. Nothing here
knows whether the devices are simulated or real.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core.catalog import CatalogObject
from core.config import DensepackConfig
from core.geometry import transform_points
from core.gripper import FinRayGripper
from core.push import PushOutcome, corridor_region, skip_reason, slide_distance
from core.scene import ContainerState, PlanningBody
from robot.base import Arm, ForceTorqueSensor, Gripper, Guard, MotionResult, UnreachablePoseError, Wrench

#: rotation of the symmetric parallel-jaw gripper about its approach axis that swaps the fingers
FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])
#: tcp orientation (base) for a vertical push: tcp z down, tcp x (the finger's flat edge) along the push
PUSH_ROTATION = {
    0: np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]),
    1: np.array([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]]),
}


@dataclass
class Station:
    """The devices the skills drive, and where the workspace is."""

    arm: Arm
    gripper: Gripper
    ft: ForceTorqueSensor
    T_base_ws: np.ndarray  # (4, 4)
    config: DensepackConfig

    def ws_to_base(self, T_ws: np.ndarray) -> np.ndarray:
        return self.T_base_ws @ T_ws

    @property
    def transport_z(self) -> float:
        """Base z of the fingertips' travel height."""
        return float(self.T_base_ws[2, 3] + self.config.execution.transport_height)


@dataclass(frozen=True)
class PickResult:
    holding: bool
    T_base_tcp: np.ndarray  # the grasp pose used


@dataclass(frozen=True)
class DescentResult:
    contact: bool  # the force guard stopped the descent
    contact_z: float  # base z of the tcp where it stopped, metres
    planned_z: float  # base z of the planned tcp pose
    duration: float

    @property
    def above_plan(self) -> float:
        """How far above the planned height the descent stopped, metres (negative: below)."""
        return self.contact_z - self.planned_z


def yaw(T: np.ndarray) -> float:
    """Heading of the tcp x axis in the base xy plane, radians."""
    return float(np.arctan2(T[1, 0], T[0, 0]))


def yaw_offset(T: np.ndarray, neutral_yaw: float) -> float:
    """|tcp yaw - neutral| wrapped to [0, pi]."""
    return abs(float(np.angle(np.exp(1j * (yaw(T) - neutral_yaw)))))


def choose_flip(
    T_obj_tcp: np.ndarray,
    poses_base_obj: list[np.ndarray],
    neutral_yaw: float,
    reachable: Callable[[np.ndarray], bool] | None = None,
    lines: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray:
    """The grasp or its finger-swapped twin: the one the arm reaches at every listed object pose
    (pick and place) and, where `lines` is given, whose straight stretches it makes (lines(G)),
    then the one keeping the wrist nearer its neutral yaw. The hand is symmetric, the wrist joint
    is not."""
    return _flip(T_obj_tcp, poses_base_obj, neutral_yaw, reachable, lines)[0]


def _flip(
    T_obj_tcp: np.ndarray,
    poses_base_obj: list[np.ndarray],
    neutral_yaw: float,
    reachable: Callable[[np.ndarray], bool] | None,
    lines: Callable[[np.ndarray], bool] | None,
) -> tuple[np.ndarray, bool]:
    """choose_flip's choice, and whether the arm reaches it. The lines (the costly check) are
    asked of the twin the poses prefer first, and of the other only where that one fails them."""

    def cost(G: np.ndarray) -> tuple[bool, float]:
        tcp = [T @ G for T in poses_base_obj]
        off_pose = reachable is not None and not all(reachable(T) for T in tcp)
        return off_pose, max(yaw_offset(T, neutral_yaw) for T in tcp)

    twins = (T_obj_tcp, T_obj_tcp @ FLIP)
    costs = [cost(G) for G in twins]
    order = (1, 0) if costs[1] < costs[0] else (0, 1)
    for i in order:
        if not costs[i][0] and (lines is None or lines(twins[i])):
            return twins[i], True
    return twins[order[0]], False


def choose_grasp(
    station: Station,
    T_obj_tcp: np.ndarray,
    T_base_seen: np.ndarray,
    T_base_goal: np.ndarray,
    reachable: Callable[[np.ndarray], bool] | None,
    hang: float | None = None,
) -> np.ndarray:
    """choose_flip over every object pose the placement passes through: at the pick, lifted, at
    travel height above the pick (where the pick's approach starts, which the pick's own pose does
    not show: the pose there can lack IK while the pick has it), above the goal and at the goal;
    with `hang` (see move_above), also over the approach's and the descent's lines
    (`placement_lines`, Arm.reaches)."""
    return _grasp(station, T_obj_tcp, T_base_seen, T_base_goal, reachable, hang)[0]


class PlacementCheck:
    """The station's reach check of one object's plans (core.planner.Accept), made once per plan
    from what perception saw: whether the arm makes every pose and line of the placement at a
    planned object pose (workspace frame), with the grasp twin choose_grasp takes. The twin of the
    pose it last took is kept, so the pick goes with it without asking the arm again."""

    def __init__(self, station: Station, T_obj_tcp: np.ndarray, T_base_seen: np.ndarray, cloud: np.ndarray) -> None:
        self.station, self.T_obj_tcp, self.T_base_seen = station, T_obj_tcp, T_base_seen
        self.hang = hang_of(T_obj_tcp, cloud)
        self._taken: tuple[np.ndarray, np.ndarray] | None = None  # (T_ws_obj, its grasp)

    def __call__(self, T_ws_obj: np.ndarray) -> bool:
        T_goal = self.station.ws_to_base(T_ws_obj)
        G, ok = _grasp(self.station, self.T_obj_tcp, self.T_base_seen, T_goal, self.station.arm.reachable, self.hang)
        if ok:
            self._taken = (T_ws_obj.copy(), G)
        return ok

    def grasp(self, T_ws_obj: np.ndarray) -> np.ndarray:
        """The grasp (T_obj_tcp) the pick of a plan at T_ws_obj takes."""
        if self._taken is not None and np.array_equal(self._taken[0], T_ws_obj):
            return self._taken[1]
        T_goal = self.station.ws_to_base(T_ws_obj)
        return choose_grasp(
            self.station, self.T_obj_tcp, self.T_base_seen, T_goal, self.station.arm.reachable, self.hang
        )

    def why(self, T_ws_obj: np.ndarray) -> str:
        return why_unreachable(
            self.station, self.T_obj_tcp, self.T_base_seen, self.station.ws_to_base(T_ws_obj), self.hang
        )


def why_unreachable(
    station: Station, T_obj_tcp: np.ndarray, T_base_seen: np.ndarray, T_base_goal: np.ndarray, hang: float
) -> str:
    """For the record of a refused placement: the first pose or line of it, with the grasp
    choose_grasp takes, that the arm cannot make."""
    arm = station.arm
    G = choose_grasp(station, T_obj_tcp, T_base_seen, T_base_goal, arm.reachable, hang)
    for where, T in _object_poses(station, T_obj_tcp, T_base_seen, T_base_goal).items():
        if not arm.reachable(T @ G):  # the poses choose_grasp weighs, then the lines' own
            at = np.round((T @ G)[:3, 3], 3).tolist()
            return f"the tcp pose {where} ({at}) has no IK solution within the joint limits"
    approach, descent = placement_lines(station, T_base_seen @ G, T_base_goal @ G, hang)
    for name, line in (("pick", approach), ("descent", descent)):
        for T in line:
            if not arm.reachable(T):
                at = np.round(T[:3, 3], 3).tolist()
                return f"the {name}'s tcp pose at {at} has no IK solution within the joint limits"
    for name, line in (("pick", approach), ("descent", descent)):
        if not arm.reaches(line):
            ends = " to ".join(str(np.round(T[:3, 3], 3).tolist()) for T in (line[0], line[-1]))
            return f"the {name}'s straight line from {ends} has no IK solution within the joint limits in any posture"
    return "the other grasp twin is reachable"  # not reached: choose_grasp prefers a reachable twin


def _grasp(
    station: Station,
    T_obj_tcp: np.ndarray,
    T_base_seen: np.ndarray,
    T_base_goal: np.ndarray,
    reachable: Callable[[np.ndarray], bool] | None,
    hang: float | None,
) -> tuple[np.ndarray, bool]:
    ex = station.config.execution
    poses = list(_object_poses(station, T_obj_tcp, T_base_seen, T_base_goal).values())

    def lines(G: np.ndarray) -> bool:
        assert hang is not None
        stretches = placement_lines(station, T_base_seen @ G, T_base_goal @ G, hang)
        return all(station.arm.reaches(line) for line in stretches)

    return _flip(T_obj_tcp, poses, ex.neutral_yaw, reachable, None if hang is None else lines)


def _object_poses(
    station: Station, T_obj_tcp: np.ndarray, T_base_seen: np.ndarray, T_base_goal: np.ndarray
) -> dict[str, np.ndarray]:
    """The object poses (base) a placement passes through that choose_grasp weighs, by name."""
    ex = station.config.execution
    lifted, above_pick, above_goal = (T.copy() for T in (T_base_seen, T_base_seen, T_base_goal))
    lifted[2, 3] += ex.lift_height
    # both twins put the tcp at the same point (the flip turns about the tcp axis)
    above_pick[2, 3] += max(station.transport_z - (T_base_seen @ T_obj_tcp)[2, 3], 0.0)
    above_goal[2, 3] = station.transport_z + ex.approach_offset
    return {
        "at the pick": T_base_seen,
        "at the goal": T_base_goal,
        "lifted": lifted,
        "above the goal": above_goal,
        "above the pick": above_pick,
    }


def approach_line(station: Station, T_base_tcp: np.ndarray) -> tuple[np.ndarray, ...]:
    """The pick's tcp poses: where its free-space move arrives, at transport height, then the
    pre-grasp stand-off and the grasp, reached in straight lines."""
    ex = station.config.execution
    pre = shifted(T_base_tcp, along_tcp_z=-ex.approach_offset)
    return at_height(pre, max(station.transport_z, pre[2, 3]), pre[:3, :3]), pre, T_base_tcp


def descent_line(station: Station, T_base_tcp_goal: np.ndarray, hang: float) -> tuple[np.ndarray, ...]:
    """The placement's tcp poses above the goal: where the carry's free-space move arrives, the
    pre-descent stand-off and the lowest point of the guarded descent, in straight lines."""
    ex = station.config.execution
    travel = station.transport_z + hang
    above = at_height(T_base_tcp_goal, max(travel, T_base_tcp_goal[2, 3] + ex.approach_offset))
    return above, shifted(T_base_tcp_goal, dz=ex.approach_offset), descent_end(station, T_base_tcp_goal)


def placement_lines(
    station: Station, T_base_tcp_pick: np.ndarray, T_base_tcp_goal: np.ndarray, hang: float
) -> tuple[tuple[np.ndarray, ...], ...]:
    return approach_line(station, T_base_tcp_pick), descent_line(station, T_base_tcp_goal, hang)


def hang_of(T_obj_tcp: np.ndarray, cloud: np.ndarray) -> float:
    """How far (m) the held object reaches from the tcp: the same for both twins of the grasp."""
    return float(np.linalg.norm(transform_points(np.linalg.inv(T_obj_tcp), cloud), axis=1).max())


def shifted(T: np.ndarray, dz: float = 0.0, along_tcp_z: float = 0.0) -> np.ndarray:
    """T moved by dz along base z and by `along_tcp_z` along its own approach axis."""
    out = T.copy()
    out[:3, 3] += np.array([0.0, 0.0, dz]) + T[:3, 2] * along_tcp_z
    return out


def at_height(T: np.ndarray, z: float, R: np.ndarray | None = None) -> np.ndarray:
    out = T.copy()
    out[2, 3] = z
    if R is not None:
        out[:3, :3] = R
    return out


def baseline(ft: ForceTorqueSensor, count: int) -> Wrench:
    """Mean wrench over the next `count` samples, taken while the arm stands still."""
    return Wrench.mean(ft.samples(count))


def force_guard(ft: ForceTorqueSensor, reference: Wrench, threshold: float, axes: tuple[int, ...]) -> Guard:
    """True once the force change from `reference` along `axes` exceeds `threshold` N."""
    idx = list(axes)

    def tripped() -> bool:
        return bool(np.linalg.norm((ft.read().force - reference.force)[idx]) > threshold)

    tripped.force_limit = (axes, threshold)  # type: ignore[attr-defined]  # drivers with a force reaction use it
    return tripped


def pick(station: Station, T_base_tcp: np.ndarray, width: float) -> PickResult:
    """Pre-grasp above, approach along the tcp axis, grasp, lift; report whether it holds."""
    ex, grip = station.config.execution, station.config.gripper
    arm = station.arm
    start, pre, _ = approach_line(station, T_base_tcp)
    arm.move_linear(at_height(arm.tcp_pose(), max(station.transport_z, arm.tcp_pose()[2, 3])), ex.transport_speed)
    station.gripper.open(min(grip.max_opening, width + 0.03))
    arm.move_to(start, ex.joint_speed, then=(pre, T_base_tcp))
    arm.move_linear(pre, ex.approach_speed)
    arm.move_linear(T_base_tcp, ex.approach_speed)
    station.gripper.grasp(width, grip.grasp_force)
    arm.move_linear(shifted(T_base_tcp, dz=ex.lift_height), ex.approach_speed)
    return PickResult(station.gripper.is_holding(), T_base_tcp)


def carry_threshold(station: Station, payload: float) -> float:
    """N: the force change that stops a carry of `payload` kg, the collision threshold plus what
    the part's own inertia reads at the carry's peak acceleration."""
    ex = station.config.execution
    return ex.collision_force_threshold + payload * ex.carry_acceleration


def move_above(station: Station, T_base_tcp_goal: np.ndarray, hang: float, payload: float = 0.0) -> MotionResult:
    """Carry the held object to the pre-descent pose above the goal, at the goal's rotation.

    hang: how far (m) the held object may reach from the tcp, so travel clears everything.
    payload: its mass (kg). A force change beyond `carry_threshold` stops the motion (unexpected
    contact)."""
    ex = station.config.execution
    arm = station.arm
    travel = station.transport_z + hang
    reference = baseline(station.ft, ex.baseline_samples)
    guard = force_guard(station.ft, reference, carry_threshold(station, payload), (0, 1, 2))
    here = arm.tcp_pose()
    # the approach, then the guarded descent: move_to arrives in a posture that reaches both
    above, *down = descent_line(station, T_base_tcp_goal, hang)
    result = arm.move_linear(at_height(here, max(travel, here[2, 3])), ex.transport_speed, guard)
    if not result.stopped_by_guard:
        result = arm.move_to(above, ex.joint_speed, guard, then=down)
    if not result.stopped_by_guard:
        result = arm.move_linear(down[0], ex.approach_speed, guard)
    return result


def descent_end(station: Station, T_base_tcp_goal: np.ndarray) -> np.ndarray:
    """Where the guarded descent to T_base_tcp_goal ends at the latest: `descent_overshoot` below it."""
    return shifted(T_base_tcp_goal, dz=-station.config.execution.descent_overshoot)


#: a record's note when the descent's force guard never tripped
NO_CONTACT = (
    "the descent met nothing: its force guard never tripped as far down as the arm could go, and the part "
    "was let go there (is the wrist sensor reading?)"
)


def floor_gap(obj: CatalogObject, T_ws_obj: np.ndarray) -> float:
    """m: how high the object's lowest point stands over the container floor at T_ws_obj."""
    return max(float(transform_points(T_ws_obj, obj.mesh.vertices)[:, 2].min()), 0.0)


def guarded_descent(station: Station, T_base_tcp_goal: np.ndarray, over_floor: float = 0.0) -> DescentResult:
    """Descend along base -z at fixed rotation until the z force changes by the threshold: the
    paper's descent "stops on first contact".

    The baseline is averaged at the start pose, so the held object's weight cancels. The descent
    runs `descent_overshoot` below the planned pose; where it met nothing there, a second line goes
    on down to that far below where the held object's lowest point would meet the container floor
    (`over_floor`: how high it is over the floor at the plan, m, as `floor_gap` gives it), where
    the arm makes that line. A part planned over something that is not under it (a 5 mm heightmap
    cell holds a neighbour's edge) met nothing within the overshoot and was let go in the air,
    recorded as placed: the YCB potted-meat can, in every seed of `bench sim --sequence ycb`."""
    ex = station.config.execution
    reference = baseline(station.ft, ex.baseline_samples)
    guard = force_guard(station.ft, reference, ex.descent_force_threshold, (2,))
    result = station.arm.move_linear(descent_end(station, T_base_tcp_goal), ex.descent_speed, guard)
    duration = result.duration
    if not result.stopped_by_guard and over_floor > 0:
        # on from where it stopped, a line of its own: the first one's motion (its speed at each
        # height) is the same whether or not this one follows, and this one starts from rest
        deeper = shifted(T_base_tcp_goal, dz=-(over_floor + ex.descent_overshoot))
        try:
            result = station.arm.move_linear(deeper, ex.descent_speed, guard)
            duration += result.duration
        except UnreachablePoseError:  # refused before moving: it stays where the first line ended
            pass
    return DescentResult(
        result.stopped_by_guard, float(result.T_base_tcp[2, 3]), float(T_base_tcp_goal[2, 3]), duration
    )


def release(station: Station, width: float) -> None:
    """Open just enough to let go: a wide opening would sweep the fingers into neighbours (the
    planner kept room for this much over the grasp width). The opening counts from where the
    jaws stand if that is wider than the grasp's width (a part thicker than its model)."""
    hand = FinRayGripper(station.config.gripper)
    held = max(width, station.gripper.width())
    station.gripper.open(hand.release_width(held, station.config.execution.release_opening))


def hand_in_container(station: Station) -> bool:
    """Whether the fingertips (the tcp) are below the container's rim, over its floor: from there
    a joint move home sweeps the hand through whatever is packed."""
    x, y, z = np.linalg.solve(station.T_base_ws, station.arm.tcp_pose()[:, 3])[:3]
    sx, sy, sz = station.config.container.inner
    return bool(0.0 <= x <= sx and 0.0 <= y <= sy and z < sz)


def retract(station: Station, height: float | None = None) -> None:
    """Straight up, first slowly off the object, then to the travel height. Where the straight
    line runs out of joint range (near the base the elbow folds to its limit), the rest of the
    way up is a joint move: clear of the object by then, and the drivers keep a joint move from
    swinging the hand low."""
    ex = station.config.execution
    arm = station.arm
    here = arm.tcp_pose()
    off = shifted(here, dz=ex.approach_offset)
    try:
        arm.move_linear(off, ex.approach_speed)
    except UnreachablePoseError:
        # the line runs out of joint range even this low (a Panda reaching far over the
        # container, seen in a sim episode at 98 mm): a joint move to the pose 4 cm up, short
        # enough to stay near the line; where that too fails, the caller faults the station
        arm.move_to(off, ex.joint_speed)
    z = max(station.transport_z if height is None else height, here[2, 3] + ex.approach_offset)
    top = at_height(arm.tcp_pose(), z)
    try:
        arm.move_linear(top, ex.transport_speed)
    except UnreachablePoseError:
        arm.move_to(top, ex.joint_speed)


def consolidation_push(
    station: Station, body: PlanningBody, T_ws_obj: np.ndarray, state: ContainerState
) -> list[PushOutcome]:
    """Push the released object along -x, then -y, toward the workspace origin.

    body: the object's planning body (no gripper); T_ws_obj: (4, 4) where the robot believes it
    lies; state: C_k without this object (its heightmap decides the corridor rule). A push stops
    on the force threshold, and at the latest a little past where C_k says the object touches
    something: a light neighbour slides along too easily for the force to tell."""
    T = T_ws_obj.copy()
    outcomes = []
    station.gripper.open(0.0)
    for axis, name in ((0, "x"), (1, "y")):
        points = transform_points(T, body.obj_hull)
        reason = skip_reason(points, state, axis, station.config)
        if reason is not None:
            outcomes.append(PushOutcome(name, False, reason, 0.0))
            continue
        reach = slide_distance(body, T, state, axis, station.config) + station.config.execution.push_overshoot
        moved, reason = _push_along(station, points, state, axis, reach)
        T[axis, 3] -= moved
        outcomes.append(PushOutcome(name, moved > 0, reason, moved))
    return outcomes


def _push_along(
    station: Station, points: np.ndarray, state: ContainerState, axis: int, reach: float
) -> tuple[float, str]:
    """One push along -axis by at most `reach` (m) of object travel: how far the object moved (m)
    and why the push ended ("pushed", or what stopped it). Whatever stops it once the finger is
    in the container, the finger leaves it straight up before the next motion."""
    ex, grip = station.config.execution, station.config.gripper
    arm = station.arm
    lo, hi = points.min(axis=0), points.max(axis=0)
    region = corridor_region(points, state, axis, station.config)
    floor = float(region.max()) if region.size else 0.0
    tip_z = max(lo[2] + ex.push_height_fraction * (hi[2] - lo[2]), floor + 0.004, 0.004)
    start_ws = np.eye(4)
    start_ws[:3, :3] = PUSH_ROTATION[axis]
    start_ws[:3, 3] = (lo + hi) / 2
    start_ws[axis, 3] = hi[axis] + ex.push_standoff + grip.finger_width / 2
    start_ws[2, 3] = tip_z + grip.pad_offset
    start = station.ws_to_base(start_ws)
    if yaw_offset(start, ex.neutral_yaw) > np.pi / 2:  # the symmetric hand: keep the wrist near its neutral yaw
        start = start @ FLIP
    travel = ex.push_standoff + min(reach, lo[axis] + 0.004, station.config.push.max_distance)
    goal = start.copy()
    goal[axis, 3] -= travel
    try:  # arrive in a posture that makes both the way down and the push line
        arm.move_to(
            at_height(start, max(station.transport_z, arm.tcp_pose()[2, 3]), start[:3, :3]),
            ex.joint_speed,
            then=(start, goal),
        )
    except UnreachablePoseError:
        return 0.0, "start pose unreachable"
    reason, pushing = "pushed", False
    try:
        reference = baseline(station.ft, ex.baseline_samples)
        down = arm.move_linear(
            start, ex.approach_speed, force_guard(station.ft, reference, ex.descent_force_threshold, (0, 1, 2))
        )
        if down.stopped_by_guard or not down.reached:  # the finger met something, felt or not
            retract(station)
            return 0.0, "blocked on the way down"
        reference, pushing = baseline(station.ft, ex.baseline_samples), True
        end = arm.move_linear(
            goal, ex.push_speed, force_guard(station.ft, reference, ex.push_force_threshold, (0, 1))
        ).T_base_tcp
    except UnreachablePoseError:
        # out of reach part way down or along: the object moved as far as the finger got
        end, reason = arm.tcp_pose(), "push line unreachable" if pushing else "way down unreachable"
    moved = 0.0
    if pushing:
        moved = max(float(start[axis, 3] - end[axis, 3]) - ex.push_standoff, 0.0)
        back = end.copy()
        back[axis, 3] += 0.003  # step off the object before lifting, so friction does not drag it up
        with contextlib.suppress(UnreachablePoseError):  # else straight up from where it stands
            arm.move_linear(back, ex.approach_speed)
    retract(station)
    return moved, reason
