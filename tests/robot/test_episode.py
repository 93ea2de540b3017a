"""Physics episodes: bad input fails early and clearly; faults are recorded, never raised."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.catalog import Catalog, top_down_grasp
from core.geometry import tilt_between, transform_points
from core.gripper import FinRayGripper
from core.sequencing import SEQUENCES
from robot.episode import Judge, PhysicsEpisode
from robot.loop import StationFault
from robot.sim.drivers import SimArm
from robot.sim.world import SimWorld
from robot.skills import hand_in_container
from server.headless import run_order, run_physics_episode


def test_unknown_object_fails_before_any_motion(printed, sim_config):
    with pytest.raises(KeyError, match=r"unknown object id\(s\) teapot; known ids: support, vase_1"):
        run_physics_episode(printed, ["support", "teapot"], sim_config)


def test_an_unreachable_staging_area_is_a_recorded_failure(printed, oracle_config):
    far = oracle_config.layout.model_copy(update={"staging_center": (1.4, 0.0)})
    config = oracle_config.model_copy(update={"layout": far})
    result = run_physics_episode(printed, ["l_1", "l_2"], config, seed=1)
    assert [p.failure for p in result.placements] == ["unreachable pose", "unreachable pose"]
    assert "no IK solution" in result.placements[0].detail
    assert result.summary["objects_packed"] == 0 and not result.summary["end_to_end_success"]
    assert result.summary["ended_outside"] == []  # never released, so never judged at the end


def test_a_plan_the_arm_cannot_carry_out_is_refused_before_the_pick(printed, oracle_config, monkeypatch):
    # an arm that cannot make any descent into the container (a wrist at its limit there, say):
    # every feasible pose offered is refused at the plan, so the object is never picked up
    asked: list[np.ndarray] = []
    real = SimArm.reaches
    W, D, _ = oracle_config.container.inner
    with PhysicsEpisode(printed, oracle_config, seed=2) as episode:
        T_ws_base = np.linalg.inv(episode.world.T_base_ws)

        def no_descent(self, poses):
            x, y, _ = (T_ws_base @ poses[-1])[:3, 3]
            into_the_container = 0 <= x <= W and 0 <= y <= D
            asked.append(into_the_container)
            return real(self, poses) and not into_the_container

        monkeypatch.setattr(SimArm, "reaches", no_descent)
        home = episode.world.tcp_pose()
        result = run_order(episode, ["l_1"])
        tcp = episode.world.tcp_pose()
    p = result.placements[0]
    assert p.failure == "unreachable pose" and p.execution_seconds == 0.0 and p.rejected_unreachable == 12
    assert p.accept_seconds > 0
    assert "reaches none of the 12 feasible poses offered" in p.detail
    assert "the descent's straight line from" in p.detail and "in any posture" in p.detail
    assert np.linalg.norm(tcp[:3, 3] - home[:3, 3]) < 1e-3  # nothing moved
    assert result.summary["objects_packed"] == 0 and sum(asked) >= 12  # each offer, both grasp twins


def test_a_physics_blow_up_ends_the_episode_as_a_recorded_station_fault(printed, oracle_config):
    with PhysicsEpisode(printed, oracle_config, seed=2) as episode:

        def fling(p) -> None:
            if len(episode.placed) == 1:  # after the first placement, kick the placed object hard
                episode.world.set_object_velocity(episode.placed[0], [80.0, 0.0, 40.0], [0.0, 0.0, 0.0])

        result = run_order(episode, ["l_1", "l_2", "duck_1"], on_placement=fling)
    assert "physics blow-up" in result.summary["station_fault"]
    assert result.summary["station_fault"].endswith("abort the order (a resume meets the same world)")  # what to do
    assert len(result.placements) == 1 and not result.summary["end_to_end_success"]  # it stopped there


def test_a_placement_ends_with_the_arm_home_out_of_the_cameras_view(printed, oracle_config):
    # where the push leaves it, over the container, the arm hides the staging area from the camera
    # across the container: the YCB seed-0 can was unrecognised there (Chamfer 7.5 mm)
    with PhysicsEpisode(printed, oracle_config, seed=2) as episode:
        home = episode.world.tcp_pose()
        ends: list[np.ndarray] = []
        result = run_order(episode, ["l_1"], on_placement=lambda p: ends.append(episode.world.tcp_pose()))
    assert result.placements[0].failure is None and len(result.placements[0].pushes) == 2
    assert np.linalg.norm(ends[0][:3, 3] - home[:3, 3]) < 0.002


@pytest.mark.slow
def test_optimized_episode_in_physics_succeeds_end_to_end(printed, oracle_config):
    """The whole loop in physics: plan, pick, carry, guarded descent, release, push, judge.

    Episodes are deterministic per seed; oracle seed 0 completes at dd6db30, seeds 0 and 1 at
    7112cb8 (`densepack bench sim --perception oracle`: 8/10 over seeds 0-9 there). A change that
    costs one of them still passes on the other, so the test fails only when neither completes."""
    missed = []
    for seed in (0, 1):
        result = run_physics_episode(printed, list(SEQUENCES["optimized"]), oracle_config, seed=seed)
        if result.summary["end_to_end_success"]:
            break
        missed.append((seed, [(p.object_id, p.failure, p.detail) for p in result.placements if p.failure]))
    else:
        pytest.fail(f"no end-to-end episode in two seeds: {missed}")
    s = result.summary
    assert s["utilization"] == pytest.approx(1.0) and s["objects_packed"] == 7
    # speed is a benchmark's business (`densepack bench sim` prints the 3x real-time bar): on a
    # slow day of the machine, beside another process, this episode ran at 1.7x
    # each descent stopped at contact, not far over the planned height (that is an insertion
    # abort), and it goes on below the plan to first contact: one L met nothing within the 15 mm
    # overshoot (its plan stands over a neighbour's edge in a 5 mm cell) and met it 19.6 mm down
    for p in result.placements:
        assert p.contact_height is not None and -0.03 < p.contact_height - p.planned_tcp_height < 0.015
        assert len(p.pushes) == 2
    assert any(q["reason"] == "pushed" and q["distance"] > 0.005 for p in result.placements for q in p.pushes)
    assert np.isfinite([p.sim_seconds for p in result.placements]).all()


def test_a_part_released_close_to_one_jaw_is_let_go(printed, oracle_config):
    """Oracle seed 5 releases the support (a 76 mm grasp in the 80 mm opening) 1.1 mm off the
    jaws' centre. With the fingers' gear correcting position drift weakly (erp 0.1) they had
    drifted 1.4 mm out of mirror while holding; opening, both stalled pressing the plate, the
    retract carried it 42 mm up and it fell 11 deg askew and 20 mm off the wall. Kept mirrored,
    the hand lets go: the plate stays square and the push sets it flush."""
    p = run_physics_episode(printed, ["support"], oracle_config, seed=5).placements[0]
    assert p.failure is None
    turn = (np.degrees(p.final_rpy[2] - p.planned_rpy[2]) + 90.0) % 180.0 - 90.0  # the plate turns onto itself by 180
    assert abs(turn) < 2.0
    assert p.final_xyz[0] < 0.042  # metres: its centre when flush against the -x wall is at 38-39 mm


def test_a_part_carried_off_by_the_retract_is_a_recorded_failure(printed, oracle_config, monkeypatch):
    import robot.episode

    with PhysicsEpisode(printed, oracle_config, seed=0) as episode:
        lift = robot.episode.retract

        def retract_carrying_it_off(station, *args, **kwargs):
            lift(station, *args, **kwargs)
            key = episode._attempt.key  # as if it came away with the hand
            T = episode.world.object_pose(key)
            T[:3, 3] += (0.0, -0.4, 0.05)
            episode.world.set_object_pose(key, T)

        monkeypatch.setattr(robot.episode, "retract", retract_carrying_it_off)
        result = run_order(episode, ["support"])
    p = result.placements[0]
    assert p.failure == "post-release disturbance"
    assert "support ended outside the container" in p.detail and "z " in p.detail
    assert result.summary["objects_packed"] == 0 and not result.summary["end_to_end_success"]
    [outside] = result.summary["ended_outside"]
    assert outside["k"] == 0 and outside["object_id"] == "support" and "y -" in outside["where"]


def test_an_object_whose_placement_failed_is_not_packed_though_it_rests_in_the_container(
    printed, oracle_config, monkeypatch
):
    # as the paper counts "objects successfully placed": A3's parts that fell in after an approach
    # collision counted as packed, and its physics utilisation read 100 % on 32/70 placements
    import dataclasses

    import robot.episode

    descend = robot.episode.guarded_descent

    def stopped_high(station, goal, *args, **kwargs):
        done = descend(station, goal, *args, **kwargs)
        return dataclasses.replace(done, contact_z=done.planned_z + 0.05)  # judged aborted, 5 cm up

    monkeypatch.setattr(robot.episode, "guarded_descent", stopped_high)
    with PhysicsEpisode(printed, oracle_config, seed=0) as episode:
        result = run_order(episode, ["support"])
        assert episode.judge.left_container("0:support", printed["support"]) is None  # it is in there
    assert result.placements[0].failure == "insertion abort"
    assert result.summary["objects_packed"] == 0 and result.summary["utilization"] == 0.0


def test_a_descent_whose_guard_never_tripped_is_an_insertion_abort_with_no_contact_height(
    printed, oracle_config, monkeypatch
):
    # it was recorded placed, its "contact height" where the descent happened to end
    import dataclasses

    import robot.episode
    from robot.skills import NO_CONTACT

    descend = robot.episode.guarded_descent

    def never_tripped(station, goal, *args, **kwargs):
        return dataclasses.replace(descend(station, goal, *args, **kwargs), contact=False)

    monkeypatch.setattr(robot.episode, "guarded_descent", never_tripped)
    with PhysicsEpisode(printed, oracle_config, seed=0) as episode:
        result = run_order(episode, ["support"])
    (p,) = result.placements
    assert p.failure == "insertion abort" and p.contact_height is None and NO_CONTACT in p.detail
    assert p.planned_tcp_height is not None


def test_a_part_dropped_outside_the_container_by_a_stopped_carry_is_taken_away_before_the_next_is_staged(
    printed, oracle_config, monkeypatch
):
    # it stayed in the world, counted as let go into the cell, wherever it fell: the next part
    # was staged onto it (physics blew up: "object '2:capsule' at [0.9, 1.3, -470]"), and it was
    # judged as a packed neighbour ("disturbed 0:capsule")
    import robot.episode
    from robot.base import MotionResult

    carry = robot.episode.move_above
    calls = []

    def first_carry_stopped_at_once(station, goal, hang, payload):  # over the staging area, as it sets off
        calls.append(goal)
        if len(calls) == 1:
            return MotionResult(False, True, station.arm.tcp_pose(), 0.0)
        return carry(station, goal, hang, payload)

    monkeypatch.setattr(robot.episode, "move_above", first_carry_stopped_at_once)
    with PhysicsEpisode(printed, oracle_config, seed=0) as episode:
        result = run_order(episode, ["l_1", "duck_1"])
        assert "0:l_1" not in episode.world.objects and episode.placed == ["1:duck_1"]
    first, second = result.placements
    assert first.failure == "approach collision" and not first.released
    assert "the force guard stopped the arm" in first.detail and "0:l_1 ended outside the container" in first.detail
    # nothing touched it (it read "None hit None (0.0 N at None)"): what the guard read is named
    assert first.detail.startswith("nothing was hit while carrying: the wrist read the held part's own inertia")
    assert first.detail.endswith(": taken away")
    assert second.failure is None and second.placed and "0:l_1" not in second.detail
    assert result.summary["station_fault"] is None and result.summary["objects_packed"] == 1


def test_a_part_let_go_stays_in_the_cell_when_the_retract_fails_and_a_resumed_order_puts_it_back(
    printed, oracle_config, monkeypatch
):
    # the released part was deleted from the world because the retract's failure came before it
    # was counted as let go; and a resume put back only the parts that were packed, so a part
    # whose placement failed after release (the retract here) vanished from the cell
    import robot.episode
    from robot.base import UnreachablePoseError

    def retract_out_of_reach(station, *args, **kwargs):
        raise UnreachablePoseError("sim arm: the line up leaves the joint range")

    with PhysicsEpisode(printed, oracle_config, seed=0) as episode:
        episode.begin(["support", "duck_1"])
        assert episode.perceive(0) is None and episode.plan(0, 0, lambda e: None).feasible
        assert episode.execute(0, "pick") is None
        assert not hand_in_container(episode.station)  # over the staging area: a joint move home is safe
        assert episode.execute(0, "descend") is None
        monkeypatch.setattr(robot.episode, "retract", retract_out_of_reach)
        # nor does the arm, unable to go up, swing home through the packed parts: it stops, as
        # the real station does, and the fault carries the part's record (it was homed by a
        # joint move from the container's floor)
        with pytest.raises(
            StationFault, match="the arm cannot go up out of the container: sim arm: the line up"
        ) as fault:
            episode.execute(0, "release")
        assert hand_in_container(episode.station)
        assert "0:support" in episode.world.objects  # left where it was let go
        record = fault.value.record
        assert record is not None and record["failure"] == "unreachable pose"
        assert record["detail"].startswith("released in the container, then: the arm cannot go up")
        rest = episode.world.object_pose_ws("0:support")
    assert record["released"] and not record["placed"]
    assert np.allclose(record["T_ws_obj"], rest, atol=1e-6)
    monkeypatch.undo()
    with PhysicsEpisode.for_order(str(printed.path), oracle_config, 0, ["support", "duck_1"], [record]) as resumed:
        assert "0:support" in resumed.world.objects and resumed.placed == ["0:support"]
        again = resumed.world.object_pose_ws("0:support")
        assert np.linalg.norm(again[:3, 3] - rest[:3, 3]) < 0.003  # metres: back where it lay
        summary = resumed.result().summary
    assert summary["objects_packed"] == 0  # failed placements are still not packed


def test_a_part_let_go_before_an_abort_stopped_the_retract_comes_back_with_its_record(
    printed, oracle_config, monkeypatch
):
    # the abort cut the release's retract short: the part lay in the container with no record,
    # and a resumed order picked and placed it again
    import robot.episode
    from robot.base import MotionStopped

    def stopped(station, *args, **kwargs):
        raise MotionStopped("sim arm: stopped by an abort")

    with PhysicsEpisode(printed, oracle_config, seed=0) as episode:
        episode.begin(["support", "duck_1"])
        assert episode.perceive(0) is None and episode.plan(0, 0, lambda e: None).feasible
        assert episode.execute(0, "pick") is None and episode.execute(0, "descend") is None
        monkeypatch.setattr(robot.episode, "retract", stopped)
        with pytest.raises(MotionStopped) as abort:
            episode.execute(0, "release")
        record = abort.value.record
        assert record["released"] and record["failure"] is None and record["object_id"] == "support"
        assert "0:support" in episode.world.objects
        assert np.allclose(record["T_ws_obj"], episode.world.object_pose_ws("0:support"), atol=1e-6)


def test_a_part_that_falls_over_after_release_is_recorded_apart_from_failures(printed, oracle_config, monkeypatch):
    """The paper run's tipped L's (on a duck's back, onto its side) disturbed nothing and stayed
    inside. Here the retract turns the plate upside down, resting where it lay: nothing else
    moves and it stays in the container, so it is placed and the order succeeds end to end as the
    paper counts it (toppled neighbours, not the part itself); the fall is recorded, and the
    order is not end to end upright."""
    import robot.episode

    with PhysicsEpisode(printed, oracle_config, seed=0) as episode:
        lift = robot.episode.retract

        def retract_turning_it_over(station, *args, **kwargs):
            lift(station, *args, **kwargs)
            key = episode._attempt.key
            T = episode.world.object_pose(key)
            flipped = T.copy()
            flipped[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # half a turn about its own x
            cloud = episode._attempt.obj.cloud
            low = (cloud @ T[:3, :3].T)[:, 2].min() - (cloud @ flipped[:3, :3].T)[:, 2].min()
            flipped[2, 3] += low + 0.001  # its lowest point where it was, 1 mm up
            episode.world.set_object_pose(key, flipped)

        monkeypatch.setattr(robot.episode, "retract", retract_turning_it_over)
        result = run_order(episode, ["support"])
    p = result.placements[0]
    assert p.failure is None and p.placed and p.fell_over
    assert "support toppled after release (180 deg off its planned orientation)" in p.detail
    s = result.summary
    assert s["end_to_end_success"] and not s["end_to_end_upright"] and s["fell_over"] == 1
    assert s["objects_packed"] == 1  # inside the container: utilisation counts it


@pytest.mark.slow
def test_a_pushed_object_is_remembered_where_the_cameras_see_it_not_where_the_push_would_put_it(ycb, sim_config):
    # YCB seed 0: the push along y runs 37 mm behind the banana, which rolls 8 deg instead of
    # sliding; remembered 37 mm along, its model filled the wall's shadow 15 mm from where it lay
    # and the pudding box was planned onto it. The banana held as it was then: from straight above
    # its mesh frame, level, where it rolls (its generated grasp now holds it as it rests)
    banana = ycb["banana"]
    grasp = top_down_grasp(banana.mesh, banana.cloud, FinRayGripper(sim_config.gripper), "banana")
    ycb = Catalog(ycb.path, {**ycb.objects, "banana": replace(banana, grasp=grasp)})
    with PhysicsEpisode(ycb, sim_config, seed=0) as episode:
        result = run_order(episode, ["mug", "tomato_soup_can", "banana"])
        banana = result.placements[2]
        assert banana.failure is None and any(q["distance"] > 0.02 for q in banana.pushes)
        (_, remembered) = episode.perception.placed[2]
        truth = episode.world.object_pose_ws("2:banana")
    centroid = ycb["banana"].cloud.mean(axis=0)[None]
    assert np.linalg.norm(transform_points(remembered, centroid) - transform_points(truth, centroid)) < 0.003


def _turned(T: np.ndarray, axis: str, degrees: float, about: np.ndarray) -> np.ndarray:
    """T turned by `degrees` about the world `axis` through the world point `about`."""
    from scipy.spatial.transform import Rotation

    R = np.eye(4)
    R[:3, :3] = Rotation.from_euler(axis, degrees, degrees=True).as_matrix()
    to, back = np.eye(4), np.eye(4)
    to[:3, 3], back[:3, 3] = -about, about
    return back @ R @ to @ T


def test_tilt_is_how_far_a_pose_turned_over_whatever_way_its_mesh_z_points():
    lying = _turned(np.eye(4), "x", 90.0, np.zeros(3))  # its mesh z horizontal, as a can on its side
    assert tilt_between(lying, _turned(lying, "z", 30.0, np.zeros(3))) == pytest.approx(0.0, abs=1e-9)
    over = _turned(lying, "y", 30.0, np.zeros(3))
    assert np.degrees(tilt_between(lying, _turned(over, "z", 45.0, np.zeros(3)))) == pytest.approx(30.0)


def test_a_placed_part_turned_in_place_is_no_disturbance_wherever_its_mesh_frame_lies(ycb, sim_config):
    # the banana's frame origin lies 135 mm off it: a 5 deg turn in place moved it 11.8 mm, over the
    # 10 mm limit; a can lying on its side turned 30 deg read as 30 deg of tilt
    world = SimWorld(sim_config, seed=0)
    try:
        judge = Judge(world, sim_config)
        banana, can = ycb["banana"], ycb["potted_meat_can"]
        T_banana = world.T_base_ws @ _turned(np.eye(4), "z", 0.0, np.zeros(3))
        T_banana[:3, 3] += [0.05, 0.1, 0.02]
        world.add_object("b", banana, T_banana)
        T_can = _turned(np.eye(4), "x", 90.0, np.zeros(3))
        T_can[:3, 3] = world.T_base_ws[:3, 3] + [0.1, 0.2, 0.05]
        world.add_object("c", can, T_can)
        T_banana, T_can = world.object_pose("b"), world.object_pose("c")  # as the world holds them
        centre = {
            k: transform_points(T, o.mesh.centroid[None])[0] for k, T, o in (("b", T_banana, banana), ("c", T_can, can))
        }
        # `before`: where each was a turn ago; the world holds it now
        yawed = {"b": _turned(T_banana, "z", -5.0, centre["b"]), "c": _turned(T_can, "z", -30.0, centre["c"])}
        assert judge.disturbed(yawed) == []
        assert np.linalg.norm(yawed["b"][:3, 3] - T_banana[:3, 3]) > 0.01  # the frame origin did move that far
        tipped = {"c": _turned(T_can, "y", -20.0, centre["c"])}
        assert judge.disturbed(tipped) == ["c (0 mm, 20 deg)"]
        shoved = {"b": T_banana.copy()}
        shoved["b"][:3, 3] -= [0.012, 0.0, 0.0]
        assert judge.disturbed(shoved) == ["b (12 mm, 0 deg)"]
    finally:
        world.close()


def test_a_roll_that_maps_a_part_onto_itself_is_no_tilt_but_its_axis_tipping_is(ycb, sim_config):
    # in the YCB physics bench the orange, rolled in place, read as toppled 68-108 deg; a can lying
    # on its side read a roll about its own axis as the same angle of tilt
    world = SimWorld(sim_config, seed=0)
    try:
        judge = Judge(world, sim_config)
        orange, can = ycb["orange"], ycb["tomato_soup_can"]
        T_orange = np.eye(4)
        T_orange[:3, 3] = world.T_base_ws[:3, 3] + [0.04, 0.05, 0.04]
        world.add_object("o", orange, T_orange)
        T_can = _turned(np.eye(4), "x", 90.0, np.zeros(3))  # its axis (mesh z) along the world's y
        T_can[:3, 3] = world.T_base_ws[:3, 3] + [0.1, 0.2, 0.04]
        world.add_object("c", can, T_can)
        T_orange, T_can = world.object_pose("o"), world.object_pose("c")
        centre = {
            k: transform_points(T, o.mesh.centroid[None])[0] for k, T, o in (("o", T_orange, orange), ("c", T_can, can))
        }
        rolled = {"o": _turned(T_orange, "x", 90.0, centre["o"]), "c": _turned(T_can, "y", 60.0, centre["c"])}
        assert np.degrees(tilt_between(rolled["o"], T_orange)) == pytest.approx(90.0)  # what was judged before
        assert np.degrees(tilt_between(rolled["c"], T_can)) == pytest.approx(60.0)
        assert judge.disturbed(rolled) == []
        tipped = {"c": _turned(T_can, "x", 30.0, centre["c"])}  # its axis rises 30 deg
        assert judge.disturbed(tipped) == ["c (0 mm, 30 deg)"]
        ws = np.linalg.inv(world.T_base_ws)
        assert judge.fell_over("o", ws @ rolled["o"]) is None
        standing = ws @ T_can
        standing[:3, :3] = np.eye(3)  # planned upright, found lying
        assert judge.fell_over("c", standing) == "c toppled after release (90 deg off its planned orientation)"
    finally:
        world.close()
