"""The real station's placement loop, run on the simulated devices (the same protocols): it packs
what an operator puts in the staging area, and turns what needs a person into station faults."""

from __future__ import annotations

import dataclasses
import re
import socket
import time

import numpy as np
import pytest

from core.config import NetFTConfig
from core.perception.errors import ObjectNotLocated
from robot.base import CameraFault, DeviceError, MotionResult
from robot.episode import stage_object
from robot.loop import PHASES, StationFault
from robot.real.netft import CMD_START_STREAMING, CMD_STOP, NetFTSensor, request
from robot.real.station import RealStation
from robot.sim.drivers import SimArm, SimForceTorqueSensor, SimGripper
from robot.sim.rig import sim_cameras
from robot.sim.world import SimWorld
from tests.robot.fake_rdt import FakeNetFT


@pytest.fixture
def cell(sim_config, printed):
    world = SimWorld(sim_config, seed=3)
    station = RealStation(
        printed,
        sim_config,
        SimArm(world),
        SimGripper(world),
        SimForceTorqueSensor(world),
        sim_cameras(world, sim_config, seed=3),
        seed=3,
    )
    yield world, station
    station.close()
    world.close()


@pytest.mark.slow
def test_the_real_loop_packs_what_the_operator_stages(cell, printed):
    world, station = cell
    assert station.begin(["support", "duck_1"]) == 2
    with pytest.raises(StationFault, match="nothing in the staging area: put 'support' there, then resume"):
        station.perceive(0)
    assert all(d.is_connected for d in station.devices)  # connected and calibrated on first use

    stage_object(world, "support", printed["support"], np.random.default_rng(0))  # the operator's part
    assert station.perceive(0) is None
    home = station.arm.tcp_pose()
    progress: list[dict] = []
    outcome = station.plan(0, 0, progress.append)
    assert outcome.feasible and progress[-1]["generation"] == len(progress) == outcome.summary["generations"]
    for phase in PHASES:
        assert station.execute(0, phase) is None, station._detail
    assert np.linalg.norm(station.arm.tcp_pose()[:3, 3] - home[:3, 3]) < 0.002  # out of the cameras' view
    record = station.verify(0, None)
    assert record["failure"] is None and record["placed"]
    # the achieved pose is what the cameras saw after the release: close to the physics' truth
    T_true = np.linalg.inv(world.T_base_ws) @ world.object_pose("support")
    assert np.linalg.norm(np.asarray(record["T_ws_obj"])[:3, 3] - T_true[:3, 3]) < 0.005
    view = station.scene()
    assert [i for i, _ in view.placed] == ["support"] and view.heightmap is not None

    # the wrong object in the staging area: recorded, nothing moves, and the order holds for the
    # operator to take it away (the last object: resume ends the order)
    stage_object(world, "l_1", printed["l_1"], np.random.default_rng(1))
    tcp = station.arm.tcp_pose()
    with pytest.raises(
        StationFault, match=r"take 'l_1' out of the staging area, then resume \(the order ends\)"
    ) as held:
        station.perceive(1)
    assert held.value.record is not None and held.value.record["failure"] == "misidentified"
    assert "the order wants 'duck_1', the staging area holds 'l_1'" in station._detail
    assert np.allclose(station.arm.tcp_pose(), tcp, atol=1e-4)
    summary = station.summary()
    assert summary["mode"] == "real" and summary["objects_packed"] == 1 and not summary["end_to_end_success"]


