"""The execution skills on the pybullet station, judged from the physics ground truth."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from core.catalog import Catalog
from core.geometry import transform_points
from core.scene import build_container_state
from robot.base import GRASP_EPSILON, Arm, ForceTorqueSensor, Gripper, NotConnectedError, UnreachablePoseError
from robot.episode import PhysicsEpisode
from robot.sim.drivers import PandaKinematics, SimArm
from robot.skills import (
    FLIP,
    PlacementCheck,
    at_height,
    baseline,
    carry_threshold,
    choose_flip,
    choose_grasp,
    consolidation_push,
    floor_gap,
    guarded_descent,
    move_above,
    pick,
    release,
    retract,
    shifted,
)
from tests.robot.conftest import place_in_container


def _pick(episode: PhysicsEpisode, catalog: Catalog, oid: str) -> tuple[np.ndarray, float]:
    """Stage and pick `oid`; returns the grasp used (T_obj_tcp) and how far the object rose."""
    obj = catalog[oid]
    episode.stage("held", obj)
    T0 = episode.world.object_pose("held")
    G = choose_flip(obj.grasp.T_obj_tcp, [T0], episode.config.execution.neutral_yaw, episode.arm.reachable)
    pick(episode.station, T0 @ G, obj.grasp.width)
    return G, float(episode.world.object_pose("held")[2, 3] - T0[2, 3])


def _in_hand(episode: PhysicsEpisode) -> np.ndarray:
    return np.linalg.inv(episode.world.tcp_pose()) @ episode.world.object_pose("held")


@pytest.fixture
def pybullet_ik_only(monkeypatch):
    """IK without the bounded least-squares fallback: the cases below were found with pybullet's
    IK alone, which has no continuous line for them. The fallback follows those lines now
    (tests/robot/test_sim_arm.py), so the branch change and the waypoint are checked on the IK
    that needs them."""
    monkeypatch.setattr(PandaKinematics, "_bounded_ik", lambda self, T, seed: None)


class TestDrivers:
    def test_sim_drivers_implement_the_protocols(self, station):
        assert isinstance(station.arm, Arm)
        assert isinstance(station.gripper, Gripper)
        assert isinstance(station.ft, ForceTorqueSensor)

    def test_a_disconnected_arm_refuses_to_move_and_names_itself(self, station):
        arm = SimArm(station.world)
        with pytest.raises(NotConnectedError, match="sim arm is not connected"):
            arm.move_linear(np.eye(4), 0.1)

    def test_linear_move_follows_a_straight_line(self, station):
        start = station.arm.tcp_pose()
        goal = shifted(start, dz=-0.08)
        goal[0, 3] += 0.05
        off_line = []

        def watch() -> bool:
            p = station.world.tcp_pose()[:3, 3] - start[:3, 3]
            d = goal[:3, 3] - start[:3, 3]
            off_line.append(np.linalg.norm(p - d * (p @ d) / (d @ d)))
            return False

        result = station.arm.move_linear(goal, 0.1, watch)
        assert result.reached
        assert np.linalg.norm(result.T_base_tcp[:3, 3] - goal[:3, 3]) < 0.002
        assert max(off_line) < 0.003  # metres off the straight line at any sensor tick

    def test_a_far_wrist_turn_in_transport_keeps_the_arms_branch(self, station):
        """Staging area to above the container with the tcp's yaw turning 150 degrees: the IK
        goal is the same arm branch with the wrist turned (before the wrist-turned seed it was
        another branch, whose joint move swung the hand more than 2 cm low)."""
        from robot.sim.drivers import MAX_JOINT_MOVE_DIP

        arm = station.arm
        A, B = _travel_pose(0.438, 0.336, 90), _travel_pose(0.446, 0.042, -120)
        assert arm.move_to(A, 0.8).reached
        q0 = arm._q_cmd.copy()
        goal = arm.kin.ik_anywhere(B, q0)
        assert np.abs(goal - q0)[:6].max() < 1.0 < abs(goal[6] - q0[6])  # rad: the wrist does the turning
        assert not arm._dips(arm._joint_path(goal, 0.35), 0.259 - MAX_JOINT_MOVE_DIP)
        assert arm.move_to(B, 0.35).reached

    def test_a_free_move_that_would_swing_low_and_has_no_line_goes_through_a_waypoint(self, station, pybullet_ik_only):
        """Staging area to above the container with the wrist turning far: the direct joint move
        dips more than allowed and the straight line leaves the joint limits (both measured for
        this pair, found by a search over such pairs), so the arm goes through a waypoint and
        still arrives, never dipping."""
        from robot.sim.drivers import MAX_JOINT_MOVE_DIP

        arm = station.arm
        A, B = _travel_pose(0.43, 0.405, -30), _travel_pose(0.514, -0.056, -135)
        assert arm.move_to(A, 0.8).reached
        assert arm._dips(arm._joint_path(arm.kin.ik_anywhere(B, arm._q_cmd), 0.35), 0.259 - MAX_JOINT_MOVE_DIP)
        with pytest.raises(UnreachablePoseError):
            arm.move_linear(B, 0.25)
        lowest = []

        def watch() -> bool:
            lowest.append(station.world.tcp_pose()[2, 3])
            return False

        result = arm.move_to(B, 0.35, watch)
        assert result.reached
        assert np.linalg.norm(station.world.tcp_pose()[:3, 3] - B[:3, 3]) < 0.003
        assert min(lowest) > 0.259 - MAX_JOINT_MOVE_DIP

    def test_a_line_down_from_where_a_free_move_arrived_changes_branch_first_where_it_must(
        self, station, pybullet_ik_only
    ):
        """Found by a sweep of yaws over the staging area: after this free-space move, the arm's
        branch has no continuous IK down the line to the pre-grasp height. Standing where the
        free move arrived, the arm changes branch in place (never dipping) and goes straight down."""
        from robot.sim.drivers import MAX_JOINT_MOVE_DIP

        arm = station.arm
        above, down = _arrive_above_the_staging_branch_case(station)
        with pytest.raises(UnreachablePoseError):  # the line from the branch the free move arrived in
            arm._line_path(arm._line(station.world.tcp_pose(), down, 0.05), arm._q_cmd, down)
        track = []

        def watch() -> bool:
            track.append(station.world.tcp_pose()[:3, 3].copy())
            return False

        assert arm.move_linear(down, 0.05, watch).reached
        track = np.array(track)
        assert track[:, 2].min() > down[2, 3] - 0.002
        turning = track[track[:, 2] > above[2, 3] - 0.003]  # before the descent began
        assert turning[:, 2].min() > above[2, 3] - MAX_JOINT_MOVE_DIP
        descending = track[track[:, 2] < above[2, 3] - 0.01]
        assert np.linalg.norm(descending[:, :2] - down[:2, 3], axis=1).max() < 0.003  # straight down

    def test_a_line_from_anywhere_else_does_not_change_branch(self, station, pybullet_ik_only):
        """The change of branch is only for a line starting where a free-space move arrived: a
        line that begins after any other motion (here a short linear one) is refused as before."""
        arm = station.arm
        above, down = _arrive_above_the_staging_branch_case(station)
        nudged = above.copy()
        nudged[2, 3] -= 0.001
        assert arm.move_linear(nudged, 0.05).reached
        with pytest.raises(UnreachablePoseError, match="no IK solution"):
            arm.move_linear(down, 0.05)

    def test_a_free_move_takes_a_posture_from_which_the_descent_after_it_stays_in_reach(self, station):
        """Seen in the oracle bench (l_1 of seed 5 with sleeping on, the same kind in seed 7
        without): a goal tilted 22 degrees close to the base, where the posture a plain free move
        arrives in folds the elbow to its limit part-way down the descent. Told the lines that
        follow (`then`), the free move arrives in a posture that serves them, lifting its joint
        path where it would swing the hand low, and the descent reaches its end."""
        from robot.sim.drivers import MAX_JOINT_MOVE_DIP

        arm, ex = station.arm, station.config.execution
        goal = np.array(
            [
                [0.8498284, 0.3954045, 0.3484923, 0.4535848],
                [0.3711725, -0.9184151, 0.1369113, 0.1050766],
                [0.3741959, 0.0129997, -0.9272586, 0.0874289],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        q0 = np.array([0.4507645, 0.2744118, 0.2471408, -2.0829304, -0.0930085, 2.3466015, -0.6273047])
        arm._track(arm._joint_path(q0, 0.5), arm.kin.fk(q0), None, station.world.time)  # where l_1 was picked
        assert arm.move_linear(at_height(arm.tcp_pose(), 0.268), ex.transport_speed).reached
        above = at_height(goal, 0.268)
        down = (shifted(goal, dz=ex.approach_offset), shifted(goal, dz=-ex.descent_overshoot))
        plain = arm.kin.ik_anywhere(above, arm._q_cmd)
        q = arm._line_path(arm._line(above, down[0], ex.approach_speed), plain, down[0])[-1]
        with pytest.raises(UnreachablePoseError, match="no IK solution"):  # the descent from the plain posture
            arm._line_path(arm._line(down[0], down[1], ex.descent_speed), q, down[1])
        lowest = []

        def watch() -> bool:
            lowest.append(station.world.tcp_pose()[2, 3])
            return False

        start = arm._q_cmd.copy()
        assert arm.move_to(above, ex.joint_speed, watch, then=down).reached
        assert min(lowest) > 0.268 - MAX_JOINT_MOVE_DIP
        assert np.abs(arm._q_cmd - plain)[:6].max() > 1.0  # rad: another posture than the plain one
        straight = arm._joint_path(arm._q_cmd, ex.joint_speed, q0=start)
        assert min(arm.kin.fk(q)[2, 3] for q in straight) < 0.1  # m: unlifted, that turn swings the hand low
        assert arm.move_linear(down[0], ex.approach_speed).reached
        assert arm.move_linear(down[1], ex.descent_speed).reached
        assert np.linalg.norm(station.world.tcp_pose()[:3, 3] - down[1][:3, 3]) < 0.002

    def test_retract_goes_on_by_a_joint_move_where_the_line_up_leaves_the_joint_range(self, station, monkeypatch):
        """Seen in an episode near the robot's base: the straight line up had no IK past some
        height. The line is cut short here (injected), and the retract still reaches travel height."""
        arm = station.arm
        low = _travel_pose(0.46, 0.0, 45, z=0.10)
        assert arm.move_to(low, 0.8).reached
        line = arm.move_linear
        calls = []

        def line_out_of_range(T: np.ndarray, speed: float, guard=None):
            calls.append(T[2, 3])
            if T[2, 3] > 0.16:
                raise UnreachablePoseError("no IK on the line up (injected)")
            return line(T, speed, guard)

        monkeypatch.setattr(arm, "move_linear", line_out_of_range)
        retract(station.station)
        assert calls == pytest.approx([0.14, station.station.transport_z], abs=1e-3)  # off the object, then refused
        T = station.world.tcp_pose()
        assert T[2, 3] == pytest.approx(station.station.transport_z, abs=2e-3)
        assert np.linalg.norm(T[:2, 3] - low[:2, 3]) < 2e-3  # straight above where it was

    def test_retract_lifts_off_by_a_joint_move_where_even_the_first_line_up_leaves_the_joint_range(
        self, station, monkeypatch
    ):
        """Seen in a sim episode (Optimized seed 2, l_2 let go at 98 mm): the slow line off the
        object had no IK, the retract raised, and the episode stopped on "the arm cannot go up out
        of the container". A short joint move to the same pose lifts it off instead."""
        arm = station.arm
        low = _travel_pose(0.46, 0.0, 45, z=0.10)
        assert arm.move_to(low, 0.8).reached
        line = arm.move_linear

        def no_line_below(T: np.ndarray, speed: float, guard=None):
            if T[2, 3] < 0.15:
                raise UnreachablePoseError("no IK on the line off the object (injected)")
            return line(T, speed, guard)

        monkeypatch.setattr(arm, "move_linear", no_line_below)
        retract(station.station)
        T = station.world.tcp_pose()
        assert T[2, 3] == pytest.approx(station.station.transport_z, abs=2e-3)
        assert np.linalg.norm(T[:2, 3] - low[:2, 3]) < 2e-3  # straight above where it was


