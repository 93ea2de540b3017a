"""A kinematic packing episode: plan, place exactly at the plan, push, rebuild C_k, repeat.

Each object goes exactly to its planned pose when the plan is feasible; the consolidation push
is modelled geometrically (core/push.py); the next C_k is the placed objects' surface clouds.
The physics station (robot/) replaces placement and push with real execution.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from core.baseline_hm import plan_hm
from core.catalog import Catalog, CatalogObject
from core.choices import ABLATIONS, PLANNERS, Ablation, Planner
from core.config import DensepackConfig
from core.geometry import matrix_to_xyz_rpy, transform_points
from core.lookahead import FillShape, fill_shapes, rank_by_lookahead
from core.metrics import fill_density, inside_container, utilisation
from core.objective import Objective
from core.planner import Accept, PlanResult, Progress, Rank, plan_cma
from core.push import PushOutcome, consolidate
from core.scene import ContainerState, PlanningBody, body_inputs, build_body, build_container_state


@dataclass
class Placement:
    object_id: str
    planner: str
    feasible: bool
    placed: bool
    failure: str | None
    planned_xyz: list[float]
    planned_rpy: list[float]
    final_xyz: list[float]
    final_rpy: list[float]
    z_star: float
    score: float
    terms: dict[str, float]
    planner_seconds: float
    scene_seconds: float
    generations: int
    evaluations: int
    pushes: list[dict[str, Any]] = field(default_factory=list)
    gripper_collision: bool = False  # A3: the gripper, put back, collides at the planned pose
    T_ws_obj: list[list[float]] = field(default_factory=list)
    # physics mode only
    contact_height: float | None = None  # ws z of the tcp where the guarded descent stopped
    planned_tcp_height: float | None = None  # ws z of the planned tcp pose
    execution_seconds: float = 0.0  # wall seconds executing (physics and skills)
    sim_seconds: float = 0.0  # simulated seconds of that execution
    detail: str = ""  # what went wrong, in words: why `failure` is set, or that it fell over
    #: it came to rest more than execution.disturbance_angle off its planned orientation (the
    #: judge's Judge.fell_over): recorded beside `failure`, which, as in the paper, it is not
    fell_over: bool = False
    #: physics mode: the object was let go in the cell (it stays there, and in C_k, whatever the
    #: failure), so a resumed order puts it back
    released: bool = False
    perceived_id: str | None = None  # what perception identified in the staging area
    perception_seconds: float = 0.0  # wall seconds of the perceive step (part of scene_seconds)
    stability_relaxed: bool = False  # planned without the stability rule (objective.stability_fallback)
    rejected_unreachable: int = 0  # feasible poses the station refused (the arm cannot make them) before this one
    accept_seconds: float = 0.0  # wall seconds of the station's reach checks of the plan (not in planner_seconds)
    search_rank: int = 0  # the pose's place among the search's distinct feasible poses (0: its best by score)
    #: m3 of the coming objects the lookahead's fill fitted after the pose (None: no comparison)
    lookahead_volume: float | None = None
    lookahead_seconds: float = 0.0  # wall seconds of that comparison (part of planner_seconds)

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> Placement:
        """A placement back from its stored record (what the console adds, e.g. utilisation, is dropped)."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in record.items() if k in known})


