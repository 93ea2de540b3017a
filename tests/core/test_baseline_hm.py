import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from core.baseline_hm import hm_candidates, object_heightmaps, plan_hm
from core.geometry import transform_points
from core.heightmap import heightmap_from_points
from core.objective import Objective
from core.scene import build_body, build_container_state


def test_object_heightmaps():
    pts = np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.05], [0.012, 0.0, 0.02]])
    Hb, Ht, lo = object_heightmaps(pts, 0.01)
    assert Hb.shape == (2, 1)
    assert Hb[0, 0] == 0.01 and Ht[0, 0] == 0.05 and Hb[1, 0] == Ht[1, 0] == 0.02
    assert lo.tolist() == [0.0, 0.0]


def test_a_box_spanning_whole_cells_fills_that_many_and_no_more():
    # the points on a 70 mm box's far face made a 15th row of cells: HM took it for 75 mm
    import trimesh

    box = trimesh.creation.box((0.07, 0.04, 0.03))
    pts = np.vstack([box.vertices, trimesh.sample.sample_surface_even(box, 2000, seed=0)[0]])
    Hb, Ht, _ = object_heightmaps(pts, 0.005)
    assert Hb.shape == (14, 8) and not np.isnan(Hb).any()
    assert np.allclose(Ht - Hb, 0.03)  # every column, the last ones too, spans the box's height
    Hb, _, _ = object_heightmaps(pts + [0.0012, 0.0, 0.0], 0.005)  # where it lies does not matter
    assert Hb.shape == (14, 8)
    Hb, _, _ = object_heightmaps(np.array([[0.0, 0.0, 0.0]]), 0.005)  # a point is one cell
    assert Hb.shape == (1, 1)


def test_float_noise_does_not_add_a_cell(printed):
    # the printed L's float32 mesh spans 90 mm and 4 nm: HM counted 19 cells of 5 mm for it, and
    # Random 1's HM_High packed 61.7 % instead of 74.6 %
    pts = printed["l_2"].cloud
    span = np.ptp(pts[:, :2], axis=0)
    assert span[0] > 0.09 and span[0] - 0.09 < 1e-8  # the noise
    Hb, _, _ = object_heightmaps(pts, 0.005)
    assert Hb.shape == (18, 8) and not np.isnan(Hb[-1]).all()  # the last row holds the far face
    stretched = pts.copy()
    lo = pts[:, 0].min()
    stretched[:, 0] = lo + (pts[:, 0] - lo) * (0.090002 / span[0])
    assert object_heightmaps(stretched, 0.005)[0].shape == (19, 8)  # two microns over is a cell more


def test_hm_puts_a_box_flush_in_the_corner(printed, config):
    obj = printed["support"]
    state = build_container_state(np.zeros((0, 3)), config)
    x, z, score = hm_candidates(obj.cloud, state, config, config.hm.high)
    assert len(x) > 0 and len(x) == len(z) == len(score)
    best = int(np.argmin(score))
    T = np.eye(4)
    c, s = np.cos(x[best, 4]), np.sin(x[best, 4])
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = (x[best, 0], x[best, 1], z[best])
    pts = transform_points(T, obj.cloud)
    assert pts.min(axis=0) == pytest.approx([0, 0, 0], abs=1e-6)  # flush against both walls and the floor


def test_hm_with_the_gripper_filter_keeps_clear_of_walls_and_stays_low(printed, config):
    obj = printed["support"]
    placed = transform_points(np.eye(4), printed["l_1"].cloud) + [0.0, 0.2, 0.0]
    state = build_container_state(placed, config)
    objective = Objective(build_body(obj, config), state, config)
    res = plan_hm(objective, obj.id, obj.cloud, state, config, config.hm.low, "hm-low")
    assert res.feasible
    pts = transform_points(res.T_ws_obj, obj.cloud)
    assert pts[:, 2].min() == pytest.approx(0.0, abs=1e-6)  # on the floor, not on the L
    assert np.degrees(res.tilt) < 1e-3


