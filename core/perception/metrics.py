"""How good a perceived pose is, symmetry-aware: a turn that maps an object onto itself is no error."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core.geometry import transform_points

#: a discrete symmetry turns the object at least this far
MIN_DISCRETE_TURN = np.radians(20.0)


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


@dataclass(frozen=True)
class Symmetry:
    """How a shape maps onto itself: "none", "discrete" (the listed turns about its z axis through
    the centroid), "revolution" (every turn about that axis) or "sphere" (every rotation)."""

    kind: str
    turns: tuple[np.ndarray, ...] = ()


def symmetries(points: np.ndarray, tolerance: float, step: float = np.radians(5.0)) -> Symmetry:
    """The rotations about the object's centroid that map its surface samples onto themselves
    within `tolerance` metres (mean nearest-neighbour distance beyond the sampling's own)."""
    # two interleaved halves of the samples: turning one onto the other is judged against how far
    # apart two samplings of the same surface already are
    a, b = points[::2], points[1::2]
    tree = cKDTree(b)
    centre = points.mean(axis=0)
    baseline = float(tree.query(a)[0].mean())
    angles = np.arange(step, 2 * np.pi - step / 2, step)

    def maps_onto_itself(R: np.ndarray) -> bool:
        return float(tree.query((a - centre) @ R.T + centre)[0].mean()) < baseline + tolerance

    turns = [t for t in angles if maps_onto_itself(_rot(2, t))]
    if len(turns) == len(angles):
        if all(maps_onto_itself(_rot(0, t)) for t in angles[::6]):
            return Symmetry("sphere")
        return Symmetry("revolution")
    # a discrete symmetry is a distinct turn; a few degrees either side of none is not one
    distinct = tuple(_rot(2, t) for t in turns if min(t, 2 * np.pi - t) >= MIN_DISCRETE_TURN)
    return Symmetry("discrete", distinct) if distinct else Symmetry("none")


def pose_error(
    T_est: np.ndarray, T_true: np.ndarray, points: np.ndarray, symmetry: Symmetry
) -> tuple[float, float, float]:
    """(centroid error m, rotation error rad, ADD-S m) of T_est against T_true (both T_base_obj).

    The rotation error is the smallest over the object's symmetries (for a body of revolution the
    angle between the axes, for a sphere none); the centroid does not move under them. ADD-S:
    mean distance from each model point at T_est to the nearest at T_true."""
    c = points.mean(axis=0)
    centroid = float(np.linalg.norm(transform_points(T_est, c[None]) - transform_points(T_true, c[None])))
    R_rel = T_true[:3, :3].T @ T_est[:3, :3]
    if symmetry.kind == "sphere":
        angle = 0.0
    elif symmetry.kind == "revolution":
        angle = float(np.arccos(np.clip(R_rel[2, 2], -1.0, 1.0)))
    else:
        angle = min(
            float(np.arccos(np.clip((np.trace(S.T @ R_rel) - 1) / 2, -1.0, 1.0))) for S in (np.eye(3), *symmetry.turns)
        )
    add_s = float(cKDTree(transform_points(T_true, points)).query(transform_points(T_est, points))[0].mean())
    return centroid, angle, add_s
