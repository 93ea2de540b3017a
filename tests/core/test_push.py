import numpy as np
import pytest

from core.geometry import transform_points
from core.push import consolidate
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
    # a tall vase right behind it blocks the corridor
    x = 0.07
    behind = transform_points(pose(x + hi[0] + 0.031 + 0.004, 0.2), printed["vase_1"].cloud)
    _, out = consolidate(body, pose(x, 0.2), build_container_state(behind, config), config)
    assert (out[0].done, out[0].reason) == (False, "corridor occupied")
