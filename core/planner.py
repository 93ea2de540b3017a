"""Batched CMA-ES placement search (paper Sec. GPU-Batched CMA-ES).

The distribution update is the `cmaes` library's; sampling is vectorised over its own
eigen-decomposition, and the populations of all restarts are scored together in one
`Objective.evaluate` call per generation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from itertools import chain, islice
from typing import Any

import numpy as np
import torch
from cmaes import CMA
from scipy.spatial.transform import Rotation

from core.config import DensepackConfig
from core.geometry import matrix_to_xyz_rpy
from core.objective import Objective
from core.scene import upright_rotvecs

#: progress callback: (generation, best score so far, mean sigma over running restarts)
Progress = Callable[[int, float, float], None]
#: the station's say on a feasible pose (T_ws_obj, 4 x 4): whether the arm can carry it out
Accept = Callable[[np.ndarray], bool]
#: the lookahead's say (`core.lookahead`): the search's best distinct feasible plans, best first,
#: reordered by what each leaves for the objects still to come
Rank = Callable[[list["PlanResult"]], list["PlanResult"]]

#: most feasible candidates offered to `Accept` before a plan is given up as unreachable, and how
#: far apart two must lie to both be offered (metres in x or y, or radians of rotation between them):
#: the samples around a refused pose are refused for the same reason (a wrist at its limit)
MAX_OFFERED = 12
_OFFER_SEPARATION_XY = 0.01
_OFFER_SEPARATION_ANGLE = 0.25


@dataclass
class PlanResult:
    """The chosen placement. T_ws_obj: (4, 4) object pose in ws; x: (5,) search vector."""

    object_id: str
    planner: str
    T_ws_obj: np.ndarray
    x: np.ndarray
    z: float
    score: float
    terms: dict[str, float]
    feasible: bool
    max_penetration: float
    max_overflow: float
    tilt: float
    seconds: float
    generations: int
    evaluations: int
    history: list[float] = field(default_factory=list)  # best score after each generation
    stability_relaxed: bool = False  # planned without the stability rule (objective.stability_fallback)
    #: feasible poses the station's `Accept` turned down before this one (0: the search's best)
    rejected: int = 0
    reachable: bool = True  # False: no feasible candidate offered was accepted
    accept_seconds: float = 0.0  # spent in the station's `Accept` checks, not counted in `seconds`
    #: (R, 4, 4) T_ws_obj of each CMA-ES restart's best sample (what the 3D view shows)
    candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    #: this pose's place among the search's distinct feasible poses, by score (0: its best)
    search_rank: int = 0
    #: m3 of the coming objects the lookahead's fill fitted after this pose (None: not compared)
    lookahead_volume: float | None = None
    lookahead_seconds: float = 0.0  # spent comparing poses by lookahead (counted in `seconds`)

    def summary(self) -> dict[str, Any]:
        """What the console shows of a plan: pose, score, per-term breakdown, effort, convergence."""
        xyz, rpy = matrix_to_xyz_rpy(self.T_ws_obj)
        return {
            "object_id": self.object_id,
            "planner": self.planner,
            "feasible": self.feasible,
            "xyz": xyz,
            "rpy": rpy,
            "score": self.score,
            "terms": self.terms,
            "seconds": self.seconds,
            "generations": self.generations,
            "evaluations": self.evaluations,
            "history": self.history,  # best score after each generation: the convergence chart
            "rejected_unreachable": self.rejected,
            "reachable": self.reachable,
            "accept_seconds": self.accept_seconds,
            "search_rank": self.search_rank,
            "lookahead_volume": self.lookahead_volume,
            "lookahead_seconds": self.lookahead_seconds,
        }

    @classmethod
    def unplanned(cls, object_id: str, planner: str) -> PlanResult:
        """The record of a placement that never reached the planner (e.g. perception failed)."""
        return cls(object_id, planner, np.eye(4), np.zeros(5), 0.0, float("inf"), {}, False, 0.0, 0.0, 0.0, 0.0, 0, 0)


def search_scale(config: DensepackConfig) -> tuple[np.ndarray, np.ndarray]:
    """Normalised search space u -> x = centre + u * scale; sigma0 is measured in u.

    u = +-1 spans the container in x and y, +-pi/4 of tilt about x and y, and +-pi of yaw.
    """
    W, D, _ = config.container.inner
    centre = np.array([W / 2, D / 2, 0.0, 0.0, 0.0])
    scale = np.array([W / 2, D / 2, math.pi / 4, math.pi / 4, math.pi])
    return centre, scale


def _ask_population(opt: CMA, n: int, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """n samples of N(m, sigma^2 C) from the optimiser's own eigen-decomposition, clipped to bounds."""
    B, D = opt._eigen_decomposition()
    z = rng.standard_normal((n, opt.dim))
    return np.clip(opt.mean + opt._sigma * (z * D) @ B.T, lo, hi)


