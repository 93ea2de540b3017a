from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from core.catalog import top_down_grasp
from core.geometry import transform_points
from core.gripper import FinRayGripper
from core.objective import TERMS, Evaluation, Objective
from core.planner import MAX_OFFERED, distinct_offers, finish, first_accepted, plan_cma, scan_starts, search_scale
from core.scene import build_body, build_container_state


class ToyObjective:
    """A quadratic bowl with a known optimum, behind the Objective interface."""

    def __init__(self, config, target):
        self.config = config
        self.use_orientation = False
        self.weights = dict.fromkeys(TERMS, 1.0)
        self.target = torch.tensor(target, dtype=torch.float32)
        self.scale = torch.tensor(search_scale(config)[1], dtype=torch.float32)
        self.calls = []
        self.body = SimpleNamespace(rest=np.eye(3))  # a part that stands as its mesh is given

    def evaluate(self, x, z=None):
        self.calls.append(len(x))
        f = (((x - self.target) / self.scale) ** 2).sum(1)
        zero = torch.zeros(len(x))
        return Evaluation(f, dict.fromkeys(TERMS, f), zero, zero, zero, zero)

    def pose_matrices(self, x, z=None):
        return np.tile(np.eye(4), (len(x), 1, 1))

    def exact_z(self, x):
        return torch.zeros(len(x))

    def is_feasible(self, ev):
        return ev.feasible(self.config.objective.feasible_tolerance, None)

    def weighted_terms(self, ev, index=0):
        return {k: float(ev.terms[k][index]) for k in TERMS}


def test_cma_finds_a_known_optimum(config):
    # the toy's scores are tiny, so the score-unit stopping tolerances are switched off:
    # this runs the paper's rule alone (patience 50, at most 200 generations)
    config = config.model_copy(update={"cma": config.cma.model_copy(update={"tol_fun": 0.0, "improvement_tol": 0.0})})
    target = [0.03, 0.2, 0.1, -0.1, 1.0]
    toy = ToyObjective(config, target)
    res = plan_cma(toy, "toy", config, seed=3)
    assert res.x == pytest.approx(target, abs=1e-4)
    assert res.score < 1e-8
    # every generation scores all running restarts in one batched call
    search, final = toy.calls[:-1], toy.calls[-1]
    assert max(search) == config.cma.restarts * config.cma.population
    assert all(c % config.cma.population == 0 for c in search)
    assert final == 1  # the chosen pose, scored once more for its breakdown
    assert res.generations <= config.cma.max_generations and len(res.history) == res.generations
    assert all(b >= a for a, b in zip(res.history[1:], res.history, strict=False))  # best never worsens


def test_cma_is_seeded_and_reproducible(config):
    a = plan_cma(ToyObjective(config, [0.05, 0.1, 0, 0, 0]), "t", config, seed=7)
    b = plan_cma(ToyObjective(config, [0.05, 0.1, 0, 0, 0]), "t", config, seed=7)
    c = plan_cma(ToyObjective(config, [0.05, 0.1, 0, 0, 0]), "t", config, seed=8)
    assert np.array_equal(a.x, b.x) and a.history == b.history
    assert a.history != c.history


def test_first_object_lands_upright_inside_and_near_the_origin(printed, config, device):
    # on --device cuda this is the whole search and its finish on the GPU (cpu x in, numpy out)
    obj = printed["duck_1"]
    state = build_container_state(np.zeros((0, 3)), config, device=device)
    objective = Objective(build_body(obj, config, device=device), state, config, device=device)
    res = plan_cma(objective, obj.id, config, seed=0)
    assert res.feasible and res.max_penetration < 1e-6 and res.max_overflow < 1e-6
    assert np.degrees(res.tilt) < 10
    pts = res.T_ws_obj[:3, :3] @ obj.cloud.T + res.T_ws_obj[:3, 3:4]
    assert pts[2].min() == pytest.approx(0.0, abs=1e-3)  # grounded on the floor
    # the frontier pulls the first object toward the workspace origin
    assert pts[0].min() < 0.03 and pts[1].min() < 0.03
    assert set(res.terms) == set(TERMS)
    assert res.terms["orientation_cone"] == 0


def _placing_the_origin_at(objective, pose):
    """The search vector that puts the mesh origin at pose's x, y (the banana's search point lies
    off its origin, 47 mm beyond its end)."""
    x = np.array(pose, dtype=np.float64)
    x[:2] += (Rotation.from_rotvec(x[2:]).as_matrix() @ objective.body.search_point)[:2]
    return x