def _travel_pose(x: float, y: float, yaw_deg: float, z: float = 0.259) -> np.ndarray:
    """A tcp pose, hand pointing down, at the given yaw (default height: travel height)."""
    T = np.eye(4)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def _arrive_above_the_staging_branch_case(station: PhysicsEpisode) -> tuple[np.ndarray, np.ndarray]:
    """Free-space moves (via above the container) to the pose over the staging area where the
    branch they arrive in has no line down (found by a sweep of yaws); returns it and the
    pre-grasp pose below it."""
    above = _travel_pose(0.434, 0.366, -80, z=0.198)
    assert station.arm.move_to(_travel_pose(0.45, 0.0, 0), 0.8).reached
    assert station.arm.move_to(above, 0.8).reached
    return above, _travel_pose(0.434, 0.366, -80, z=0.083)


class TestGraspAndTransport:
    def test_grasped_object_rises_with_the_lift_and_survives_transport(self, station, printed):
        _, rose = _pick(station, printed, "duck_1")
        assert rose > 0.9 * station.config.execution.lift_height
        before = _in_hand(station)
        goal = station.world.T_base_ws @ np.eye(4)
        goal[:3, :3] = station.arm.tcp_pose()[:3, :3]
        goal[:3, 3] += [0.08, 0.15, 0.25]
        assert station.arm.move_to(goal, 0.6).reached
        station.world.step(60)
        after = _in_hand(station)
        assert station.gripper.is_holding()
        assert np.linalg.norm(after[:3, 3] - before[:3, 3]) < 0.004  # no slip in the hand (m)

    def test_jaws_stopped_wider_than_the_grasp_hold_nothing_as_the_panda_hand_says(self, station, printed):
        # the sim said holding for any jaw wider than 2 mm: a finger on the table kept a lying
        # capsule's jaws at 68 mm, nothing between them, and the carry was called a collision
        obj = printed["duck_1"]
        station.stage("held", obj)
        T0 = station.world.object_pose("held")
        G = choose_flip(obj.grasp.T_obj_tcp, [T0], station.config.execution.neutral_yaw, station.arm.reachable)
        narrow = obj.grasp.width - 2.5 * GRASP_EPSILON  # the part keeps the jaws 25 mm wider than asked
        picked = pick(station.station, T0 @ G, narrow)
        assert abs(station.gripper.width() - obj.grasp.width) < GRASP_EPSILON  # they stopped on the part
        assert not picked.holding and not station.gripper.is_holding()

    def test_a_mug_picked_by_its_rim_is_let_go_where_it_is_set_down(self, station, ycb):
        """The rim grasp holds the 4 mm wall; the release opens past it and the hand leaves the
        mug behind instead of lifting it out again."""
        _, rose = _pick(station, ycb, "mug")
        assert rose > 0.9 * station.config.execution.lift_height
        self._set_down_and_release(station, ycb["mug"].grasp.width)
        assert station.world.squeezed_bodies() == set()
        assert station.world.object_pose("held")[2, 3] < 0.005  # still on the table, metres

    def test_a_part_thicker_than_its_model_is_released_from_where_the_jaws_stand(self, station, ycb):
        """A release that opened from the model's width would still squeeze a thicker part (the
        sim's convex parts span chords of a curved wall; a real part has tolerances): it opens
        from the jaws' actual width when that is wider."""
        _pick(station, ycb, "mug")
        thin_model = station.gripper.width() - 0.006  # the catalog claims a wall 6 mm thinner
        self._set_down_and_release(station, thin_model)
        assert station.world.squeezed_bodies() == set()
        assert station.world.object_pose("held")[2, 3] < 0.005

    @staticmethod
    def _set_down_and_release(station, width: float) -> None:
        down = station.world.tcp_pose()
        down[2, 3] -= station.config.execution.lift_height - 0.004
        station.arm.move_linear(down, 0.05)
        release(station.station, width)
        retract(station.station)

    def test_ft_baseline_cancels_the_held_objects_weight(self, station, printed):
        _pick(station, printed, "l_1")
        raw = baseline(station.ft, 20)
        held = station.world.gripper_mass + printed["l_1"].mass
        assert raw.force[2] == pytest.approx(-9.81 * held, abs=0.4)
        deltas = [np.linalg.norm(s.force - raw.force) for s in station.ft.samples(50)]
        assert np.median(deltas) < 0.2  # newtons after the baseline: the weight is gone, noise stays


