"""Heightmaps of the container configuration and analytic z grounding (paper Eq. zground)."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch

#: metres of float noise allowed in counting the cells a part spans: a float32 mesh's 90 mm side
#: reads 90.000004 mm, which is not a cell more
CELL_SLACK = 1e-6


def grid_shape(inner_xy: tuple[float, float], cell: float) -> tuple[int, int]:
    """Cells covering the container planform (the last row/column may be partial)."""
    return math.ceil(inner_xy[0] / cell - 1e-9), math.ceil(inner_xy[1] / cell - 1e-9)


def heightmap_from_points(points: np.ndarray, inner_xy: tuple[float, float], cell: float) -> np.ndarray:
    """Max z per cell of a cloud in ws; the empty floor is 0.

    points: (N, 3) in ws, metres -> (nx, ny) heights, metres. Points outside the planform are ignored.
    """
    nx, ny = grid_shape(inner_xy, cell)
    h = np.zeros((nx, ny))
    if len(points) == 0:
        return h
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    ij, z = ij[inside], points[inside, 2]
    np.maximum.at(h, (ij[:, 0], ij[:, 1]), np.maximum(z, 0.0))
    return h


def overhead_heightmap(points: np.ndarray, inner_xy: tuple[float, float], cell: float, reach: float) -> np.ndarray:
    """Per cell, the highest point of the cloud within `reach` (xy, metres) of it: what a part
    lowered straight down into that cell could scrape. (nx, ny) metres, the empty floor 0."""
    from scipy.ndimage import maximum_filter

    h = heightmap_from_points(points, inner_xy, cell)
    r = int(np.floor(reach / cell + 1e-9))
    if r == 0:
        return h
    i, j = np.mgrid[-r : r + 1, -r : r + 1]
    return maximum_filter(h, footprint=i * i + j * j <= (reach / cell) ** 2 + 1e-9, mode="constant", cval=0.0)


def floor_occupancy(h: np.ndarray, threshold: float = 0.005) -> float:
    """Fraction of the floor covered by something taller than `threshold` metres."""
    return float((h > threshold).mean())


def cell_heights_xy(h: torch.Tensor, x: torch.Tensor, y: torch.Tensor, cell: float) -> torch.Tensor:
    """Heightmap value under each point; points beyond the planform read the nearest edge cell.

    h: (nx, ny); x, y: (...) ws coordinates, metres (coordinate planes) -> (...) heights, metres.
    """
    nx, ny = h.shape
    # float index arithmetic and index_select: several times faster than long tensors and h[i, j]
    i = (x / cell).floor_().clamp_(0.0, nx - 1)
    j = (y / cell).floor_().clamp_(0.0, ny - 1)
    flat = i.mul_(ny).add_(j).long()
    return h.reshape(-1).index_select(0, flat.reshape(-1)).view(flat.shape)


def ground_z(
    h: torch.Tensor,
    rotated: torch.Tensor,
    xy: torch.Tensor,
    cell: float,
    rule: Literal["paper", "per_cell"] = "paper",
    lowest: torch.Tensor | None = None,
) -> torch.Tensor:
    """Height z* that drops rotated objects onto the heightmap.

    h: (nx, ny) heightmap; rotated: (B, 3, N) object points rotated about the object origin (not
    yet translated), as coordinate planes; xy: (B, 2) candidate origins in ws -> (B,) z*, metres.
    lowest: (B,) the rotated object's lowest z when it is known from a fuller point set.

    "paper": z* = max over footprint cells of h - min_p (R p)_z  (Eq. zground).
    "per_cell": z* = max_p (h(cell(p)) - (R p)_z), the lowest drop that clears every cell.
    """
    under = cell_heights_xy(h, rotated[:, 0] + xy[:, :1], rotated[:, 1] + xy[:, 1:2], cell)  # (B, N)
    if rule == "paper":
        low = rotated[:, 2].amin(dim=1) if lowest is None else lowest
        return under.amax(dim=1) - low
    return (under - rotated[:, 2]).amax(dim=1)
