import numpy as np
import pytest
from trimesh.creation import box

from core.catalog import load_catalog
from core.episode import BodyCache, plan_one, run_episode
from core.lookahead import fill_once, fill_volume, rank_by_lookahead
from core.objective import Objective
from core.planner import finish
from core.scene import build_container_state

#: (x, y, z) metres: a block, a bar that needs 200 mm of free floor along y, a flat tile
SIZES = {"block": (0.10, 0.06, 0.085), "bar": (0.06, 0.20, 0.085), "tile": (0.05, 0.05, 0.01)}


@pytest.fixture(scope="module")
def boxes(tmp_path_factory, config):
    root = tmp_path_factory.mktemp("boxes")
    (root / "meshes").mkdir()
    entries = []
    for name, size in SIZES.items():
        box(size).apply_translation((0, 0, size[2] / 2)).export(root / "meshes" / f"{name}.stl")
        entries.append(f"  - {{id: {name}, mesh: meshes/{name}.stl, mass: 0.1, friction: 0.5}}")
    (root / "catalog.yaml").write_text("objects:\n" + "\n".join(entries) + "\n")
    return load_catalog(root / "catalog.yaml", config)


def _empty(config):
    return build_container_state(np.zeros((0, 3)), config)


def _plan_at(boxes, config, xy):
    """The block's plan standing at xy (its centre), unturned."""
    objective = Objective(BodyCache(config).get(boxes["block"]), _empty(config), config)
    return finish(objective, "block", "cma", np.r_[xy, 0.0, 0.0, 0.0], 0.0, 0, 0)


def test_the_fill_sets_a_part_on_the_floor_and_raises_the_heightmap_under_it_alone(boxes, config):
    cell = config.lookahead.cell
    shapes = BodyCache(config).fill_shapes(boxes["bar"], config)
    h = fill_once(np.zeros((16, 31)), shapes, config, cell)
    assert h is not None
    # the bar's own 6 x 20 cells at its 85 mm height (its float32 mesh's 200.000003 mm is 20 cells,
    # not 21), and nowhere else: against the -y wall (HM's bottom-left tie-break), with its
    # fingers' cells between it and the -x wall
    raised = np.argwhere(h > 0)
    x0 = raised[:, 0].min()
    assert len(raised) == 6 * 20 and x0 >= 1
    assert raised.min(axis=0).tolist() == [x0, 0] and raised.max(axis=0).tolist() == [x0 + 5, 19]
    assert np.allclose(h[h > 0], 0.085, atol=1e-6)


def test_the_fill_finds_no_place_above_the_height_limit_or_on_too_little_floor(boxes, config):
    shapes = BodyCache(config).fill_shapes(boxes["bar"], config)
    cell = config.lookahead.cell
    assert fill_once(np.full((16, 31), 0.03), shapes, config, cell) is None  # 30 + 85 mm > the 105 mm limit
    half = np.zeros((16, 31))
    half[:, 12:19] = 0.085  # a wall of 85 mm across the middle: 120 mm of floor each side
    assert fill_once(half, shapes, config, cell) is None
    # the tile (10 mm) still goes, on the floor or on top of the wall
    assert fill_volume(half, [(boxes["tile"], BodyCache(config).fill_shapes(boxes["tile"], config))], config) == (
        pytest.approx(boxes["tile"].volume)
    )


def test_the_fingers_stay_inside_the_walls_not_only_inside_the_grid(boxes, config):
    # the grid's last column runs 7.6 mm past the +x wall (16 cells of 10 mm over 152.4 mm): the
    # fingers once used it, so the forecast found room the search never would
    upright = BodyCache(config).fill_shapes(boxes["bar"], config)[:1]  # fingers along x, 20 mm a side
    cell, W = config.lookahead.cell, config.container.inner[0]
    assert upright[0].reach[0] == pytest.approx(0.10, abs=1e-4) and upright[0].bottom.shape[0] == 10
    h = np.full((16, 31), 0.09)
    h[6:] = 0.0  # 10 cells of floor from x = 60 mm, but only 92.4 mm to the wall
    assert fill_once(h, upright, config, cell) is None
    h[5:] = 0.0  # from 50 mm: object and fingers end at 150 mm
    after = fill_once(h, upright, config, cell)
    assert after is not None
    raised = np.argwhere(after > h)[:, 0]
    assert raised.min() == 7 and (raised.max() + 1) * cell <= W  # the bar's 6 cells, fingers beside
    assert 5 * cell + upright[0].reach[0] <= W


def test_the_lookahead_prefers_the_pose_that_leaves_room_for_what_comes(boxes, config):
    bodies = BodyCache(config)
    middle = _plan_at(boxes, config, (0.0762, 0.1524))  # splits the floor: the bar fits nowhere
    end = _plan_at(boxes, config, (0.0762, 0.05))  # leaves 225 mm of floor along y
    coming = [(boxes["bar"], bodies.fill_shapes(boxes["bar"], config))]
    ranked = rank_by_lookahead([middle, end], boxes["block"], None, _empty(config), coming, config)
    assert ranked == [end, middle]
    assert end.lookahead_volume == pytest.approx(boxes["bar"].volume) and middle.lookahead_volume == 0.0
    # where both leave room, the search's order stands
    small = [(boxes["tile"], bodies.fill_shapes(boxes["tile"], config))]
    assert rank_by_lookahead([middle, end], boxes["block"], None, _empty(config), small, config) == [middle, end]


def test_the_forecast_starts_where_the_push_will_leave_the_part(boxes, config):
    # the block at the middle, pushed along -x and -y into the corner, leaves the bar its floor
    bodies = BodyCache(config)
    middle = _plan_at(boxes, config, (0.0762, 0.1524))
    coming = [(boxes["bar"], bodies.fill_shapes(boxes["bar"], config))]
    pushed = bodies.get(boxes["block"], with_gripper=False)
    rank_by_lookahead([middle], boxes["block"], pushed, _empty(config), coming, config)
    assert middle.lookahead_volume == pytest.approx(boxes["bar"].volume)


def test_plans_record_the_lookahead_only_where_it_ran(boxes, config):
    bodies = BodyCache(config)
    state = _empty(config)
    plan, _ = plan_one(boxes["block"], state, config, bodies, seed=0, coming=[boxes["bar"]])
    assert plan.feasible and plan.lookahead_volume == pytest.approx(boxes["bar"].volume)
    assert 0 < plan.lookahead_seconds <= plan.seconds
    # off, and for HM (the baseline stays Wang & Hauser's), nothing is compared
    off = config.model_copy(update={"lookahead": config.lookahead.model_copy(update={"objects": 0})})
    plan, _ = plan_one(boxes["block"], state, off, bodies, seed=0, coming=[boxes["bar"]])
    assert plan.lookahead_volume is None and plan.lookahead_seconds == 0.0 and plan.search_rank == 0
    plan, _ = plan_one(boxes["block"], state, config, bodies, planner="hm-low", coming=[boxes["bar"]])
    assert plan.lookahead_volume is None


def test_an_episode_looks_at_the_objects_still_to_come(boxes, config):
    result = run_episode(boxes, ["block", "bar", "tile"], config, seed=0)
    records = result.placements
    assert [p.placed for p in records] == [True, True, True]
    # the last object has nothing to come; the others' forecasts fit what followed them
    assert records[-1].lookahead_volume is None
    assert records[0].lookahead_volume == pytest.approx(boxes["bar"].volume + boxes["tile"].volume)
    assert records[0].planner_seconds >= records[0].lookahead_seconds > 0