def make_placement(
    obj: CatalogObject,
    plan: PlanResult,
    planner: str,
    T_final: np.ndarray,
    failure: str | None,
    scene_seconds: float,
    pushes: list[PushOutcome],
    **extra: Any,
) -> Placement:
    """One placement record from its plan and the pose it ended at (T_final: (4, 4) in ws)."""
    pxyz, prpy = matrix_to_xyz_rpy(plan.T_ws_obj)
    fxyz, frpy = matrix_to_xyz_rpy(T_final)
    return Placement(
        object_id=obj.id,
        planner=planner,
        feasible=plan.feasible,
        placed=failure is None,
        failure=failure,
        planned_xyz=pxyz,
        planned_rpy=prpy,
        final_xyz=fxyz,
        final_rpy=frpy,
        z_star=plan.z,
        score=plan.score,
        terms=plan.terms,
        planner_seconds=plan.seconds,
        scene_seconds=scene_seconds,
        generations=plan.generations,
        evaluations=plan.evaluations,
        pushes=[asdict(o) for o in pushes],
        T_ws_obj=T_final.tolist(),
        stability_relaxed=plan.stability_relaxed,
        rejected_unreachable=plan.rejected,
        accept_seconds=plan.accept_seconds,
        search_rank=plan.search_rank,
        lookahead_volume=plan.lookahead_volume,
        lookahead_seconds=plan.lookahead_seconds,
        **extra,
    )


@dataclass
class EpisodeResult:
    placements: list[Placement]
    summary: dict[str, Any]
    final_poses: dict[str, np.ndarray]  # object id -> T_ws_obj of what ended up in the container

    def to_json(self) -> dict[str, Any]:
        return {"placements": [asdict(p) for p in self.placements], "summary": self.summary}


class BodyCache:
    """Planning bodies are built once per object and variant (ablation), then reused. One cache
    may serve many episodes (a benchmark's), under any config that `serves`: one that agrees on
    what a body is built from (`core.scene.body_inputs`) and on the device."""

    def __init__(self, config: DensepackConfig) -> None:
        self.config = config
        self.builds = 0
        # the object is kept beside its body: an object of the same id from another catalog is rebuilt
        self._cache: dict[tuple[str, bool, bool], tuple[CatalogObject, PlanningBody]] = {}
        self._shapes: dict[tuple[str, bool, float, int], tuple[CatalogObject, list[FillShape]]] = {}

    def serves(self, config: DensepackConfig) -> bool:
        return body_inputs(config) == body_inputs(self.config) and config.cma.device == self.config.cma.device

    def get(self, obj: CatalogObject, *, prism: bool = False, with_gripper: bool = True) -> PlanningBody:
        key = (obj.id, prism, with_gripper)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is obj:
            return hit[1]
        body = build_body(obj, self.config, prism=prism, with_gripper=with_gripper, device=self.config.cma.device)
        self._cache[key] = (obj, body)
        self.builds += 1
        return body

    def fill_shapes(self, obj: CatalogObject, config: DensepackConfig, *, with_gripper: bool = True) -> list[FillShape]:
        """The object's shapes on the lookahead grid of `config` (`core.lookahead.fill_shapes`)."""
        la = config.lookahead
        key = (obj.id, with_gripper, la.cell, la.yaws)
        hit = self._shapes.get(key)
        if hit is None or hit[0] is not obj:
            hit = (obj, fill_shapes(self.get(obj, with_gripper=with_gripper), obj.cloud, la.cell, la.yaws))
            self._shapes[key] = hit
        return hit[1]


def without_stability_rule(config: DensepackConfig) -> DensepackConfig:
    """The paper's objective: no stability rule and no stability term."""
    o = config.objective
    return config.model_copy(
        update={
            "objective": o.model_copy(
                update={"stability_required": False, "weights": o.weights.model_copy(update={"stability": 0.0})}
            )
        }
    )