def test_a_chosen_tilted_pose_rests_on_its_lowest_point(ycb, config):
    # the banana tilted as a YCB run chose it: the search's hull subset misses its lowest point;
    # held as it was then, from straight above its mesh frame (since, it is grasped as it rests)
    obj = ycb["banana"]
    obj = replace(obj, grasp=top_down_grasp(obj.mesh, obj.cloud, FinRayGripper(config.gripper), "banana"))
    state = build_container_state(np.zeros((0, 3)), config)
    objective = Objective(build_body(obj, config), state, config)
    x = _placing_the_origin_at(objective, [0.059, 0.3048, 0.0494, -0.0741, -1.2861])
    xt = torch.as_tensor(x[None], dtype=torch.float32)

    def lowest(T):
        return float((T[:3, :3] @ obj.cloud.T + T[:3, 3:4])[2].min())

    with torch.inference_mode():
        searched = objective.pose_matrices(xt)[0]
    assert lowest(searched) < -0.001  # what the batched grounding alone gives: 1 mm into the floor
    res = finish(objective, obj.id, "cma", x, 0.0, 1, 1)
    assert lowest(res.T_ws_obj) == pytest.approx(0.0, abs=1e-4)
    assert res.z == pytest.approx(res.T_ws_obj[2, 3])
    assert np.allclose(res.T_ws_obj[:3], searched[:3] + np.c_[np.zeros((3, 3)), [0, 0, res.z - searched[2, 3]]])
    assert 0 < res.z - searched[2, 3] <= objective.hull_margin  # lifted, by no more than the subset can miss
    assert res.max_penetration == 0 and res.max_overflow == 0


def test_under_the_per_cell_rule_a_chosen_pose_clears_every_cell_under_its_cloud(ycb, config):
    per_cell = config.model_copy(update={"heightmap": config.heightmap.model_copy(update={"grounding": "per_cell"})})
    obj = ycb["banana"]
    # a 30 mm step under the left of the container: the tilted banana straddles it
    D = config.container.inner[1]
    xs, ys = np.meshgrid(np.arange(0.0, 0.06, 0.004), np.arange(0.0, D, 0.004))
    step = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.03)])
    state = build_container_state(step, per_cell)
    objective = Objective(build_body(obj, per_cell), state, per_cell)
    h, cell = state.heightmap, per_cell.heightmap.cell
    x = _placing_the_origin_at(objective, [0.059, 0.2, 0.0494, -0.0741, -1.2861])
    res = finish(objective, obj.id, "cma", x, 0.0, 1, 1)
    p = res.T_ws_obj[:3, :3] @ obj.cloud.T + res.T_ws_obj[:3, 3:4]
    ix = np.clip((p[0] / cell).astype(int), 0, h.shape[0] - 1)
    iy = np.clip((p[1] / cell).astype(int), 0, h.shape[1] - 1)
    clearance = p[2] - h[ix, iy]
    assert clearance.min() == pytest.approx(0.0, abs=1e-4)  # rests on its lowest point, nowhere below a cell


class SlotObjective(ToyObjective):
    """A broad shallow basin and, off to one side, a narrow deep one: a tight slot in x, y."""

    BROAD, SLOT = (-0.3, 0.3), (0.7, -0.8)

    def evaluate(self, x, z=None):
        self.calls.append(len(x))
        centre, scale = (torch.tensor(v, dtype=torch.float32) for v in search_scale(self.config))
        u = (x - centre) / scale
        broad = torch.exp(-((u[:, :2] - torch.tensor(self.BROAD)) ** 2).sum(1) / (2 * 0.5**2))
        slot = torch.exp(-((u[:, :2] - torch.tensor(self.SLOT)) ** 2).sum(1) / (2 * 0.06**2))
        f = 2.0 - broad - 2.0 * slot + 0.1 * (u[:, 2:] ** 2).sum(1)
        zero = torch.zeros(len(x))
        return Evaluation(f, dict.fromkeys(TERMS, f), zero, zero, zero, zero)


def _with_start(config, start):
    return config.model_copy(update={"cma": config.cma.model_copy(update={"start": start})})


