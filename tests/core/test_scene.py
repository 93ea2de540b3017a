import numpy as np
import pytest
from scipy.spatial import ConvexHull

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