@pytest.mark.parametrize(
    ("wanted", "other", "offsets", "held_for"),
    [
        # apart: the largest was picked and the other ignored; one left after a failed placement failed the next
        (
            "support",
            "duck_1",
            ((-0.05, -0.05), (0.07, 0.07)),
            r"2 objects in the staging area \(\d+ points at base "
            r"x \d+, y \d+ mm; \d+ points .*\): leave one object in the staging area",
        ),
        # side by side (l_1 is 90 mm long), one cluster: it was "unrecognised object", and l_1 was recorded failed
        (
            "l_1",
            "l_2",
            ((-0.045, 0.0), (0.045, 0.0)),
            r"the object in the staging area at base x \d+, y \d+ mm matches no catalog object and spans 1\d\d mm, "
            r"more than its best match '\w+' does .*and leave one object in the staging area",
        ),
    ],
    ids=["apart", "touching"],
)
def test_two_objects_in_the_staging_area_hold_the_order_until_one_is_taken_away(
    cell, printed, wanted, other, offsets, held_for
):
    world, station = cell
    station.begin([wanted, "vase_1"])
    c = np.asarray(station.config.layout.staging_center)
    for key, offset in zip((wanted, "left"), offsets, strict=True):
        obj = printed[wanted if key == wanted else other]
        T = np.eye(4)
        T[:2, 3] = c + offset - obj.mesh.bounds.mean(axis=0)[:2]
        T[2, 3] = -float(obj.mesh.vertices[:, 2].min()) + 0.002
        world.add_object(key, obj, T)
    world.step(600)
    with pytest.raises(StationFault, match=rf"^{held_for} \({wanted!r}\), then resume$") as held:
        station.perceive(0)
    assert held.value.record is None and station.placements == []  # nothing recorded: it is asked again
    world.remove_object("left")  # the operator clears the staging area and resumes
    assert station.perceive(0) is None and station._percept is not None
    assert wanted in station._percept.target.same_shape


def test_an_object_perception_failed_on_is_recorded_and_the_order_holds_to_take_it_away(cell, printed, monkeypatch):
    # it stayed in the staging area: the next perceive saw it again and failed the next object too
    world, station = cell
    station.begin(["duck_1", "support"])
    with pytest.raises(StationFault, match="nothing in the staging area"):
        station.perceive(0)  # connected and calibrated now
    seen = station.perception.perceive  # and a placed part not found again: said in the record only
    monkeypatch.setattr(station.perception, "perceive", lambda: dataclasses.replace(seen(), untracked=("vase_1",)))
    stage_object(world, "l_1", printed["l_1"], np.random.default_rng(1))
    with pytest.raises(
        StationFault,
        match=r"^misidentified: the order wants 'duck_1', the staging area holds 'l_1'; "
        r"take 'l_1' out of the staging area, put 'support' there, then resume$",
    ) as held:
        station.perceive(0)
    assert held.value.record is not None and held.value.record["failure"] == "misidentified"
    assert held.value.record["perceived_id"] == "l_1" and len(station.placements) == 1
    assert held.value.record["detail"].startswith("the cameras did not find placed vase_1 again")


def test_a_part_of_the_order_staged_out_of_turn_is_swapped_not_recorded(cell, printed):
    # "take 'support' out of the staging area, put 'support' there": and duck_1, still on the
    # bench, was recorded as failed
    world, station = cell
    station.begin(["duck_1", "support"])
    stage_object(world, "support", printed["support"], np.random.default_rng(0))
    with pytest.raises(
        StationFault,
        match=r"^misidentified: the order wants 'duck_1', the staging area holds 'support', which comes later in "
        r"this order; put 'duck_1' there instead, then resume$",
    ) as held:
        station.perceive(0)
    assert held.value.record is None and station.placements == []


def _support_planned(world, station, printed, order=("support",)) -> None:
    """Begin `order`, stage the support as the operator would, perceive and plan it."""
    station.begin(list(order))
    stage_object(world, "support", printed["support"], np.random.default_rng(0))
    assert station.perceive(0) is None and station.plan(0, 0, lambda p: None).feasible


@pytest.mark.slow
def test_a_knocked_camera_faults_the_station_and_resume_calibrates_again(cell, printed):
    world, station = cell
    station.begin(["support"])
    stage_object(world, "support", printed["support"], np.random.default_rng(0))
    assert station.perceive(0) is None
    d455 = station.cameras[1]
    knocked = d455.T_base_cam.copy()
    knocked[2, 3] -= 0.006  # slid down its post
    d455.move(knocked)
    with pytest.raises(StationFault, match=r"camera 'd455' has moved since it was calibrated: .* shifted [56]\.\d mm"):
        station.perceive(0)
    assert station.perceive(0) is None  # resumed: calibrated on the marker again, where it now is
    extrinsics = station.perception.extrinsics["d455"]
    assert np.linalg.norm(extrinsics[:3, 3] - knocked[:3, 3]) < 0.003