def plan_one(
    obj: CatalogObject,
    state: ContainerState,
    config: DensepackConfig,
    bodies: BodyCache,
    *,
    planner: Planner = "cma",
    ablation: Ablation = "A0",
    seed: int = 0,
    progress: Progress | None = None,
    accept: Accept | None = None,
    coming: Sequence[CatalogObject] = (),
) -> tuple[PlanResult, Objective]:
    """Plan one placement against C_k with the chosen planner and ablation; `accept`: the
    station's check that the arm can carry a feasible pose out (see `first_accepted`); `coming`:
    the objects still to pack after this one, in order, which CMA-ES's `lookahead` looks at.

    With `objective.stability_fallback`, a search that finds no pose passing the stability rule
    is run once more without it (the paper's objective); the plan then says `stability_relaxed`.
    """
    rank = _lookahead(obj, state, config, bodies, ablation, coming) if planner == "cma" else None
    plan, objective = _plan_once(obj, state, config, bodies, planner, ablation, seed, progress, accept, rank)
    o = config.objective
    if plan.feasible or not o.stability_fallback or (o.weights.stability == 0 and not o.stability_required):
        return plan, objective
    relaxed = without_stability_rule(config)
    again, objective2 = _plan_once(obj, state, relaxed, bodies, planner, ablation, seed, progress, accept, rank)
    # both searches ran: whichever is returned is charged for both
    kept, kept_objective, other = (again, objective2, plan) if again.feasible else (plan, objective, again)
    kept.stability_relaxed = again.feasible
    kept.seconds += other.seconds
    kept.generations += other.generations
    kept.evaluations += other.evaluations
    return kept, kept_objective


def _plan_once(
    obj: CatalogObject,
    state: ContainerState,
    config: DensepackConfig,
    bodies: BodyCache,
    planner: Planner,
    ablation: Ablation,
    seed: int,
    progress: Progress | None,
    accept: Accept | None,
    rank: Rank | None,
) -> tuple[PlanResult, Objective]:
    no_gripper = ablation == "A3"
    body = bodies.get(obj, prism=ablation == "A1", with_gripper=not no_gripper)
    objective = Objective(body, state, config, use_orientation=not no_gripper, device=config.cma.device)
    if planner == "cma":
        plan = plan_cma(objective, obj.id, config, seed=seed, progress=progress, accept=accept, rank=rank)
        return plan, objective
    grid = config.hm.low if planner == "hm-low" else config.hm.high
    return plan_hm(objective, obj.id, obj.cloud, state, config, grid, planner, accept), objective


def _lookahead(
    obj: CatalogObject,
    state: ContainerState,
    config: DensepackConfig,
    bodies: BodyCache,
    ablation: Ablation,
    coming: Sequence[CatalogObject],
) -> Rank | None:
    """The lookahead's ranking of this object's poses (`core.lookahead`), or None when it is off or
    nothing is to come. The forecast follows the ablation: no fingers for A3, no push for A2; the
    coming objects keep their true geometry under A1, as they will in the container."""
    la = config.lookahead
    if la.objects == 0 or not coming:
        return None
    with_gripper = ablation != "A3"
    shapes = [(o, bodies.fill_shapes(o, config, with_gripper=with_gripper)) for o in coming[: la.objects]]
    push_body = bodies.get(obj, with_gripper=False) if config.push.enabled and ablation != "A2" else None
    return lambda plans: rank_by_lookahead(plans, obj, push_body, state, shapes, config)


def gripper_collides(
    obj: CatalogObject, T: np.ndarray, state: ContainerState, config: DensepackConfig, bodies: BodyCache
) -> bool:
    """Put the gripper back at pose T and check it with the composite body's collision and
    bounds tests: penetration or overflow beyond the tolerance. An unstable rest or a tilt past
    the cone is not a collision (an A3 plan from the stability fallback was labelled one)."""
    objective = Objective(bodies.get(obj), state, config, device=config.cma.device)
    rv = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    x = torch.tensor([[T[0, 3], T[1, 3], *rv]], dtype=torch.float32)
    with torch.no_grad():
        ev = objective.evaluate(x, torch.tensor([T[2, 3]], dtype=torch.float32))
    tol = config.objective.feasible_tolerance
    return bool(ev.max_penetration[0] > tol or ev.max_overflow[0] > tol)


def check_choices(planner: str, ablation: str) -> None:
    """Refuse an unknown planner or ablation by name, before any work."""
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; choose one of {', '.join(ABLATIONS)}")
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; choose one of {', '.join(PLANNERS)}")