@dataclass
class _Round:
    """What one round of parallel restarts found."""

    best_f: float = math.inf
    best_x: np.ndarray | None = None  # float32, exactly as scored
    best_ok: bool = False
    feasible_f: float = math.inf
    feasible_x: np.ndarray | None = None
    generations: int = 0
    evaluations: int = 0
    history: list[float] = field(default_factory=list)
    restart_x: list[np.ndarray] = field(default_factory=list)  # each restart's best sample
    #: (score, x) of each restart's best feasible sample in every generation: the fallbacks
    #: offered when the chosen pose is not accepted
    pool: list[tuple[float, np.ndarray]] = field(default_factory=list)


#: two scan starts are distinct when they lie this far apart in normalised x or y (about 19 and
#: 38 mm) or in yaw (54 degrees); otherwise all restarts would begin in the best start's basin
_SCAN_SEPARATION_XY = 0.25
_SCAN_SEPARATION_YAW = 0.3


def scan_starts(objective: Objective, config: DensepackConfig) -> tuple[list[np.ndarray], int]:
    """The best `restarts` mutually distinct upright poses of a grid over x, y and yaw, scored by
    the objective itself in generation-sized batches; and how many poses were scored.

    CMA-ES from a random mean with sigma0 spanning the container settles in whichever basin its
    first generations favour, and a tight slot is a narrow basin; the scan puts each restart in a
    different good one. Returned in the normalised space u.
    """
    cfg = config.cma
    centre, scale = search_scale(config)
    nx, ny, nyaw = cfg.scan_grid
    axes = (
        np.linspace(-1, 1, nx + 2)[1:-1],  # cell centres, walls excluded
        np.linspace(-1, 1, ny + 2)[1:-1],
        np.arange(nyaw) * (2.0 / nyaw) - 1.0,  # yaw u in [-1, 1): one turn
    )
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    U = np.zeros((len(grid), 5))
    U[:, :2] = grid[:, :2]
    U[:, 2:] = _upright_u(objective, grid[:, 2], scale)
    batch = cfg.population * cfg.restarts
    scores = []
    with torch.inference_mode():
        for i in range(0, len(U), batch):
            X = torch.as_tensor(centre + U[i : i + batch] * scale, dtype=torch.float32)
            scores.append(objective.evaluate(X).total.cpu().numpy())
    chosen: list[int] = []
    for i in np.argsort(np.concatenate(scores), kind="stable"):
        if all(_scan_apart(grid[i], grid[j]) for j in chosen):
            chosen.append(int(i))
            if len(chosen) == cfg.restarts:
                break
    return [U[i] for i in chosen], len(U)