def test_perceive_zeroes_the_wrist_sensor_and_resume_asks_a_stopped_one_to_stream_again(sim_config, printed):
    # the box streams to the last client that asked: after `densepack check-hardware` (start,
    # then stop) every resume faulted on "stopped streaming" until the console restarted
    world = SimWorld(sim_config, seed=3)
    box = FakeNetFT(lambda i: (np.array([0.5, 0.0, 3.0]), np.zeros(3)), rate=500.0)  # the transducer's offset
    ft = NetFTSensor(NetFTConfig(host="127.0.0.1", port=box.port, http_port=0, rate=500.0, timeout=0.3))
    cameras = sim_cameras(world, sim_config, seed=3)
    station = RealStation(printed, sim_config, SimArm(world), SimGripper(world), ft, cameras, seed=3)
    check = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        station.begin(["support"])
        with pytest.raises(StationFault, match="nothing in the staging area"):
            station.perceive(0)  # connected, calibrated, streaming
        for command in (CMD_START_STREAMING, CMD_STOP):
            check.sendto(request(command), ("127.0.0.1", box.port))
        time.sleep(0.4)
        with pytest.raises(DeviceError, match="stopped streaming"):
            ft.read()
        with pytest.raises(StationFault, match="nothing in the staging area"):
            station.perceive(0)  # resumed: past the sensor
        assert np.allclose(ft.read().force, 0.0)  # and zeroed, the hand empty and still before the pick
    finally:
        check.close()
        station.close()
        box.close()
        world.close()


def test_a_reflex_faults_the_station_and_resume_recovers_the_arm(cell, printed, monkeypatch):
    world, station = cell
    _support_planned(world, station, printed)
    home = station.arm.tcp_pose()

    def reflex(*args, **kwargs):
        raise DeviceError("Panda at 127.0.0.1: cartesian_reflex (call recover() before the next motion)")

    monkeypatch.setattr(station.arm, "move_linear", reflex)
    with pytest.raises(StationFault, match=r"cartesian_reflex .*; check it \(densepack check-hardware\)"):
        station.execute(0, "pick")
    monkeypatch.undo()
    # the operator resumes: the arm is sent home with the hand open, and the object re-perceived
    assert station.perceive(0) is None
    assert np.allclose(station.arm.tcp_pose()[:3, 3], home[:3, 3], atol=0.003)
    assert station.gripper.width() > 0.07

    # the cameras die once the object is down: its record keeps the expected pose, named so
    assert station.plan(0, 0, lambda p: None).feasible

    def dead(*args, **kwargs):
        raise CameraFault("camera 'd455' gave no frame within 2.0 s")

    monkeypatch.setattr(station.perception, "locate", dead)
    for phase in PHASES:
        assert station.execute(0, phase) is None, station._detail
    record = station.verify(0, None)
    assert record["placed"] and record["failure"] is None
    assert "could not re-locate the released object (camera 'd455' gave no frame" in record["detail"]


def test_a_released_part_the_cameras_do_not_find_keeps_its_expected_pose_and_the_record_says_so_once(
    cell, printed, monkeypatch
):
    # locate returned its guess as if seen: a part that bounced out was recorded placed "as seen"
    world, station = cell
    _support_planned(world, station, printed)
    seen = station.perception.perceive
    monkeypatch.setattr(station.perception, "perceive", lambda: dataclasses.replace(seen(), untracked=("vase_1",)))
    assert station.perceive(0) is None and station.plan(0, 0, lambda p: None).feasible

    def gone(obj, T_base_guess):
        raise ObjectNotLocated(obj.id, (0.05, 0.1, 0.02))

    monkeypatch.setattr(station.perception, "locate", gone)
    for phase in PHASES:  # the push looks for it, and the verdict looks again
        assert station.execute(0, phase) is None, station._detail
    record = station.verify(0, None)
    assert record["placed"] and record["failure"] is None
    assert record["detail"].count("could not re-locate the released object (the cameras do not find 'support'") == 1
    assert "the cameras did not find placed vase_1 again" in record["detail"]