def test_scan_starts_are_the_grids_best_mutually_distinct_poses(config):
    toy = SlotObjective(config, [0.0] * 5)
    starts, scanned = scan_starts(toy, config)
    nx, ny, nyaw = config.cma.scan_grid
    assert scanned == nx * ny * nyaw and len(starts) == config.cma.restarts
    # the first start is the grid's best pose: the grid point nearest the slot
    assert np.abs(starts[0][:2] - SlotObjective.SLOT).max() < 1.0 / min(nx, ny)
    assert all(np.all(s[2:4] == 0) for s in starts)  # upright
    for i, a in enumerate(starts):
        for b in starts[i + 1 :]:
            assert np.abs(a[:2] - b[:2]).max() > 0.25 or min(abs(a[4] - b[4]), 2 - abs(a[4] - b[4])) > 0.3


class OneGoodYaw(ToyObjective):
    """Best at one spot with the yaw at half a turn: the next-best poses are the yaws either side."""

    def evaluate(self, x, z=None):
        centre, scale = (torch.tensor(v, dtype=torch.float32) for v in search_scale(self.config))
        u = (x - centre) / scale
        off = torch.remainder(u[:, 4], 2.0) - 1.0  # 0 at u = +-1 (yaw +-180 degrees)
        f = 1e3 * (u[:, :2] ** 2).sum(1) + off.abs()
        zero = torch.zeros(len(x))
        return Evaluation(f, dict.fromkeys(TERMS, f), zero, zero, zero, zero)


def test_a_part_grasped_as_it_rests_starts_and_ends_in_that_rest(ycb, config):
    # the YCB banana's grasp comes down 12 deg off its mesh's -z: its upright is its rest pose
    obj = ycb["banana"]
    state = build_container_state(np.zeros((0, 3)), config)
    objective = Objective(build_body(obj, config), state, config)
    starts, _ = scan_starts(objective, config)
    centre, scale = search_scale(config)
    for u in starts:
        R = Rotation.from_rotvec(centre[2:] + u[2:] * scale[2:]).as_matrix()
        assert R @ obj.grasp.T_obj_tcp[:3, 2] == pytest.approx([0, 0, -1], abs=1e-6)
    res = plan_cma(objective, obj.id, config, seed=0)
    assert res.feasible and np.degrees(res.tilt) < 3


def test_scan_starts_see_that_yaw_wraps_around(config):
    # -180 and +135 degrees (u -1 and 0.75) lie 45 degrees apart: they were taken as distinct
    starts, _ = scan_starts(OneGoodYaw(config, [0.0] * 5), config)
    yaws = sorted(round(float(s[4]) * 180) for s in starts)
    assert all(np.abs(s[:2]).max() < 0.1 for s in starts)  # all at the one spot
    assert yaws == [-180, -90, 90], yaws  # 90 degrees apart, not -180, +135 and -90


def test_a_scan_start_finds_the_tight_slot_that_random_starts_miss(config):
    # the slot's basin bottoms out near 0, the broad one at 1.0
    def scores(start):
        cfg = _with_start(config, start)
        return [plan_cma(SlotObjective(cfg, [0.0] * 5), "t", cfg, seed=s).score for s in range(6)]

    scan, rand = scores("scan"), scores("random")
    assert max(scan) < 0.2
    # the paper's random means with sigma0 = 1 settle in the broad basin for most seeds
    assert sum(r > 0.9 for r in rand) >= 4


def _turn(a, b):
    return float(np.linalg.norm(Rotation.from_matrix(a[:3, :3] @ b[:3, :3].T).as_rotvec()))


def test_a_pose_the_station_refuses_gives_way_to_the_searchs_next_best_distinct_one(printed, config):
    # the station's check (the arm's reach, in robot/) as a rule this test can see: a wrist that
    # cannot hold the rotation the search would choose, nor any within 0.4 rad of it
    obj = printed["duck_1"]
    state = build_container_state(np.zeros((0, 3)), config)
    objective = Objective(build_body(obj, config), state, config)
    free = plan_cma(objective, obj.id, config, seed=0)
    assert free.rejected == 0 and free.reachable
    offered = []

    def other_turn(T):
        offered.append(T.copy())
        return _turn(T, free.T_ws_obj) > 0.4

    res = plan_cma(objective, obj.id, config, seed=0, accept=other_turn)
    assert res.feasible and res.reachable and res.rejected == len(offered) - 1 >= 1
    assert np.array_equal(offered[0], free.T_ws_obj)  # the search's own choice is offered first
    assert np.array_equal(offered[-1], res.T_ws_obj) and _turn(res.T_ws_obj, free.T_ws_obj) > 0.4
    assert res.score >= free.score and res.generations == free.generations
    pts = transform_points(res.T_ws_obj, obj.cloud)
    assert pts[:, 2].min() == pytest.approx(0.0, abs=1e-3)  # re-grounded: on the floor
    assert pts[:, 0].min() < 0.03 and pts[:, 1].min() < 0.03  # still near the origin corner
    # the poses offered are distinct: each 1 cm or 0.25 rad of rotation from the others
    for i, a in enumerate(offered):
        for b in offered[:i]:
            assert np.abs(a[:2, 3] - b[:2, 3]).max() > 0.01 or _turn(a, b) > 0.25