def run_episode(
    catalog: Catalog,
    order: list[str],
    config: DensepackConfig,
    *,
    planner: Planner = "cma",
    ablation: Ablation = "A0",
    seed: int | None = None,
    on_placement: Callable[[Placement], None] | None = None,
    bodies: BodyCache | None = None,
) -> EpisodeResult:
    """Pack `order` (catalog ids) kinematically; unknown ids fail before anything is planned.
    `seed`: the episode's (default: the config's `cma.seed`); object k plans with seed*1000 + k.
    `bodies`: a cache shared with other episodes (a benchmark's), which must serve `config`."""
    check_choices(planner, ablation)
    if seed is None:
        seed = config.cma.seed
    objects = catalog.resolve(order)
    if bodies is None:
        bodies = BodyCache(config)
    elif not bodies.serves(config):
        raise ValueError(
            "the body cache was built under another geometry, gripper, release opening or device "
            "than this episode's config"
        )
    push_on = config.push.enabled and ablation != "A2"
    placed: list[tuple[CatalogObject, np.ndarray]] = []
    placements: list[Placement] = []
    for k, obj in enumerate(objects):
        t0 = time.perf_counter()
        cloud = np.concatenate([transform_points(T, o.cloud) for o, T in placed] or [np.zeros((0, 3))])
        state = build_container_state(cloud, config, device=config.cma.device)
        t1 = time.perf_counter()
        coming = objects[k + 1 :]
        plan, _ = plan_one(
            obj, state, config, bodies, planner=planner, ablation=ablation, seed=seed * 1000 + k, coming=coming
        )
        scene_seconds = (t1 - t0) + (time.perf_counter() - t1 - plan.seconds)
        T = plan.T_ws_obj
        failure = None if plan.feasible else "optimizer-infeasible"
        collides = False
        if plan.feasible and ablation == "A3":
            collides = gripper_collides(obj, T, state, config, bodies)
            if collides:
                failure = "approach collision"
        pushes: list[PushOutcome] = []
        if failure is None:
            if push_on:
                # the push moves the real object, so it is modelled with the true geometry
                T, pushes = consolidate(bodies.get(obj, with_gripper=False), T, state, config)
            placed.append((obj, T))
        p = make_placement(obj, plan, planner, T, failure, scene_seconds, pushes, gripper_collision=collides)
        placements.append(p)
        if on_placement is not None:
            on_placement(p)
    return EpisodeResult(placements, summarise(objects, placed, placements, config), {o.id: T for o, T in placed})


def summarise(
    objects: list[CatalogObject],
    placed: list[tuple[CatalogObject, np.ndarray]],
    placements: list[Placement],
    config: DensepackConfig,
) -> dict[str, Any]:
    """Episode metrics; `placed` holds what ended in the container with its final T_ws_obj, and
    the paper's binary in/out rule decides which of those count."""
    inside = [o for o, T in placed if inside_container(transform_points(T, o.cloud), config.container)]
    placed_volume = sum(o.volume for o in inside)
    set_volume = sum(o.volume for o in objects)
    seconds = [p.planner_seconds for p in placements]
    failures: dict[str, int] = {}
    for p in placements:
        if p.failure:
            failures[p.failure] = failures.get(p.failure, 0) + 1
    return {
        "utilization": utilisation(placed_volume, set_volume),
        "fill_density": fill_density(placed_volume, config.container),
        "objects_packed": len(inside),
        "objects_total": len(objects),
        "planner_seconds": seconds,
        "planner_seconds_median": float(np.median(seconds)) if seconds else 0.0,
        "planner_seconds_mean": float(np.mean(seconds)) if seconds else 0.0,
        "planner_seconds_max": float(np.max(seconds)) if seconds else 0.0,
        "failures": failures,
        "gripper_collisions": sum(p.gripper_collision for p in placements),
        "fell_over": sum(p.fell_over for p in placements),
    }