@pytest.mark.slow
def test_resume_after_a_reflex_in_the_descent_goes_straight_up_before_it_goes_home(cell, printed, monkeypatch):
    # the recovery opened the hand and went home by a joint move from where the reflex stopped
    # the arm, down in the packed container
    world, station = cell
    _support_planned(world, station, printed)
    assert station.execute(0, "pick") is None, station._detail
    arm, descend = station.arm, station.arm.move_linear

    def stopped_part_way(T, speed, guard=None):
        part_way = T.copy()
        part_way[2, 3] = (T[2, 3] + arm.tcp_pose()[2, 3]) / 2
        descend(part_way, speed)
        raise DeviceError("Panda at 127.0.0.1: cartesian_reflex (call recover() before the next motion)")

    monkeypatch.setattr(arm, "move_linear", stopped_part_way)
    with pytest.raises(StationFault, match="cartesian_reflex"):
        station.execute(0, "descend")
    monkeypatch.undo()
    stopped = arm.tcp_pose()
    motions: list[tuple[str, np.ndarray]] = []
    for name in ("move_linear", "move_to", "home"):
        original = getattr(arm, name)

        def spy(*args, _name=name, _original=original, **kwargs):
            motions.append((_name, arm.tcp_pose()))
            return _original(*args, **kwargs)

        monkeypatch.setattr(arm, name, spy)
    station.perceive(0)  # the operator resumes
    names = [n for n, _ in motions]
    assert "home" in names and names.index("home") >= 2
    # straight up from where it stopped, then home
    (first, at_first), (_, at_second) = motions[:2]
    assert first == "move_linear" and np.allclose(at_first[:3, 3], stopped[:3, 3], atol=1e-3)
    assert np.allclose(at_second[:2, 3], stopped[:2, 3], atol=2e-3) and at_second[2, 3] > stopped[2, 3] + 0.03


def test_backing_off_homes_where_a_straight_line_up_is_refused_only_outside_the_container(cell, monkeypatch):
    # the recovery faulted on every resume where the line up left the workspace box, though a
    # joint move home from outside the container sweeps through nothing (the simulator's rule)
    import robot.real.station as real
    from robot.base import UnreachablePoseError

    _, station = cell
    station.begin(["support"])
    for device in station.devices:
        device.connect()

    def refused(*args, **kwargs):
        raise UnreachablePoseError("Panda at 127.0.0.1: tcp position [0.9, 0.0, 0.8] is outside the workspace")

    homed = []
    home = station.arm.home
    monkeypatch.setattr(real, "retract", refused)
    monkeypatch.setattr(station.arm, "home", lambda speed: homed.append(speed) or home(speed))
    monkeypatch.setattr(real, "hand_in_container", lambda s: False)
    station._back_off()
    assert len(homed) == 1
    monkeypatch.setattr(real, "hand_in_container", lambda s: True)
    with pytest.raises(UnreachablePoseError, match="outside the workspace"):
        station._back_off()
    assert len(homed) == 1  # not homed from inside the container


def _reflex(*args, **kwargs):
    raise DeviceError("Panda at 127.0.0.1: cartesian_reflex (call recover() before the next motion)")


@pytest.mark.slow
def test_a_reflex_after_the_release_keeps_the_placement(cell, printed, monkeypatch):
    # the object is down when the push's reflex comes: the record was lost, and the resume asked
    # the operator to stage an object that lay in the container
    world, station = cell
    _support_planned(world, station, printed, ("support", "duck_1"))
    for phase in ("pick", "descend", "release"):
        assert station.execute(0, phase) is None, station._detail
    for motion in ("move_to", "move_linear", "home"):
        monkeypatch.setattr(station.arm, motion, _reflex)
    with pytest.raises(StationFault, match="cartesian_reflex") as fault:
        station.execute(0, "push")
    record = fault.value.record
    assert record is not None and record["placed"] and record["object_id"] == "support"
    assert record["detail"].startswith("released in the container, then: Panda at 127.0.0.1: cartesian_reflex")
    assert [i for i, _ in station.final] == ["support"] and len(station.placements) == 1
    assert station.scene().target == "support"  # the plan drawn is the support's, not duck_1's


