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


def inside_container(points_ws: np.ndarray, container: ContainerConfig, tol: float = 0.001) -> bool:
    """Binary in/out: fully within the planform and below the height limit (the vase height)."""
    W, D, _ = container.inner
    lo, hi = points_ws.min(axis=0), points_ws.max(axis=0)
    return bool(
        lo[0] >= -tol
        and lo[1] >= -tol
        and lo[2] >= -tol
        and hi[0] <= W + tol
        and hi[1] <= D + tol
        and hi[2] <= container.height_limit + tol
    )


def utilisation(placed_volume: float, set_volume: float) -> float:
    """Volume of placed objects over the volume of the whole set, 0-1."""
    return placed_volume / set_volume if set_volume > 0 else 0.0


def fill_density(placed_volume: float, container: ContainerConfig) -> float:
    """Placed volume over the container planform times the height limit, 0-1."""
    W, D, _ = container.inner
    return placed_volume / (W * D * container.height_limit)
