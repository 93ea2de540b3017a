"""Lookahead (beyond the paper): choose among the search's best distinct poses by the room each
leaves for the objects still to come.

The paper places greedily: the pose that scores best for this object alone. On the YCB set that
pose can wall off the floor the next objects need (the banana's arc wrapped round the soup can
and left the potted meat can and the pudding box no place). Here the search's best `candidates`
distinct feasible poses are each followed by a heightmap-only greedy fill of the coming objects,
Wang & Hauser's rule on a coarse grid: an object's and its fingers' bottoms rest on the
heightmap, its top must stay below the height limit, and its top raises the heightmap. The pose
whose fill fits the most volume is taken; ties go to the search's own order (its score).
The fill is a forecast, not a plan: the next object is searched for again with the full
objective. It costs some 0.2 s per object on this 2-core CPU (docs/benchmarks.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.spatial.transform import Rotation

from core.catalog import CatalogObject
from core.config import DensepackConfig
from core.geometry import transform_points
from core.heightmap import CELL_SLACK, heightmap_from_points
from core.planner import PlanResult
from core.push import consolidate
from core.scene import ContainerState, PlanningBody, upright_rotvecs


@dataclass(frozen=True)
class FillShape:
    """One upright yaw of an object on the lookahead grid, anchored whole cells before the object's
    xy minimum so that the fingers fit: the cells' lowest object-or-finger z (inf where empty), the
    cells' highest object z (-inf where empty), how far object and fingers reach from the anchor,
    and the object's top z."""

    bottom: np.ndarray  # (fa, fb)
    top: np.ndarray  # (fa, fb)
    reach: np.ndarray  # (2,) the fingers' and the object's xy extent from the anchor
    object_top: float


def fill_shapes(body: PlanningBody, cloud: np.ndarray, cell: float, yaws: int) -> list[FillShape]:
    """The object's `yaws` upright poses (its rest turned about the vertical) on a `cell` grid.

    body: its planning body (`surface`: object and finger samples; object only for ablation A3);
    cloud: (N, 3) the object's cloud in its frame. The object's own cells are counted as HM
    counts them (`object_heightmaps`: a 60 mm part is 6 cells of 10 mm, not 7), the fingers'
    beside them in whole cells."""
    rotations = Rotation.from_rotvec(upright_rotvecs(body.rest, np.arange(yaws) * (2 * np.pi / yaws))).as_matrix()
    shapes = []
    for R in rotations:
        both, obj = body.surface @ R.T, cloud @ R.T
        o_lo, o_hi = obj[:, :2].min(axis=0), obj[:, :2].max(axis=0)
        o_cells = np.maximum(np.ceil((o_hi - o_lo - CELL_SLACK) / cell).astype(np.int64), 1)
        shift = np.maximum(np.ceil((o_lo - both[:, :2].min(axis=0) - CELL_SLACK) / cell).astype(np.int64), 0)
        o_ij = np.minimum(np.floor((obj[:, :2] - o_lo) / cell).astype(np.int64), o_cells - 1) + shift
        # (a sample within the slack of a whole cell before the object is in the first cell)
        b_ij = np.maximum(np.floor((both[:, :2] - o_lo) / cell).astype(np.int64) + shift, 0)
        # a sample within the object's extent (a finger pad on its far face) shares its cells
        within = (both[:, :2] >= o_lo - CELL_SLACK) & (both[:, :2] <= o_hi + CELL_SLACK)
        b_ij = np.where(within, np.minimum(b_ij, shift + o_cells - 1), b_ij)
        size = np.maximum(o_ij.max(axis=0), b_ij.max(axis=0)) + 1
        bottom = np.full(size, np.inf)
        np.minimum.at(bottom, (o_ij[:, 0], o_ij[:, 1]), obj[:, 2])
        np.minimum.at(bottom, (b_ij[:, 0], b_ij[:, 1]), both[:, 2])
        top = np.full(size, -np.inf)
        np.maximum.at(top, (o_ij[:, 0], o_ij[:, 1]), obj[:, 2])
        lo = o_lo - shift * cell
        shapes.append(FillShape(bottom, top, both[:, :2].max(axis=0) - lo, float(obj[:, 2].max())))
    return shapes


def fill_once(h: np.ndarray, shapes: list[FillShape], config: DensepackConfig, cell: float) -> np.ndarray | None:
    """The heightmap h (nx, ny) after HM's best pose of one object (`fill_shapes`), or None when
    no pose keeps the object inside the planform and below the height limit."""
    W, D, _ = config.container.inner
    nx, ny = h.shape
    best: tuple[float, int, int, FillShape, float] | None = None
    for s in shapes:
        fa, fb = s.bottom.shape
        if fa > nx or fb > ny:
            continue
        win = sliding_window_view(h, (fa, fb))
        Z = np.max(win - s.bottom, axis=(2, 3))  # empty cells are -inf: no constraint
        raised = np.maximum(win, s.top + Z[:, :, None, None]).sum(axis=(2, 3)) - win.sum(axis=(2, 3))
        i, j = np.meshgrid(np.arange(Z.shape[0]), np.arange(Z.shape[1]), indexing="ij")
        ok = Z + s.object_top <= config.container.height_limit
        # the fingers too stay inside the planform, not only inside its grid (whose last cells
        # run past the walls): the search keeps the gripper inside the walls below the rim
        ok &= (i * cell + s.reach[0] <= W) & (j * cell + s.reach[1] <= D)
        if not ok.any():
            continue
        score = np.where(ok, raised + config.hm.tie_break * (i + j), np.inf)
        a, b = (int(v) for v in np.unravel_index(int(np.argmin(score)), score.shape))
        if best is None or score[a, b] < best[0]:
            best = (float(score[a, b]), a, b, s, float(Z[a, b]))
    if best is None:
        return None
    _, a, b, s, z = best
    out = h.copy()
    window = out[a : a + s.top.shape[0], b : b + s.top.shape[1]]
    np.maximum(window, s.top + z, out=window)
    return out


Coming = Sequence[tuple[CatalogObject, list[FillShape]]]


def fill_volume(h: np.ndarray, coming: Coming, config: DensepackConfig) -> float:
    """m3 of the coming objects (in their order) that the greedy heightmap fill fits into h."""
    volume = 0.0
    for obj, shapes in coming:
        after = fill_once(h, shapes, config, config.lookahead.cell)
        if after is not None:
            h, volume = after, volume + obj.volume
    return volume


def rank_by_lookahead(
    plans: list[PlanResult],
    obj: CatalogObject,
    pushed_body: PlanningBody | None,
    state: ContainerState,
    coming: Coming,
    config: DensepackConfig,
) -> list[PlanResult]:
    """`plans` (feasible, distinct, the search's order) most forecast volume first; each plan
    records its forecast (`lookahead_volume`). pushed_body: the object's own body for the modelled
    consolidation push (None: no push), so the forecast starts where the object will end up."""
    W, D, _ = config.container.inner
    cell = config.lookahead.cell
    # C_k's map once: a union's heightmap is the cellwise max of its parts'
    placed = heightmap_from_points(state.cloud.reshape(-1, 3), (W, D), cell)
    volumes = []
    for plan in plans:
        T = plan.T_ws_obj
        if pushed_body is not None:
            T, _ = consolidate(pushed_body, T, state, config)
        h = np.maximum(placed, heightmap_from_points(transform_points(T, obj.cloud), (W, D), cell))
        volumes.append(fill_volume(h, coming, config))
        plan.lookahead_volume = volumes[-1]
    order = np.argsort(-np.asarray(volumes), kind="stable")  # ties keep the search's order
    return [plans[i] for i in order]
