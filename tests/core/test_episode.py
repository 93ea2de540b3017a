import dataclasses
import json

import numpy as np
import open3d as o3d
import pytest
import torch

from core.episode import BodyCache, plan_one, run_episode, without_stability_rule
from core.geometry import transform_points
from core.scene import build_container_state
from core.sequencing import SEQUENCES, largest_first


def test_largest_first_is_the_optimized_sequence(printed):
    order = [o.id for o in largest_first(list(printed.objects.values()))]
    assert order == list(SEQUENCES["optimized"])


def test_unknown_id_fails_before_planning(printed, config):
    with pytest.raises(KeyError, match=r"teapot.*known ids"):
        run_episode(printed, ["support", "teapot"], config)


def test_optimized_episode_packs_densely_without_overlaps(printed, config):
    result = run_episode(printed, list(SEQUENCES["optimized"]), config, seed=0)
    s = result.summary
    assert 0.8 <= s["utilization"] <= 1.0
    assert s["objects_total"] == 7 and s["objects_packed"] >= 6
    assert len(s["planner_seconds"]) == 7
    assert 0 < s["fill_density"] < s["utilization"]
    doc = json.loads(json.dumps(result.to_json()))
    first = doc["placements"][0]
    for key in (
        "object_id",
        "planned_xyz",
        "final_xyz",
        "z_star",
        "terms",
        "feasible",
        "failure",
        "planner_seconds",
        "generations",
        "pushes",
    ):
        assert key in first
    # the support anchors the base layer flat on the floor, consolidated into the corner
    T = np.asarray(first["T_ws_obj"])
    pts = transform_points(T, printed["support"].cloud)
    assert pts.min(axis=0) == pytest.approx([0, 0, 0], abs=0.004)
    # what ended up in the container does not interpenetrate beyond the contact skin:
    # signed distances of each object's surface samples into every other object's mesh
    ids = list(result.final_poses)
    for a in ids:
        mesh = printed[a].mesh.copy().apply_transform(result.final_poses[a])
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32))
        )
        for b in ids:
            if b == a:
                continue
            pts = transform_points(result.final_poses[b], printed[b].cloud).astype(np.float32)
            # the sign is a vote of 9 rays: one ray grazing an edge of the mesh flips it
            depth = -scene.compute_signed_distance(o3d.core.Tensor(pts), nsamples=9).numpy().min()
            assert depth < config.geometry.contact_skin + 0.001, (a, b, depth)


def test_a3_reports_gripper_collisions(printed, config):
    result = run_episode(printed, ["support", "duck_1", "duck_2"], config, ablation="A3", seed=0)
    p = result.placements
    assert all(not q.terms["orientation_tilt"] for q in p)
    assert result.summary["gripper_collisions"] == sum(q.gripper_collision for q in p)
    assert result.summary["gripper_collisions"] >= 1
    assert all(q.failure == "approach collision" for q in p if q.gripper_collision)


def test_stability_fallback_plans_without_the_rule_only_when_nothing_passes_it(printed, config):
    obj = printed["l_1"]
    state = build_container_state(np.zeros((0, 3)), config)
    # a margin no pose can meet: the rule rejects everything
    strict = config.model_copy(update={"objective": config.objective.model_copy(update={"stability_margin": 0.5})})
    plan, _ = plan_one(obj, state, strict, BodyCache(strict), seed=0)
    assert plan.feasible and plan.stability_relaxed
    assert plan.terms["stability"] == 0.0 and plan.max_penetration <= config.objective.feasible_tolerance
    no_fallback = strict.model_copy(
        update={"objective": strict.objective.model_copy(update={"stability_fallback": False})}
    )
    plan, _ = plan_one(obj, state, no_fallback, BodyCache(no_fallback), seed=0)
    assert not plan.feasible and not plan.stability_relaxed
    # the default rule is met on an empty floor: no fallback
    plan, _ = plan_one(obj, state, config, BodyCache(config), seed=0)
    assert plan.feasible and not plan.stability_relaxed


def test_an_object_that_fits_nowhere_is_charged_for_both_searches(printed, config, monkeypatch):
    import core.episode

    searches: list[float] = []  # each search's seconds as it returns (the kept plan is then charged)
    once = core.episode._plan_once

    def recorded(*args):
        result = once(*args)
        searches.append(result[0].seconds)
        return result

    monkeypatch.setattr(core.episode, "_plan_once", recorded)
    obj = printed["l_1"]
    W, D, H = config.container.inner
    xs, ys = np.meshgrid(np.arange(0.0, W, 0.004), np.arange(0.0, D, 0.004))
    full = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, H - 0.005)])  # filled to 5 mm below the rim
    state = build_container_state(full, config)
    plan, _ = plan_one(obj, state, config, BodyCache(config), seed=0)
    assert not plan.feasible and not plan.stability_relaxed
    assert len(searches) == 2 and plan.seconds == pytest.approx(sum(searches))
    first_only = config.model_copy(
        update={"objective": config.objective.model_copy(update={"stability_fallback": False})}
    )
    first, _ = plan_one(obj, state, first_only, BodyCache(first_only), seed=0)
    relaxed = without_stability_rule(first_only)
    second, _ = plan_one(obj, state, relaxed, BodyCache(relaxed), seed=0)
    assert not first.feasible and not second.feasible
    assert plan.evaluations == first.evaluations + second.evaluations
    assert plan.generations == first.generations + second.generations


