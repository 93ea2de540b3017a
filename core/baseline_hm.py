"""Wang & Hauser heightmap minimisation (the paper's HM baseline), vectorised over positions.

Per yaw: bottom and top heightmaps Hb, Ht of the rotated object on the HM grid; for every grid
offset, Z = max over the footprint of (h - Hb); the resulting heightmap is max(h, Ht + Z);
score = sum of that heightmap + c * (i + j) (bottom-left tie-break); lowest wins. Candidates
are then checked, best first, with the planner's own composite-body collision and bounds test
as a hard filter, so a comparison with CMA-ES isolates search and scoring.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from itertools import chain

import numpy as np
import torch
from numpy.lib.stride_tricks import sliding_window_view
from scipy.spatial.transform import Rotation

from core.config import DensepackConfig, HMGrid
from core.heightmap import CELL_SLACK, heightmap_from_points
from core.objective import Objective
from core.planner import Accept, PlanResult, distinct_offers, finish, first_accepted
from core.scene import ContainerState, upright_rotvecs


def object_heightmaps(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bottom and top heightmaps of an object cloud on a grid anchored at its xy minimum.

    points: (N, 3), already rotated, object-origin frame -> Hb, Ht: (fa, fb) metres, NaN
    where the footprint is empty; and the anchor (2,) = xy minimum.
    """
    lo = points[:, :2].min(axis=0)
    rel = (points[:, :2] - lo) / cell
    # a part spanning a whole number of cells fills that many: the points on its far face belong
    # to the last cell, not to one more (a 70 mm box on 5 mm cells is 14 wide, not 15), with a
    # micron's slack for float noise (the printed L's float32 mesh spans 90.000004 mm: 18 cells)
    fa, fb = np.maximum(np.ceil((rel.max(axis=0) * cell - CELL_SLACK) / cell).astype(np.int64), 1)
    ij = np.minimum(np.floor(rel).astype(np.int64), [fa - 1, fb - 1])
    Hb = np.full((fa, fb), np.inf)
    Ht = np.full((fa, fb), -np.inf)
    np.minimum.at(Hb, (ij[:, 0], ij[:, 1]), points[:, 2])
    np.maximum.at(Ht, (ij[:, 0], ij[:, 1]), points[:, 2])
    empty = ~np.isfinite(Hb)
    Hb[empty], Ht[empty] = np.nan, np.nan
    return Hb, Ht, lo


