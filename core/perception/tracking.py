"""Keeping the objects already in the container located, so that C_k can hold what no camera sees.

A placed object is re-registered on every fresh view from where it was last believed to be. A
registration is trusted only when it agrees with what the cameras see: its surface explains
observed points, and almost none of it stands above what a camera sees in the same column (a
camera that sees the floor there sees through where the object is claimed to be). ICP from a
belief far off (an object planned tilted that settled flat) can slide onto a neighbour with a low
residual; the free-space test is what rejects that. ICP from a belief that is right can slide too,
along a shape seen in part (a half-hidden banana along its own arc), so the belief competes with
its re-fit on the same view and the one that agrees better stays. ICP also takes a neighbour's
points for its own: an object that registers nowhere on the whole view is registered again on
what the others, registered first, leave unexplained (`track_placed`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core.geometry import transform_points
from core.perception.identify import ModelCloud, refine_pose, yaw_pose

#: model points this close to an observed point are explained by it (m)
EXPLAINED_DISTANCE = 0.003
#: a model point this far above what a camera sees in its column is seen through (m)
SEEN_THROUGH = 0.006
#: a pose is trusted when at most this share of its points in seen columns is seen through, and
#: at least EXPLAINED_SHARE of them are explained
MAX_SEEN_THROUGH = 0.05
EXPLAINED_SHARE = 0.2
#: ICP correspondence distance from the last belief (m), and from the wider search's starts
TRACK_DISTANCE = 0.008
SEARCH_DISTANCE = 0.024
#: the wider search turns each starting orientation by these yaws (rad)
SEARCH_YAWS = np.radians([-20.0, 0.0, 20.0])
#: observed points this close to a registered neighbour's surface are the neighbour's (m)
CLAIM_DISTANCE = 0.004


@dataclass
class View:
    """One fresh view of the container, in ws: what is seen and the highest point per column."""

    observed: np.ndarray  # (N, 3) the container's points as seen
    tops: np.ndarray  # (nx, ny) highest seen z per `cell` column, -inf where nothing is seen
    cell: float
    tree: cKDTree | None  # of `observed`

    @classmethod
    def of(cls, observed: np.ndarray, seen: np.ndarray, size: tuple[float, float], cell: float) -> View:
        """seen: every point over the container, its floor included (a floor point shows a column empty)."""
        shape = (int(np.ceil(size[0] / cell)), int(np.ceil(size[1] / cell)))
        tops = np.full(shape, -np.inf)
        ij, inside = _cells(seen, cell, shape)
        np.maximum.at(tops, (ij[inside, 0], ij[inside, 1]), seen[inside, 2])
        return cls(observed, tops, cell, cKDTree(observed) if len(observed) else None)

    def columns(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(inside, top): which points lie over the grid, and the seen top of each one's column."""
        ij, inside = _cells(points, self.cell, self.tops.shape)
        top = np.full(len(points), -np.inf)
        top[inside] = self.tops[ij[inside, 0], ij[inside, 1]]
        return inside, top

    def unseen(self, points: np.ndarray) -> np.ndarray:
        """The points over the grid whose column no camera sees at all."""
        inside, top = self.columns(points)
        return points[inside & ~np.isfinite(top)]

    def agreement(self, points: np.ndarray) -> tuple[float, float]:
        """(seen-through share, explained share) of surface `points` in the columns a camera sees."""
        _, top = self.columns(points)
        seen = np.isfinite(top)
        if not seen.any() or self.tree is None:
            return 0.0, 0.0
        through = float(np.mean(points[seen, 2] > top[seen] + SEEN_THROUGH))
        explained = float(np.mean(self.tree.query(points[seen], distance_upper_bound=EXPLAINED_DISTANCE)[0] < np.inf))
        return through, explained

    def score(self, points: np.ndarray) -> float | None:
        """How well surface `points` agree with the view (explained share less seen-through
        share), None when they do not agree at all."""
        through, explained = self.agreement(points)
        agrees = through <= MAX_SEEN_THROUGH and explained >= EXPLAINED_SHARE
        return explained - through if agrees else None

    def trusts(self, points: np.ndarray) -> bool:
        return self.score(points) is not None

    def without(self, surfaces: np.ndarray) -> View:
        """This view less the observed points within CLAIM_DISTANCE of `surfaces` (N, 3): what
        those objects do not explain. The column tops stay: a camera saw what it saw."""
        if len(surfaces) == 0 or len(self.observed) == 0:
            return self
        near = cKDTree(surfaces).query(self.observed, distance_upper_bound=CLAIM_DISTANCE)[0]
        rest = self.observed[~np.isfinite(near)]
        return View(rest, self.tops, self.cell, cKDTree(rest) if len(rest) else None)


