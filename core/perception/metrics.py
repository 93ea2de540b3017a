"""How good a perceived pose is, symmetry-aware: a turn that maps an object onto itself is no error."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from core.geometry import tilt_between, transform_points

#: a discrete symmetry turns the object at least this far
MIN_DISCRETE_TURN = np.radians(20.0)
#: tolerance (m) for deciding that a turn maps a mesh's surface onto itself, on this many samples
#: (a catalog object's own cloud, 800-2600 points, is too sparse: it found a mug four-fold)
SYMMETRY_TOLERANCE = 0.0003
SYMMETRY_SAMPLES = 6000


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


def mesh_samples(mesh: trimesh.Trimesh) -> np.ndarray:
    """The dense surface samples (SYMMETRY_SAMPLES, 3) that symmetries and pose errors are judged on."""
    return trimesh.sample.sample_surface(mesh, SYMMETRY_SAMPLES, seed=0)[0]


def mesh_symmetry(mesh: trimesh.Trimesh) -> Symmetry:
    """`symmetries` of a mesh, on its dense samples."""
    return symmetries(mesh_samples(mesh), SYMMETRY_TOLERANCE)


def tilt_up_to_symmetry(R_a: np.ndarray, R_b: np.ndarray, symmetry: Symmetry) -> float:
    """How far (rad) orientation R_b is turned over from R_a (the angle between world up as each
    sees it in the object's frame, as geometry.tilt_between), the least over the turns that map
    the object onto itself: a sphere never turns over, and a body of revolution only as far as
    its axis tilts (an orange rolled 90 deg, or a can on its side rolled about its axis, rests as
    planned)."""
    up_a, up_b = np.asarray(R_a)[2, :3], np.asarray(R_b)[2, :3]
    if symmetry.kind == "sphere":
        return 0.0
    if symmetry.kind == "revolution":
        return abs(float(np.arccos(np.clip(up_a[2], -1.0, 1.0)) - np.arccos(np.clip(up_b[2], -1.0, 1.0))))
    return min(tilt_between(R_a, np.asarray(R_b) @ S) for S in (np.eye(3), *symmetry.turns))  # R_b S: the same shape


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