def test_hm_grounds_on_the_heightmap(printed, config):
    obj = printed["l_1"]
    slab = np.c_[np.random.default_rng(0).uniform(0, 0.1524, (20000, 2)) * [1, 2], np.full(20000, 0.02)]
    state = build_container_state(slab, config)
    h = heightmap_from_points(slab, config.container.inner[:2], config.hm.low.cell)
    assert h.max() == pytest.approx(0.02)
    x, z, _ = hm_candidates(obj.cloud, state, config, config.hm.low)
    assert z == pytest.approx(np.full(len(z), 0.02), abs=1e-6)
    objective = Objective(build_body(obj, config), state, config)
    # the planners' own grounding, not HM's z handed back: both read the slab's top
    ev = objective.evaluate(torch.as_tensor(x[:4], dtype=torch.float32))
    assert ev.z.numpy() == pytest.approx(z[:4], abs=1e-6)


def test_hm_takes_its_next_filtered_candidate_where_the_station_refuses_the_best(printed, config):
    obj = printed["support"]
    state = build_container_state(np.zeros((0, 3)), config)
    objective = Objective(build_body(obj, config), state, config)
    best = plan_hm(objective, obj.id, obj.cloud, state, config, config.hm.low, "hm-low")
    D = config.container.inner[1]
    y = best.T_ws_obj[1, 3]

    def not_there(T):  # refuse everything within 2 cm of the best pose's y
        return bool(abs(T[1, 3] - y) > 0.02)

    res = plan_hm(objective, obj.id, obj.cloud, state, config, config.hm.low, "hm-low", not_there)
    assert res.feasible and res.reachable and res.rejected >= 1
    assert abs(res.T_ws_obj[1, 3] - y) > 0.02
    pts = transform_points(res.T_ws_obj, obj.cloud)
    assert pts[:, 2].min() == pytest.approx(0.0, abs=1e-6) and pts[:, 1].max() < D  # still HM's drop, inside
    assert res.score >= best.score
    never = plan_hm(objective, obj.id, obj.cloud, state, config, config.hm.low, "hm-low", lambda T: False)
    assert never.feasible and not never.reachable and never.rejected >= 1
    assert np.array_equal(never.T_ws_obj, best.T_ws_obj)


def test_hm_places_a_box_whose_mesh_origin_lies_off_it_where_it_places_the_centred_box(
    printed, off_origin_support, config
):
    # HM places the mesh origin on its grid; the objective's x, y place the body's search point
    state = build_container_state(np.zeros((0, 3)), config)
    placed = {}
    for name, obj in (("centred", printed["support"]), ("off", off_origin_support["support"])):
        objective = Objective(build_body(obj, config), state, config)
        res = plan_hm(objective, obj.id, obj.cloud, state, config, config.hm.high, "hm-high")
        assert res.feasible and np.degrees(res.tilt) < 1e-3, name
        placed[name] = (res.score, transform_points(res.T_ws_obj, obj.cloud).min(axis=0))
    assert off_origin_support["support"].mesh.bounds[0][0] > 0.2
    assert placed["off"][0] == pytest.approx(placed["centred"][0], rel=1e-4)
    assert placed["off"][1] == pytest.approx(placed["centred"][1], abs=1e-5)


def test_hm_sets_a_part_grasped_as_it_rests_down_in_that_rest(ycb, config):
    # the YCB banana's grasp comes down 12 deg off its mesh's -z (it rests rolled on its arc):
    # HM's yaws turn it about the vertical with that approach held straight down
    obj = ycb["banana"]
    state = build_container_state(np.zeros((0, 3)), config)
    objective = Objective(build_body(obj, config), state, config)
    x, z, _ = hm_candidates(obj.cloud, state, config, config.hm.high, objective.body.search_point, obj.rest)
    R = Rotation.from_rotvec(x[:, 2:]).as_matrix()
    assert np.abs(R @ obj.grasp.T_obj_tcp[:3, 2] - [0, 0, -1]).max() < 1e-9
    assert len(np.unique(np.round(x[:, 2:], 9), axis=0)) >= 4  # at every yaw where it fits
    lowest = np.einsum("kij,nj->kni", R, obj.cloud)[:, :, 2].min(axis=1) + z
    assert lowest == pytest.approx(np.zeros(len(z)), abs=1e-6)  # each on the floor
    res = plan_hm(objective, obj.id, obj.cloud, state, config, config.hm.high, "hm-high")
    assert res.feasible and np.degrees(res.tilt) < 1e-3