def _choices(result):
    """What an episode decided, without its wall seconds."""
    return [(p.object_id, p.placed, p.failure, p.final_xyz, p.final_rpy, p.score) for p in result.placements]


def test_a_shared_body_cache_builds_each_body_once_and_changes_no_placement(printed, config):
    order = ["duck_1", "l_1", "vase_1"]
    bodies = BodyCache(config)
    run_episode(printed, order, config, planner="hm-low", bodies=bodies)
    built = bodies.builds  # with and without the gripper (the push), per object
    assert built == 2 * len(order)
    again = run_episode(printed, order[::-1], config, planner="hm-low", bodies=bodies)
    assert bodies.builds == built
    fresh = run_episode(printed, order[::-1], config, planner="hm-low")
    assert _choices(again) == _choices(fresh)
    assert again.summary["objects_packed"] == 3


def test_a_body_cache_refuses_an_episode_whose_bodies_it_would_get_wrong(printed, config):
    g = config.geometry
    other = config.model_copy(update={"geometry": g.model_copy(update={"leaf_size": g.leaf_size + 2})})
    with pytest.raises(ValueError, match="body cache was built under another geometry"):
        run_episode(printed, ["duck_1"], other, bodies=BodyCache(config))
    # an object of the same id from another catalog gets its own body
    bodies = BodyCache(config)
    bodies.get(printed["duck_1"])
    bodies.get(dataclasses.replace(printed["duck_1"]))
    assert bodies.builds == 2
    # a config that differs only in search shares the bodies
    c = config.cma
    assert BodyCache(config).serves(config.model_copy(update={"cma": c.model_copy(update={"start": "random"})}))


def test_a3_counts_a_collision_not_an_unstable_rest(printed, config):
    # a duck balanced on a 20 mm pillar: the gripper is clear, the rest is unsupported; the
    # label was "approach collision" for any pose the full feasibility test refused
    from core.episode import gripper_collides
    from core.objective import Objective

    W, D, _ = config.container.inner
    grid = np.mgrid[0:0.02:0.002, 0:0.02:0.002].reshape(2, -1).T
    pillar = np.concatenate([np.c_[grid, np.full(len(grid), z)] for z in np.arange(0, 0.0301, 0.002)])
    state = build_container_state(pillar + [W / 2 - 0.01, D / 2 - 0.01, 0], config)
    bodies = BodyCache(config)
    duck = printed["duck_1"]
    objective = Objective(bodies.get(duck), state, config)
    for dy, collides in ((0.03, False), (0.05, True)):  # on the pillar's edge; beside it, into it
        x = torch.tensor([[W / 2, D / 2 + dy, 0, 0, 0]], dtype=torch.float32)
        z = objective.exact_z(x)
        ev = objective.evaluate(x, z)
        assert not bool(objective.is_feasible(ev)[0])
        assert gripper_collides(duck, objective.pose_matrices(x, z)[0], state, config, bodies) is collides


def test_the_configs_seed_is_the_episodes_default(printed, config):
    # cma.seed was read nowhere: every episode planned with seed 0 whatever the config said
    five = config.model_copy(update={"cma": config.cma.model_copy(update={"seed": 5})})
    order = ["duck_1"]
    by_config = run_episode(printed, order, five).placements[0].T_ws_obj
    assert by_config == run_episode(printed, order, config, seed=5).placements[0].T_ws_obj
    assert by_config != run_episode(printed, order, config).placements[0].T_ws_obj


def test_a2_leaves_every_object_where_it_was_planned_and_a1_plans_the_prism_body(printed, config):
    # no test ran either ablation: the paper's table rows A1 and A2 could lose their switch unseen
    order = ["support", "l_1"]
    pushed = run_episode(printed, order, config, planner="hm-low")
    assert any(p.pushes for p in pushed.placements)  # under A0 this order's objects are pushed
    unpushed = run_episode(printed, order, config, planner="hm-low", ablation="A2")
    for p in unpushed.placements:
        assert p.failure is None and p.pushes == []
        assert np.allclose(np.asarray(p.T_ws_obj)[:3, 3], p.planned_xyz, atol=1e-9)
    bodies = BodyCache(config)
    state = build_container_state(np.zeros((0, 3)), config)
    obj = printed["l_1"]
    _, objective = plan_one(obj, state, config, bodies, planner="hm-low", ablation="A1", seed=0)
    assert objective.body is bodies.get(obj, prism=True) and objective.body is not bodies.get(obj)
    _, objective = plan_one(obj, state, config, bodies, planner="hm-low", ablation="A0", seed=0)
    assert objective.body is bodies.get(obj)