@pytest.mark.slow
def test_a_reflex_while_backing_off_is_a_fault_not_a_silent_recovery(cell, printed, monkeypatch):
    # the hand's open after a missed grasp met a reflex: it was swallowed, and the next perceive
    # recovered the arm and moved it home with nobody looking
    from types import SimpleNamespace

    import robot.real.station as real

    world, station = cell
    _support_planned(world, station, printed)
    monkeypatch.setattr(real, "pick", lambda *a, **k: SimpleNamespace(holding=False))
    monkeypatch.setattr(station.gripper, "open", _reflex)
    with pytest.raises(StationFault, match=r"cartesian_reflex .*; check it"):
        station.execute(0, "pick")


def test_a_resumed_order_keeps_a_part_whose_placement_failed_after_its_release(cell, printed):
    # restore kept only the packed parts: an insertion abort lies in the container all the same,
    # and a resume that forgot it planned the next part as if its place were free
    from dataclasses import asdict

    from core.episode import make_placement
    from core.planner import PlanResult

    _, station = cell
    station.begin(["support", "duck_1", "vase_1"])
    T = np.eye(4)
    T[:3, 3] = (0.05, 0.08, 0.0)
    aborted = asdict(
        make_placement(
            printed["support"],
            PlanResult.unplanned("support", "cma"),
            "cma",
            T,
            "insertion abort",
            0.0,
            [],
            released=True,
        )
    )
    missed = asdict(
        make_placement(printed["duck_1"], PlanResult.unplanned("duck_1", "cma"), "cma", T, "grasp failure", 0.0, [])
    )
    station.restore([aborted, missed])
    assert [i for i, _ in station.final] == ["support"] and len(station.placements) == 2
    assert len(station.perception.placed) == 1  # C_k holds it where no camera sees


def test_the_carry_guard_of_the_real_station_allows_for_the_held_parts_mass(cell, printed, monkeypatch):
    # the carry guard was the plain 8 N for any part: a 2.9 kg one tripped it by its own inertia
    import robot.real.station as real

    world, station = cell
    _support_planned(world, station, printed)
    assert station.execute(0, "pick") is None, station._detail
    payloads: list[float] = []

    def stopped_at_once(st, goal, hang, payload=0.0):
        payloads.append(payload)
        return MotionResult(False, True, st.arm.tcp_pose(), 0.0)

    monkeypatch.setattr(real, "move_above", stopped_at_once)
    assert station.execute(0, "descend") == "approach collision"
    assert payloads == [printed["support"].mass]
    threshold = 8.0 + printed["support"].mass * 5.0
    assert station._detail == f"the wrist force guard stopped the carry (over {threshold:.1f} N)"


def test_a_real_descent_whose_guard_never_tripped_is_an_insertion_abort_with_no_contact_height(
    cell, printed, monkeypatch
):
    # recorded placed, with the height where the descent happened to end as its contact height
    import dataclasses

    import robot.real.station as real
    from robot.skills import NO_CONTACT

    world, station = cell
    _support_planned(world, station, printed)
    descend = real.guarded_descent
    gaps: list[float] = []

    def never_tripped(st, goal, gap=0.0):
        gaps.append(gap)
        return dataclasses.replace(descend(st, goal, gap), contact=False)

    monkeypatch.setattr(real, "guarded_descent", never_tripped)
    for phase in PHASES:
        assert station.execute(0, phase) is None, station._detail
    record = station.verify(0, None)
    assert record["failure"] == "insertion abort" and record["contact_height"] is None
    assert NO_CONTACT in record["detail"] and record["released"]
    assert len(gaps) == 1 and 0.0 <= gaps[0] < 0.01  # the support is planned on the floor


def test_a_part_the_cameras_see_outside_the_container_after_its_release_is_not_recorded_placed(
    cell, printed, monkeypatch
):
    # the record said placed while the summary's in/out rule left it out
    world, station = cell
    _support_planned(world, station, printed)
    for phase in PHASES:
        assert station.execute(0, phase) is None, station._detail
    seen = np.asarray(station._plan.T_ws_obj).copy()
    seen[0, 3] += 0.2  # over the wall, as the cameras report it
    monkeypatch.setattr(station, "_located", lambda k: seen)
    record = station.verify(0, None)
    assert record["failure"] == "post-release disturbance" and record["released"]
    assert re.search(r"support ended outside the container \(x \d+\.\.\d+, y .* mm, as seen\)", record["detail"])
    assert station.summary()["objects_packed"] == 0