def test_a_fallback_a_whole_turn_from_the_choice_is_the_same_pose_and_not_offered_again(printed, config):
    obj = printed["duck_1"]
    state = build_container_state(np.zeros((0, 3)), config)
    objective = Objective(build_body(obj, config), state, config)
    chosen = plan_cma(objective, obj.id, config, seed=0)
    r = chosen.x[2:].astype(np.float64)
    same = chosen.x.astype(np.float64).copy()
    same[2:] = r * (1.0 - 2.0 * np.pi / np.linalg.norm(r))  # the same rotation, its vector a turn away
    assert np.linalg.norm(same[2:] - r) > 6.0
    moved = chosen.x.astype(np.float64).copy()
    moved[:2] += 0.03
    offered = []

    def refuse_the_first(T):
        offered.append(T.copy())
        return len(offered) > 1

    res = first_accepted(chosen, distinct_offers(objective, chosen, [(same, None), (moved, None)]), refuse_the_first)
    assert res.reachable and res.rejected == 1 and len(offered) == 2
    assert res.x[:2] == pytest.approx(moved[:2], abs=1e-6)  # `same` was passed over
    assert res.search_rank == 1  # the first distinct fallback


def test_a_plan_the_station_refuses_everywhere_is_marked_unreachable(printed, config):
    obj = printed["duck_1"]
    state = build_container_state(np.zeros((0, 3)), config)
    objective = Objective(build_body(obj, config), state, config)
    free = plan_cma(objective, obj.id, config, seed=0)
    calls = []
    res = plan_cma(objective, obj.id, config, seed=0, accept=lambda T: calls.append(T) is not None)
    assert res.feasible and not res.reachable
    assert res.rejected == len(calls) == MAX_OFFERED
    assert np.array_equal(res.T_ws_obj, free.T_ws_obj)  # the record shows the search's choice
    assert res.summary()["reachable"] is False and res.summary()["rejected_unreachable"] == MAX_OFFERED


def test_the_search_point_is_the_origin_on_the_body_and_the_nearest_body_point_off_it(
    printed, off_origin_support, config
):
    assert not build_body(printed["support"], config).search_point.any()
    obj = off_origin_support["support"]
    p = build_body(obj, config).search_point
    lo, hi = obj.cloud.min(axis=0), obj.cloud.max(axis=0)
    assert p[0] == pytest.approx(lo[0], abs=1e-4)  # on the body's face toward the origin
    assert lo[1] <= 0 <= hi[1] and p[1] == pytest.approx(0.0, abs=1e-3)  # the origin's foot on that face
    assert abs(p[2]) < 1e-3  # the sampled cloud's hull, within a millimetre


def test_an_object_whose_mesh_origin_lies_off_it_is_planned_like_a_centred_one(printed, off_origin_support, config):
    # the search used to hold the mesh origin inside the container: 300 mm off the box, only a
    # pose tilted far past the cone brought the box in (plans of 3 s, 350 generations)
    state = build_container_state(np.zeros((0, 3)), config)
    plans = {}
    for name, obj in (
        ("centred", printed["support"]),
        ("off", off_origin_support["support"]),
    ):
        res = plan_cma(Objective(build_body(obj, config), state, config), obj.id, config, seed=0)
        pts = transform_points(res.T_ws_obj, obj.cloud)
        plans[name] = res
        assert res.feasible and np.degrees(res.tilt) < 10, name
        assert pts[:, 2].min() == pytest.approx(0.0, abs=1e-3)  # on the floor
        assert pts[:, 0].min() < 0.03 and pts[:, 1].min() < 0.03  # in the origin corner
    assert plans["off"].score == pytest.approx(plans["centred"].score, rel=0.05)
    assert plans["off"].generations < config.cma.max_generations