class TestGuardedDescent:
    def test_descent_stops_within_3_mm_of_the_true_contact_height(self, station, printed):
        G, _ = _pick(station, printed, "vase_1")
        goal_ws = np.eye(4)
        goal_ws[:3, 3] = [0.07, 0.15, 0.012]  # 12 mm above the floor: contact comes before the goal
        goal = station.world.T_base_ws @ goal_ws @ G
        assert not move_above(station.station, goal, 0.12).stopped_by_guard
        low = transform_points(station.world.object_pose("held"), printed["vase_1"].mesh.vertices)[:, 2].min()
        true_contact = station.world.tcp_pose()[2, 3] - (low - station.world.T_base_ws[2, 3])
        result = guarded_descent(station.station, goal)
        assert result.contact
        assert abs(result.contact_z - true_contact) < 0.003

    def test_a_descent_planned_over_nothing_goes_on_down_to_first_contact(self, station, printed):
        # planned 40 mm up over bare floor (a ghost support, or a neighbour's edge in a 5 mm cell):
        # the descent ended 15 mm below the plan without contact, and the part was let go in the air
        G, _ = _pick(station, printed, "vase_1")
        goal_ws = np.eye(4)
        goal_ws[:3, 3] = [0.07, 0.15, 0.04]
        goal = station.world.T_base_ws @ goal_ws @ G
        assert not move_above(station.station, goal, 0.12).stopped_by_guard
        short = guarded_descent(station.station, goal)  # the overshoot alone
        assert not short.contact and short.contact_z == pytest.approx(goal[2, 3] - 0.015, abs=0.001)
        low = transform_points(station.world.object_pose("held"), printed["vase_1"].mesh.vertices)[:, 2].min()
        true_contact = station.world.tcp_pose()[2, 3] - (low - station.world.T_base_ws[2, 3])
        gap = floor_gap(printed["vase_1"], goal_ws)
        assert gap > 0.035
        result = guarded_descent(station.station, goal, gap)
        assert result.contact and abs(result.contact_z - true_contact) < 0.003

    @pytest.mark.parametrize(("payload", "stopped"), [(0.0, True), (2.9, False)])
    def test_the_carry_guard_allows_for_a_heavy_parts_own_inertia(self, station, printed, payload, stopped):
        # a 2.9 kg part (the catalog takes up to 3 kg) read its own 4.5 m/s^2 carry as 13 N over the
        # 8 N guard with nothing touching: every carry of it was an "approach collision"
        heavy = dataclasses.replace(printed["vase_1"], id="heavy", mass=2.9)
        G, rose = _pick(station, {"heavy": heavy}, "heavy")
        assert rose > 0.9 * station.config.execution.lift_height
        goal_ws = np.eye(4)
        goal_ws[:3, 3] = [0.07, 0.15, 0.03]
        carried = move_above(station.station, station.world.T_base_ws @ goal_ws @ G, 0.12, payload)
        assert carried.stopped_by_guard is stopped
        if not stopped:
            assert carried.reached and station.gripper.is_holding()
        assert carry_threshold(station.station, payload) == pytest.approx(8.0 + payload * 5.0)