def _yaw_matrix(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def hm_candidates(
    cloud: np.ndarray,
    state: ContainerState,
    config: DensepackConfig,
    grid: HMGrid,
    search_point: np.ndarray | None = None,
    rest: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (yaw, grid offset) inside the container, scored by HM.

    cloud: (N, 3) object cloud in its frame; search_point: the object-frame point the search
    vectors' x, y place (`PlanningBody.search_point`; None: the origin); rest: the mesh frame to
    the part's rest pose (`PlanningBody.rest`; None: its mesh stands as given), which every yaw
    turns (`upright_rotvecs`). -> x: (K, 5) search vectors (x, y, rotation vector), z: (K,) HM
    heights, score: (K,).
    """
    W, D, _ = config.container.inner
    h = heightmap_from_points(state.cloud, (W, D), grid.cell)
    nx, ny = h.shape
    base = h.sum()
    psis = np.arange(grid.yaws) * (2 * np.pi / grid.yaws)
    rest = np.eye(3) if rest is None else rest
    turns = upright_rotvecs(rest, psis)
    # a part that stands as its mesh is given turns by exact yaw matrices, as before rest poses
    level = np.array_equal(rest, np.eye(3))
    rotations = np.stack([_yaw_matrix(psi) for psi in psis]) if level else Rotation.from_rotvec(turns).as_matrix()
    point = np.zeros(3) if search_point is None else search_point
    xs, zs, scores = [], [], []
    for R, turn in zip(rotations, turns, strict=True):
        pts = cloud @ R.T
        Hb, Ht, lo = object_heightmaps(pts, grid.cell)
        fa, fb = Hb.shape
        if fa > nx or fb > ny:
            continue
        win = sliding_window_view(h, (fa, fb))  # (nx - fa + 1, ny - fb + 1, fa, fb)
        Z = np.nanmax(np.where(np.isnan(Hb), -np.inf, win - Hb), axis=(2, 3))
        raised = np.where(np.isnan(Ht), 0.0, np.maximum(win, Ht + Z[:, :, None, None]) - win)
        i, j = np.meshgrid(np.arange(Z.shape[0]), np.arange(Z.shape[1]), indexing="ij")
        score = base + raised.sum(axis=(2, 3)) + config.hm.tie_break * (i + j)
        # the true object extent must lie inside the planform and below the height limit
        ox = i * grid.cell - lo[0]
        oy = j * grid.cell - lo[1]
        ext = pts[:, :2].max(axis=0) - lo
        inside = (ox + lo[0] >= 0) & (ox + lo[0] + ext[0] <= W) & (oy + lo[1] + ext[1] <= D)
        inside &= Z + pts[:, 2].max() <= config.container.height_limit
        k = inside.ravel()
        n = int(k.sum())
        sx, sy = (point[None] @ R.T)[0, :2]
        xs.append(np.c_[ox.ravel()[k] + sx, oy.ravel()[k] + sy, np.tile(turn, (n, 1))])
        zs.append(Z.ravel()[k])
        scores.append(score.ravel()[k])
    if not xs:
        return np.zeros((0, 5)), np.zeros(0), np.zeros(0)
    return np.concatenate(xs), np.concatenate(zs), np.concatenate(scores)


def _passed_batches(
    objective: Objective, x: np.ndarray, z: np.ndarray, order: np.ndarray, batch: int
) -> Iterator[tuple[int, np.ndarray]]:
    """HM's order through the composite-body hard filter, lazily a batch at a time: per batch, the
    candidates checked so far and the indices of this batch's that pass."""
    for s in range(0, len(order), batch):
        idx = order[s : s + batch]
        with torch.inference_mode():
            ev = objective.evaluate(torch.as_tensor(x[idx], dtype=torch.float32), torch.as_tensor(z[idx]))
        yield s + len(idx), idx[objective.is_feasible(ev).cpu().numpy()]


def plan_hm(
    objective: Objective,
    object_id: str,
    cloud: np.ndarray,
    state: ContainerState,
    config: DensepackConfig,
    grid: HMGrid,
    name: str,
    accept: Accept | None = None,
) -> PlanResult:
    """HM's best candidate that passes the composite-body hard filter (and `accept`, where given:
    the next ones that pass the filter are its fallbacks, as in `first_accepted`)."""
    t0 = time.perf_counter()
    x, z, score = hm_candidates(cloud, state, config, grid, objective.body.search_point, objective.body.rest)
    order = np.argsort(score, kind="stable")
    batches = _passed_batches(objective, x, z, order, config.hm.filter_batch)
    checked = 0
    for checked, passed in batches:
        if len(passed):
            k = passed[0]
            plan = finish(objective, object_id, name, x[k], time.perf_counter() - t0, 1, checked, z=float(z[k]))
            if accept is None:
                return plan
            # the fallbacks: the rest of the order that passes the filter, this batch first; the
            # same generator goes on filtering only as far as first_accepted asks
            rest = chain(passed[1:], (j for _, more in batches for j in more))
            return first_accepted(plan, distinct_offers(objective, plan, ((x[j], float(z[j])) for j in rest)), accept)
    # nothing passes: report HM's own best so the failure can be inspected
    k = order[0] if len(order) else None
    if k is None:
        W, D, _ = config.container.inner
        centre = np.r_[W / 2, D / 2, upright_rotvecs(objective.body.rest, np.zeros(1))[0]]
        return finish(objective, object_id, name, centre, time.perf_counter() - t0, 1, 0)
    return finish(objective, object_id, name, x[k], time.perf_counter() - t0, 1, checked, z=float(z[k]))
