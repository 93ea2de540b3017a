"""Packing metrics (paper Sec. metrics): utilisation, fill density, objects packed."""

from __future__ import annotations

import numpy as np

from core.config import ContainerConfig

#: failure categories, paper Sec. Execution Robustness
FAILURES = (
    "optimizer-infeasible",
    "grasp failure",
    "approach collision",
    "insertion abort",
    "post-release disturbance",
)


#: metres a part may read below the floor and still count as in: the floor is solid, and
#: pybullet's contacts let a loaded part rest in it (the support under a full stack, 0.89 mm
#: over 263 final poses of a full paper run; past 1 mm in a run with a wider stability margin)
FLOOR_PENETRATION = 0.003


def inside_container(points_ws: np.ndarray, container: ContainerConfig, tol: float = 0.001) -> bool:
    """Binary in/out: fully within the planform and below the height limit (the vase height),
    `tol` either way; below the floor only past FLOOR_PENETRATION (a fault, not a rest)."""
    W, D, _ = container.inner
    lo, hi = points_ws.min(axis=0), points_ws.max(axis=0)
    return bool(
        lo[0] >= -tol
        and lo[1] >= -tol
        and lo[2] >= -max(tol, FLOOR_PENETRATION)
        and hi[0] <= W + tol
        and hi[1] <= D + tol
        and hi[2] <= container.height_limit + tol
    )


def outside_extent(points_ws: np.ndarray, container: ContainerConfig) -> str | None:
    """None when `points_ws` lie inside the container (`inside_container`); else their extent,
    "x lo..hi, y lo..hi, z lo..hi" in ws millimetres, for a record that says where they ended."""
    if inside_container(points_ws, container):
        return None
    lo, hi = points_ws.min(axis=0) * 1000, points_ws.max(axis=0) * 1000
    return ", ".join(f"{n} {a:.0f}..{b:.0f}" for n, a, b in zip("xyz", lo, hi, strict=True))


def utilisation(placed_volume: float, set_volume: float) -> float:
    """Volume of placed objects over the volume of the whole set, 0-1."""
    return placed_volume / set_volume if set_volume > 0 else 0.0


def fill_density(placed_volume: float, container: ContainerConfig) -> float:
    """Placed volume over the container planform times the height limit, 0-1."""
    W, D, _ = container.inner
    return placed_volume / (W * D * container.height_limit)
