"""A part the hand has turned: the pads still press it along the jaw axis, the fingers open to
the release width and the retract leaves the part where it was set down."""

from __future__ import annotations

import numpy as np

from core.geometry import xyz_rpy_to_matrix
from core.gripper import FinRayGripper
from robot.skills import at_height, pick, release, retract
from tests.robot.conftest import place_in_container


def _yawed(T: np.ndarray, angle: float) -> np.ndarray:
    """T turned by `angle` about the base's vertical through its own origin."""
    out = T.copy()
    out[:3, :3] = xyz_rpy_to_matrix((0.0, 0.0, 0.0), (0.0, 0.0, angle))[:3, :3] @ T[:3, :3]
    return out


def _loaded_normals_off_the_jaw_axis(world, key: str) -> list[float]:
    """Angles (deg) between the jaw axis and the normals of the pad contacts that press the part."""
    R_tcp = world.tcp_pose()[:3, :3]
    body = world.objects[key].body
    off = []
    for c in world.p.getContactPoints(bodyA=body, bodyB=world.robot):
        if c[9] > 1.0:  # N
            n = R_tcp.T @ np.asarray(c[7])
            off.append(float(np.degrees(np.arccos(min(1.0, abs(n[1]))))))
    return off


def test_a_part_turned_half_round_in_the_hand_is_pressed_along_the_jaws_and_let_go(station, printed):
    # oracle seed 5: l_2 was carried through a 174 deg turn of the hand. Friction anchors had kept
    # the grasp's contact normals fixed in the world, so at the release they pointed out of the
    # jaws: the fingers stalled 1 mm short, pressing it with 24 N each, and the retract lifted it
    episode, station = station, station.station
    obj = printed["l_1"]
    T_ws = place_in_container(episode, "l_1", obj, (0.076, 0.152))
    world, ex = episode.world, station.config.execution
    T_tcp = world.T_base_ws @ T_ws @ obj.grasp.T_obj_tcp
    assert pick(station, T_tcp, obj.grasp.width).holding
    assert max(_loaded_normals_off_the_jaw_axis(world, "l_1")) < 5.0
    turned = _yawed(T_tcp, np.radians(174.0))
    station.arm.move_to(at_height(turned, T_tcp[2, 3] + ex.lift_height), ex.joint_speed)
    off = _loaded_normals_off_the_jaw_axis(world, "l_1")
    assert len(off) >= 2 and max(off) < 15.0  # before: a 24 N contact 45 deg off, turned with the world
    station.arm.move_linear(at_height(turned, T_tcp[2, 3] + 0.001), ex.descent_speed)
    z_down = world.object_pose("l_1")[2, 3]
    release(station, obj.grasp.width)
    target = FinRayGripper(station.config.gripper).release_width(obj.grasp.width, ex.release_opening)
    assert station.gripper.width() > target - 0.3e-3  # the jaws opened as commanded
    assert not _loaded_normals_off_the_jaw_axis(world, "l_1")  # nothing presses it any more
    retract(station)
    world.step(120)
    assert world.object_pose("l_1")[2, 3] - z_down < 2e-3  # still on the floor, not carried off
