import numpy as np
import pytest
from scipy.spatial import ConvexHull

from core.gripper import FinRayGripper
from core.scene import build_body, extreme_points, prism_cloud, support_gap


def test_prism_covers_the_object_and_fills_the_l_concavity(printed):
    cloud = printed["l_1"].cloud
    prism = prism_cloud(cloud, 0.004)
    assert np.all(prism.min(axis=0) <= cloud.min(axis=0) + 1e-9)
    assert np.all(prism.max(axis=0) >= cloud.max(axis=0) - 1e-9)
    # the L's prism is its full bounding block (90 x 40 x 56 mm): about twice the L itself
    assert ConvexHull(prism).volume == pytest.approx(float(np.prod(printed["l_1"].extents)), rel=0.08)
    assert ConvexHull(prism).volume > 1.8 * printed["l_1"].volume


def test_extreme_points_keep_the_support_function(printed):
    cloud = printed["duck_1"].cloud
    hull = cloud[ConvexHull(cloud).vertices]
    few = extreme_points(hull, 256)
    assert len(few) < len(hull)
    assert support_gap(hull, few) < 0.001


def test_body_variants(printed, config):
    obj = printed["duck_1"]
    full = build_body(obj, config)
    bare = build_body(obj, config, with_gripper=False)
    prism = build_body(obj, config, prism=True)
    assert len(full.grip_centers) > 0 and len(bare.grip_centers) == 0 and len(bare.grip_hull) == 0
    assert np.all(full.obj_radii >= 0) and full.obj_radii.max() < 0.015
    # the approach axis is the grasp's tcp z, pointing down for a top-down grasp
    assert full.approach == pytest.approx([0, 0, -1])
    assert prism.obj_tree.points[:, 2].min() == pytest.approx(obj.cloud[:, 2].min())


def test_the_planning_body_keeps_room_for_the_fingers_to_open_at_release(printed, config):
    """The gripper in the composite body stands at the release width, so the planner leaves each
    finger room to open by half the release opening (letting go never presses it into a neighbour)."""
    obj = printed["l_1"]
    opening = config.execution.release_opening
    assert opening > 0
    closed = config.model_copy(update={"execution": config.execution.model_copy(update={"release_opening": 0.0})})
    G = obj.grasp.T_obj_tcp

    fingers_from = FinRayGripper(config.gripper).finger_base_z + 0.005  # tcp z below the palm

    def jaw_reach(body) -> float:  # the fingers' outer surface from the tcp along the jaw axis, metres
        local = (body.grip_centers - G[:3, 3]) @ G[:3, :3]
        finger = local[:, 2] > fingers_from
        return float(np.max(np.abs(local[finger, 1]) + body.grip_radii[finger]))

    def pad_gap(body) -> float:  # the pads' inner faces: the corners nearest the jaw axis' middle
        return float(np.min(np.abs((body.grip_hull - G[:3, 3]) @ G[:3, 1])))

    wide, tight = build_body(obj, config), build_body(obj, closed)
    assert pad_gap(wide) - pad_gap(tight) == pytest.approx(opening / 2, abs=1e-6)
    assert jaw_reach(wide) - jaw_reach(tight) == pytest.approx(opening / 2, abs=1.5e-3)  # the sphere tree follows