def _cells(points: np.ndarray, cell: float, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(ij, inside): each point's `cell` column, and whether it lies on a grid of that shape."""
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    return ij, np.all((ij >= 0) & (ij < shape), axis=1)


def _starts(model: ModelCloud, T_belief: np.ndarray) -> list[np.ndarray]:
    """The wider search's starting poses: the belief and each rest at the belief's yaw, each turned
    by SEARCH_YAWS about the model's centroid, the centroid kept where the belief has it; each
    rest also lying on the floor there (an object planned leaning that fell flat lies lower than
    the search reaches)."""
    centroid = model.points.mean(axis=0)
    at = T_belief[:3, :3] @ centroid + T_belief[:3, 3]
    starts = []
    for n, R in enumerate([T_belief[:3, :3], *model.rests]):
        turn = T_belief[:3, :3] @ R.T  # the rest turned to the belief's heading
        R0 = yaw_pose(float(np.arctan2(turn[1, 0], turn[0, 0])))[:3, :3] @ R
        heights = [at[2]]
        on_floor = float((R0 @ centroid)[2] - (model.points @ R0.T)[:, 2].min())
        if n > 0 and abs(on_floor - at[2]) > SEARCH_DISTANCE / 2:
            heights.append(on_floor)
        for z in heights:
            for yaw in SEARCH_YAWS:
                T = np.eye(4)
                T[:3, :3] = yaw_pose(float(yaw))[:3, :3] @ R0
                T[:3, 3] = np.r_[at[:2], z] - T[:3, :3] @ centroid
                starts.append(T)
    return starts


def track(view: View, model: ModelCloud, T_belief: np.ndarray, iterations: int) -> np.ndarray | None:
    """T_ws_obj of a placed object on this view, starting from where it was believed to be; None
    when no registration agrees with the view (too little of it shows, or it moved away)."""
    T_fit, _ = refine_pose(view.observed, model, T_belief, max_distance=TRACK_DISTANCE, iterations=iterations)
    best = _best(view, model, [T_belief, T_fit])
    if best is not None:
        return best
    wider = [
        refine_pose(view.observed, model, s, max_distance=SEARCH_DISTANCE, iterations=iterations)[0]
        for s in _starts(model, T_belief)
    ]
    return _best(view, model, wider)


def track_placed(
    view: View, placed: Sequence[tuple[ModelCloud, np.ndarray]], iterations: int
) -> list[np.ndarray | None]:
    """T_ws_obj of each (model, belief) on this view, None where no registration agrees.

    One that agrees with nothing on the whole view is tracked again on what the ones that do leave
    unexplained: a YCB banana rolled 8 deg by the push, half of it hidden behind the wall, slid onto
    the can beside it from 15 mm off, and registered within 1 mm once the can's points were gone.
    """
    found = [track(view, model, T, iterations) for model, T in placed]
    lost = [n for n, T in enumerate(found) if T is None]
    if lost and len(lost) < len(found):
        claimed = [transform_points(T, m.points) for (m, _), T in zip(placed, found, strict=True) if T is not None]
        rest = view.without(np.concatenate(claimed))
        for n in lost:
            found[n] = second_look(rest, placed[n][0], placed[n][1], iterations)
    return found


def second_look(rest: View, model: ModelCloud, T_belief: np.ndarray, iterations: int) -> np.ndarray | None:
    """`track` on a view with the neighbours' points taken away, trusted only within SEARCH_DISTANCE
    of the belief (centroid): what is left may be an object no model stands for, and a lost
    object's wider search should not settle on it from afar."""
    T = track(rest, model, T_belief, iterations)
    if T is None:
        return None
    centroid = model.points.mean(axis=0)
    shift = (T[:3, :3] - T_belief[:3, :3]) @ centroid + T[:3, 3] - T_belief[:3, 3]
    return T if np.linalg.norm(shift) <= SEARCH_DISTANCE else None


def _best(view: View, model: ModelCloud, poses: list[np.ndarray]) -> np.ndarray | None:
    """The pose that agrees best with the view (the first on a tie); None when none agrees."""
    scored = [(view.score(transform_points(T, model.points)), T) for T in poses]
    agreeing = [(score, T) for score, T in scored if score is not None]
    return max(agreeing, key=lambda st: st[0])[1] if agreeing else None