def _scan_apart(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two scan grid points (x, y, yaw in u) are distinct starts."""
    return bool(np.abs(a[:2] - b[:2]).max() > _SCAN_SEPARATION_XY or _yaw_apart(a[2], b[2]) > _SCAN_SEPARATION_YAW)


def _upright_u(objective: Objective, yaw_u: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(K, 3) normalised rotation of the upright poses (`upright_rotvecs`) at yaws u (one turn is
    2); exactly (0, 0, yaw u) for a part that stands as its mesh is given, as before there were others."""
    rest = objective.body.rest
    if np.array_equal(rest, np.eye(3)):
        return np.c_[np.zeros((len(yaw_u), 2)), yaw_u]
    return upright_rotvecs(rest, yaw_u * math.pi) / scale[2:]


def _yaw_apart(a: float, b: float) -> float:
    """How far apart two yaws are in u (one turn is 2): -180 and +135 degrees are 45 apart."""
    d = abs(a - b) % 2.0
    return min(d, 2.0 - d)


def _random_starts(objective: Objective, config: DensepackConfig, seed: int) -> list[np.ndarray]:
    """The paper's start: a random upright mean per restart (`upright_rotvecs`)."""
    rng = np.random.default_rng(seed)
    _, scale = search_scale(config)
    starts = []
    for _ in range(config.cma.restarts):
        x, y, yaw = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-1, 1)
        starts.append(np.r_[x, y, _upright_u(objective, np.array([yaw]), scale)[0]])
    return starts


def _restart_seed(seed: int, r: int) -> int:
    """Restart r's seed in a round seeded `seed`: seed * 101 + r, folded into the 32 bits that
    cmaes' numpy generator takes, so that any non-negative seed runs and small ones are unchanged."""
    return (seed * 101 + r) % 2**32


def _run_round(
    objective: Objective,
    config: DensepackConfig,
    seed: int,
    progress: Progress | None,
    generation0: int,
    starts: list[np.ndarray],
    sigma0: float,
) -> _Round:
    """One CMA-ES instance per start, stepped together; each generation is one batched call."""
    cfg = config.cma
    centre, scale = search_scale(config)
    lo = np.array([-1.0, -1.0, -4.0, -4.0, -4.0])
    hi = -lo
    opts, rngs = [], []
    for r, u0 in enumerate(starts):
        opts.append(CMA(mean=u0, sigma=sigma0, population_size=cfg.population, seed=_restart_seed(seed, r)))
        rngs.append(np.random.default_rng(_restart_seed(seed, r)))
    out = _Round()
    n = len(starts)
    best_f = [math.inf] * n
    best_x: list[np.ndarray | None] = [None] * n
    best_ok = [False] * n
    stale = [0] * n
    active = list(range(n))
    scale_t = torch.as_tensor(scale, dtype=torch.float32)
    centre_t = torch.as_tensor(centre, dtype=torch.float32)
    while active and out.generations < cfg.max_generations:
        U = np.concatenate([_ask_population(opts[r], cfg.population, rngs[r], lo, hi) for r in active])
        with torch.inference_mode():
            X = centre_t + torch.as_tensor(U, dtype=torch.float32) * scale_t
            ev = objective.evaluate(X)
            f = ev.total.cpu().numpy().astype(np.float64)
            ok = objective.is_feasible(ev).cpu().numpy()
        Xn = X.numpy()
        if ok.any():
            # near a tight fit the penalised optimum can sit just past a tolerance; the best
            # feasible sample seen is kept as the fallback answer
            i = int(np.argmin(np.where(ok, f, np.inf)))
            if f[i] < out.feasible_f:
                out.feasible_f, out.feasible_x = float(f[i]), Xn[i].copy()
        out.evaluations += len(U)
        out.generations += 1
        still = []
        for k, r in enumerate(active):
            fr = f[k * cfg.population : (k + 1) * cfg.population]
            ur = U[k * cfg.population : (k + 1) * cfg.population]
            opts[r].tell(list(zip(ur, fr, strict=True)))
            okr = ok[k * cfg.population : (k + 1) * cfg.population]
            if okr.any():
                j = int(np.argmin(np.where(okr, fr, np.inf)))
                out.pool.append((float(fr[j]), Xn[k * cfg.population + j].copy()))
            i = int(np.argmin(fr))
            stale[r] = 0 if fr[i] < best_f[r] - cfg.improvement_tol else stale[r] + 1
            if fr[i] < best_f[r]:
                j = k * cfg.population + i
                best_f[r], best_x[r], best_ok[r] = float(fr[i]), Xn[j].copy(), bool(ok[j])
            # TolFun on the population: once half of it scores within tol_fun of its best, the
            # distribution has collapsed and more generations only resample the same point
            collapsed = cfg.tol_fun > 0 and float(np.median(fr) - fr[i]) < cfg.tol_fun
            if stale[r] < cfg.patience and not collapsed and not opts[r].should_stop():
                still.append(r)
        active = still
        out.history.append(min(best_f))
        if progress is not None:
            sig = float(np.mean([opts[r]._sigma for r in active])) if active else 0.0
            progress(generation0 + out.generations, out.history[-1], sig)
    k = int(np.argmin(best_f))
    out.best_f, out.best_x, out.best_ok = best_f[k], best_x[k], best_ok[k]
    out.restart_x = [x for x in best_x if x is not None]
    return out


