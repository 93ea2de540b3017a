import numpy as np
import pytest

from core.episode import without_stability_rule
from core.geometry import transform_points
from core.push import consolidate, pusher_depth
from core.scene import build_body, build_container_state


def pose(x, y, z=0.0):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


@pytest.fixture(scope="module")
def duck(printed, config):
    return printed["duck_1"], build_body(printed["duck_1"], config, with_gripper=False)


def extent(obj, T):
    p = transform_points(T, obj.cloud)
    return p.min(axis=0), p.max(axis=0)


def test_free_object_slides_to_both_walls(duck, config):
    obj, body = duck
    state = build_container_state(np.zeros((0, 3)), config)
    T, out = consolidate(body, pose(0.07, 0.18), state, config)
    lo, _ = extent(obj, T)
    assert [o.reason for o in out] == ["pushed", "pushed"]
    assert lo[0] == pytest.approx(0.0, abs=config.push.step + 1e-3)
    assert lo[1] == pytest.approx(0.0, abs=config.push.step + 1e-3)
    assert out[0].distance == pytest.approx(0.07 - (0.07 - extent(obj, pose(0.07, 0.18))[0][0]), abs=0.002)


def test_push_stops_against_a_placed_object(printed, duck, config):
    obj, body = duck
    vase = printed["vase_1"]
    state = build_container_state(transform_points(pose(0.05, 0.05), vase.cloud), config)
    T, out = consolidate(body, pose(0.05, 0.2), state, config)
    assert out[1].axis == "y" and out[1].done
    lo, _ = extent(obj, T)
    vase_top_y = transform_points(pose(0.05, 0.05), vase.cloud)[:, 1].max()
    # it stopped at the vase, within the contact skin and a step, not at the wall
    assert vase_top_y - 0.004 < lo[1] < vase_top_y + 0.006


def test_skip_rules(printed, duck, config):
    obj, body = duck
    empty = build_container_state(np.zeros((0, 3)), config)
    lo, hi = extent(obj, pose(0, 0))
    # already at the origin wall in x
    _, out = consolidate(body, pose(-lo[0] + 0.001, 0.2), empty, config)
    assert (out[0].done, out[0].reason) == (False, "at origin wall")
    # against the far wall: the gripper cannot stand behind it
    W = config.container.inner[0]
    _, out = consolidate(body, pose(W - hi[0] - 0.005, 0.2), empty, config)
    assert (out[0].done, out[0].reason) == (False, "gripper start outside container")
    # 24 mm from the far wall: the finger, 6 to 28 mm behind the object, would land on the wall
    # (a 20 mm footprint let it push; in physics the finger came down on the wall top)
    assert pusher_depth(config) == pytest.approx(0.028)
    _, out = consolidate(body, pose(W - hi[0] - 0.024, 0.2), empty, config)
    assert (out[0].done, out[0].reason) == (False, "gripper start outside container")
    _, out = consolidate(body, pose(W - hi[0] - 0.030, 0.2), empty, config)
    assert out[0].reason == "pushed"
    # a tall vase right behind it blocks the corridor
    x = 0.07
    behind = transform_points(pose(x + hi[0] + 0.031 + 0.004, 0.2), printed["vase_1"].cloud)
    _, out = consolidate(body, pose(x, 0.2), build_container_state(behind, config), config)
    assert (out[0].done, out[0].reason) == (False, "corridor occupied")


def test_push_keeps_an_object_on_its_support(printed, config):
    """An object resting on another one slides no further than it stays supported there: the
    push would otherwise slide it off the support's edge (and in physics it falls)."""
    support, vase = printed["support"], printed["vase_1"]
    body = build_body(vase, config, with_gripper=False)
    # the support lies flat with its near edge 60 mm from the origin wall, nothing else around
    T_support = pose(0.0, 0.0)
    T_support[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    s_lo = transform_points(T_support, support.cloud).min(axis=0)
    T_support[:3, 3] = [0.060 - s_lo[0], 0.010 - s_lo[1], -s_lo[2]]
    under = transform_points(T_support, support.cloud)
    state = build_container_state(under, config)
    top, edge = float(under[:, 2].max()), float(under[:, 0].min())
    v_lo, v_hi = extent(vase, pose(0, 0))
    centre = -(v_lo + v_hi) / 2
    # the vase stands on the support, its centre 15 mm inside the near edge (12 mm above it,
    # clear of the bulge of the support's large flat-face leaf spheres, as a plan would hover)
    T = pose(edge + 0.015 + centre[0], 0.08 + centre[1], top - v_lo[2] + 0.012)
    T2, out = consolidate(body, T, state, config)
    assert out[0].axis == "x" and out[0].done
    moved = T[0, 3] - T2[0, 3]
    # it stops with its centre still the stability margin inside the edge, not at the wall
    assert 0.0 < moved <= 0.015 - config.objective.stability_margin + config.push.step
    assert T2[2, 3] == pytest.approx(top - v_lo[2], abs=1e-3)  # it rests on the support, not the floor
    # without the stability rule the same push slides it off toward the wall (the old behaviour)
    off = without_stability_rule(config)
    T3, _ = consolidate(body, T, state, off)
    assert T[0, 3] - T3[0, 3] > 0.03


def test_a_push_to_the_origin_walls_ends_with_the_whole_cloud_inside(ycb, config):
    # the wall distance came from the hull's 256-point subset: at some poses it misses the lowest
    # point by over a millimetre, and a banana pushed into the corner ended 1.2 mm through the wall
    from scipy.spatial.transform import Rotation

    banana = ycb["banana"]
    body = build_body(banana, config, with_gripper=False)
    empty = build_container_state(np.zeros((0, 3)), config)
    missed = 0
    for R in Rotation.random(1000, random_state=3).as_matrix():
        T = np.eye(4)
        T[:3, :3] = R
        cloud = transform_points(T, banana.cloud)
        gap = (body.obj_hull @ R.T)[:, 0].min() - cloud[:, 0].min()
        if gap < 0.001:
            continue  # the hull subset holds the lowest point (within the tolerance)
        missed += 1
        T[:3, 3] = [0.02 - cloud[:, 0].min(), 0.05 - cloud[:, 1].min(), -cloud[:, 2].min()]
        T_pushed, pushes = consolidate(body, T, empty, config)
        ended = transform_points(T_pushed, banana.cloud)
        assert ended[:, :2].min() >= -1e-9, (pushes, ended[:, :2].min(axis=0))  # the walls x = 0 and y = 0
    assert missed >= 3  # the poses the subset misses were tried