class TestPush:
    def _state(self, episode: PhysicsEpisode, keys: list[str]):
        return build_container_state(episode.perception.container_cloud(keys), episode.config)

    def test_push_moves_a_free_object_to_the_wall_and_stops(self, station, printed):
        obj = printed["vase_1"]
        T = place_in_container(station, "v", obj, (0.07, 0.20))
        station.placed.remove("v")
        body = _body(station, obj)
        outcomes = consolidation_push(station.station, body, T, self._state(station, []))
        pts = transform_points(np.linalg.inv(station.world.T_base_ws) @ station.world.object_pose("v"), obj.cloud)
        assert [(o.axis, o.reason) for o in outcomes] == [("x", "pushed"), ("y", "pushed")]
        assert pts[:, 0].min() < 0.004 and pts[:, 1].min() < 0.004  # touching both origin walls (m)
        assert outcomes[0].distance == pytest.approx(T[0, 3] - 0.031, abs=0.006)

    def test_a_push_line_that_runs_out_of_reach_keeps_what_it_moved_and_lifts_the_finger_out(
        self, station, printed, monkeypatch
    ):
        # it was recorded as "start pose unreachable", 0 mm moved, and the next motion started
        # from the finger's height down in the container
        obj = printed["vase_1"]
        T = place_in_container(station, "v", obj, (0.07, 0.20))
        station.placed.remove("v")
        arm, ex = station.arm, station.config.execution
        line = arm.move_linear

        def halfway_then_out_of_reach(goal, speed, guard=None):
            if speed != ex.push_speed:
                return line(goal, speed, guard)
            here = arm.tcp_pose()
            part = here.copy()
            part[:3, 3] += 0.5 * (goal[:3, 3] - here[:3, 3])
            line(part, speed, guard)
            raise UnreachablePoseError("sim arm: the line leaves the joint range")

        monkeypatch.setattr(arm, "move_linear", halfway_then_out_of_reach)
        before = transform_points(np.linalg.inv(station.world.T_base_ws) @ station.world.object_pose("v"), obj.cloud)
        outcomes = consolidation_push(station.station, _body(station, obj), T, self._state(station, []))
        after = transform_points(np.linalg.inv(station.world.T_base_ws) @ station.world.object_pose("v"), obj.cloud)
        x = outcomes[0]
        assert (x.axis, x.reason) == ("x", "push line unreachable")
        slid = before[:, 0].min() - after[:, 0].min()
        assert slid > 0.01  # metres: half of the line did move it
        assert x.distance == pytest.approx(slid, abs=0.004)
        assert station.world.tcp_pose()[2, 3] > station.station.transport_z - 0.01  # the finger went up

    def test_skip_rule_at_origin_wall(self, station, printed):
        obj = printed["vase_1"]
        T = place_in_container(station, "v", obj, (0.0315, 0.0315))
        station.placed.remove("v")
        outcomes = consolidation_push(station.station, _body(station, obj), T, self._state(station, []))
        assert [o.reason for o in outcomes] == ["at origin wall", "at origin wall"]

    def test_skip_rule_gripper_start_outside_container(self, station, printed):
        obj = printed["vase_1"]
        W, D, _ = station.config.container.inner
        T = place_in_container(station, "v", obj, (W - 0.033, D - 0.033))
        station.placed.remove("v")
        outcomes = consolidation_push(station.station, _body(station, obj), T, self._state(station, []))
        assert [o.reason for o in outcomes] == ["gripper start outside container"] * 2
        moved = np.linalg.inv(station.world.T_base_ws) @ station.world.object_pose("v")
        assert np.linalg.norm(moved[:2, 3] - T[:2, 3]) < 0.002

    def test_skip_rule_corridor_occupied(self, station, printed):
        obj = printed["duck_1"]
        place_in_container(station, "tall", printed["vase_2"], (0.125, 0.10))  # right behind along +x
        T = place_in_container(station, "d", obj, (0.055, 0.25), yaw=np.pi / 2)
        station.placed.remove("d")
        T[1, 3] -= 0.15  # planned pose in front of the vase
        station.world.set_object_pose("d", station.world.T_base_ws @ T)
        station.world.step(120)
        outcomes = consolidation_push(station.station, _body(station, obj), T, self._state(station, ["tall"]))
        assert outcomes[0].reason == "corridor occupied"