def plan_cma(
    objective: Objective,
    object_id: str,
    config: DensepackConfig,
    *,
    seed: int | None = None,
    progress: Progress | None = None,
    accept: Accept | None = None,
    rank: Rank | None = None,
) -> PlanResult:
    """Best placement from `restarts` parallel CMA-ES instances (the paper's budget).

    With `start: scan` the first round's restarts begin at `scan_starts`; `start: random` and
    every retry begin at random means with sigma0, as in the paper. When a round finds no feasible
    pose at all, up to `infeasible_retries` further rounds with fresh seeds are run before giving
    up (0 keeps strictly to the paper). `accept`: see `first_accepted`; the fallbacks are the
    best feasible samples of the search, in score order. `rank`: the best `lookahead.candidates`
    distinct feasible poses (`distinct_offers`) are taken in its order instead, and its seconds
    are counted in the plan's.
    """
    cfg = config.cma
    seed = cfg.seed if seed is None else seed
    t0 = time.perf_counter()
    rounds: list[_Round] = []
    scanned = 0
    for n in range(1 + cfg.infeasible_retries):
        done = sum(r.generations for r in rounds)
        s = seed + 7919 * n
        if n == 0 and cfg.start == "scan":
            starts, scanned = scan_starts(objective, config)
            rounds.append(_run_round(objective, config, s, progress, done, starts, cfg.scan_sigma0))
        else:
            starts = _random_starts(objective, config, s)
            rounds.append(_run_round(objective, config, s, progress, done, starts, cfg.sigma0))
        if rounds[-1].feasible_x is not None:
            break
    best = min(rounds, key=lambda r: r.best_f)
    x = best.best_x
    assert x is not None
    generations = sum(r.generations for r in rounds)
    evaluations = scanned + sum(r.evaluations for r in rounds)
    history = [h for r in rounds for h in r.history]
    feasible = [r for r in rounds if r.feasible_x is not None]
    if feasible and not best.best_ok:
        x = min(feasible, key=lambda r: r.feasible_f).feasible_x
        assert x is not None
    result = finish(objective, object_id, "cma", x, time.perf_counter() - t0, generations, evaluations, history)
    with torch.inference_mode():
        result.candidates = objective.pose_matrices(torch.as_tensor(np.stack(best.restart_x), dtype=torch.float32))
    if (accept is None and rank is None) or not result.feasible:
        return result
    pool = sorted((c for r in rounds for c in r.pool), key=lambda c: c[0])
    offers: Iterator[PlanResult] = distinct_offers(objective, result, ((x, None) for _, x in pool))
    if rank is not None:
        t1 = time.perf_counter()
        head = list(islice(offers, config.lookahead.candidates))
        ranked = rank(head) if len(head) > 1 else head
        result.lookahead_seconds = time.perf_counter() - t1
        result.seconds += result.lookahead_seconds
        if accept is None:
            return taken_as(result, ranked[0])
        offers = chain(ranked, offers)
    assert accept is not None
    return first_accepted(result, offers, accept)


def _distinct(x: np.ndarray, others: list[np.ndarray]) -> bool:
    """x differs from every one of `others` by 1 cm in x or y, or by 0.25 rad of rotation: the
    geodesic angle between the orientations, since rotation vectors a turn apart (yaw +pi and
    -pi) are one orientation."""
    if not others:
        return True
    o = np.asarray(others)
    turn = (Rotation.from_rotvec(o[:, 2:]).inv() * Rotation.from_rotvec(x[2:])).magnitude()
    apart = (np.abs(o[:, :2] - x[:2]).max(axis=1) > _OFFER_SEPARATION_XY) | (turn > _OFFER_SEPARATION_ANGLE)
    return bool(apart.all())


def distinct_offers(
    objective: Objective, chosen: PlanResult, fallbacks: Iterable[tuple[np.ndarray, float | None]]
) -> Iterator[PlanResult]:
    """The chosen plan, then each of `fallbacks` ((x, fixed z or None), best first) that is feasible
    once re-scored and distinct from every pose before it (feasible or not), lazily; each with
    its `search_rank`."""
    offered: list[np.ndarray] = [chosen.x]
    yield chosen
    n = 0
    for x, z in fallbacks:
        x = np.asarray(x, np.float64)
        if not _distinct(x, offered):
            continue
        offered.append(x)
        candidate = finish(objective, chosen.object_id, chosen.planner, x, 0.0, 0, 0, z=z)
        if candidate.feasible:
            n += 1
            candidate.search_rank = n
            yield candidate


def taken_as(chosen: PlanResult, taken: PlanResult) -> PlanResult:
    """`taken` (one of `distinct_offers`) carrying the search's effort and record from `chosen`."""
    if taken is not chosen:
        record = ("seconds", "lookahead_seconds", "generations", "evaluations", "history", "stability_relaxed")
        for name in (*record, "candidates"):
            setattr(taken, name, getattr(chosen, name))
    return taken


def first_accepted(chosen: PlanResult, offers: Iterable[PlanResult], accept: Accept) -> PlanResult:
    """The first of `offers` (`distinct_offers`, perhaps reordered) that `accept` takes (the arm
    reaches it). After MAX_OFFERED refusals, or with no offer left, `chosen` marked unreachable.
    An infeasible `chosen` is returned as it is. The checks' seconds are kept apart
    (`accept_seconds`): `seconds` stays the search's, as the paper times it."""
    if not chosen.feasible:
        return chosen
    t0 = time.perf_counter()
    rejected = 0
    taken: PlanResult | None = None
    for candidate in offers:
        if accept(candidate.T_ws_obj):
            taken = candidate
            break
        rejected += 1
        if rejected >= MAX_OFFERED:
            break
    out = taken_as(chosen, taken) if taken is not None else chosen
    out.accept_seconds = time.perf_counter() - t0
    out.rejected, out.reachable = rejected, taken is not None
    return out


def finish(
    objective: Objective,
    object_id: str,
    planner: str,
    x: np.ndarray,
    seconds: float,
    generations: int,
    evaluations: int,
    history: list[float] | None = None,
    z: float | None = None,
) -> PlanResult:
    """Score the chosen x once more and package it, with its feasibility judged by the tolerances.

    z: a fixed height (the HM baseline's); None grounds x on the heightmap, with the lowest point
    taken over the whole cloud (`Objective.exact_z`).
    """
    xt = torch.as_tensor(np.asarray(x, dtype=np.float32)[None])  # the same float32 the search scored
    with torch.inference_mode():
        zt = objective.exact_z(xt) if z is None else torch.tensor([z], dtype=torch.float32)
        ev = objective.evaluate(xt, zt)
    terms = objective.weighted_terms(ev)
    return PlanResult(
        object_id=object_id,
        planner=planner,
        T_ws_obj=objective.pose_matrices(xt, zt)[0],
        x=np.asarray(x, dtype=np.float64),
        z=float(ev.z[0]),
        score=float(ev.total[0]),
        terms=terms,
        feasible=bool(objective.is_feasible(ev)[0]),
        max_penetration=float(ev.max_penetration[0]),
        max_overflow=float(ev.max_overflow[0]),
        tilt=float(ev.tilt[0]),
        seconds=seconds,
        generations=generations,
        evaluations=evaluations,
        history=history or [],
    )