def _body(episode: PhysicsEpisode, obj):
    from core.episode import BodyCache

    return BodyCache(episode.config).get(obj, with_gripper=False)


def _grasp_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tcp pointing down, 2 cm above the object origin; the object staged at y 0.35 m, the goal at y 0."""
    G = np.eye(4)
    G[:3, :3] = np.diag([1.0, -1.0, -1.0])
    G[2, 3] = 0.02
    seen, goal = np.eye(4), np.eye(4)
    seen[:3, 3] = (0.45, 0.35, -0.03)
    goal[:3, 3] = (0.5, 0.0, 0.05)
    return G, seen, goal


def _wrist_clear(T: np.ndarray) -> bool:
    # with its fingers along base +x the wrist runs out high over the staging area only
    return not (T[1, 3] > 0.3 and T[2, 3] > 0.15 and T[0, 0] > 0)


class TestGraspChoice:
    def test_the_twin_is_chosen_where_the_grasp_is_unreachable_above_the_pick(self, sim_config):
        G, seen, goal = _grasp_scene()
        station = SimpleNamespace(config=sim_config, transport_z=0.2)

        def reachable(T: np.ndarray) -> bool:
            return _wrist_clear(T)

        ex = sim_config.execution
        old = [seen, goal, seen.copy(), goal.copy()]  # pick, goal, lifted, above the goal
        old[2][2, 3] += ex.lift_height
        old[3][2, 3] = station.transport_z + ex.approach_offset
        assert all(reachable(T @ G) for T in old)  # those poses alone do not see it
        chosen = choose_grasp(station, G, seen, goal, reachable)
        assert np.allclose(chosen, G @ FLIP)
        high = seen @ G
        high[2, 3] = station.transport_z  # where the pick's approach starts
        assert not reachable(high) and reachable(high @ FLIP)
        # where both twins reach everywhere, the choice is choose_flip's over the same poses
        assert np.allclose(choose_grasp(station, G, seen, goal, lambda T: True), choose_flip(G, old, ex.neutral_yaw))

    def test_the_pick_takes_the_twin_the_reach_check_took_without_asking_the_arm_again(self, sim_config):
        G, seen, goal = _grasp_scene()
        asked: list[str] = []

        def reachable(T: np.ndarray) -> bool:  # as above: only the twin G @ FLIP stands above the pick
            asked.append("pose")
            return _wrist_clear(T)

        def reaches(poses) -> bool:
            asked.append("line")
            return True

        arm = SimpleNamespace(reachable=reachable, reaches=reaches)
        station = SimpleNamespace(config=sim_config, transport_z=0.2, arm=arm, ws_to_base=lambda T: T)
        cloud = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.08]])
        check = PlacementCheck(station, G, seen, cloud)
        assert check.hang == pytest.approx(0.06)  # the cloud's far point from the tcp
        assert check(goal) and "line" in asked
        asked.clear()
        assert np.allclose(check.grasp(goal), G @ FLIP) and asked == []  # the pick asks nothing more
        other = goal.copy()
        other[0, 3] += 0.05
        assert np.allclose(check.grasp(other), choose_grasp(station, G, seen, other, reachable, check.hang))
        assert "line" in asked  # a pose the check never took is chosen afresh

    def test_a_refusal_names_the_pose_the_grasp_choice_weighed(self, sim_config):
        G, seen, goal = _grasp_scene()
        # the tcp (2 cm over the object origin) where choose_grasp weighs the carry's arrival above the goal
        above_goal_z = 0.2 + sim_config.execution.approach_offset + 0.02

        def reachable(T: np.ndarray) -> bool:  # no posture at that height over the goal, either twin
            return not (abs(T[2, 3] - above_goal_z) < 1e-9 and abs(T[1, 3]) < 0.05)

        arm = SimpleNamespace(reachable=reachable, reaches=lambda poses: True)
        station = SimpleNamespace(config=sim_config, transport_z=0.2, arm=arm, ws_to_base=lambda T: T)
        # a 10 cm hang: the carry arrives above the goal higher than that, at 0.3 m
        check = PlacementCheck(station, G, seen, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.12]]))
        assert not check(goal)
        assert check.why(goal).startswith("the tcp pose above the goal (")  # not "the other twin is reachable"
