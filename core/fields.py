"""Precomputed distance fields that turn sphere-tree queries into one gather per point.

Each cell stores the distance at its centre and the gradient there; a query reads its cell
and extrapolates to first order, which is exact for a single sphere and close elsewhere
(tests compare it with the exact pairwise definitions).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

FAR = 1.0  # metres: reported for queries outside a field's box, beyond any penetration


@dataclass(frozen=True)
class DistanceField:
    """Distances on a regular grid.

    origin: (3,) corner of cell (0, 0, 0), metres; data: (nx*ny*nz, 4) per cell, the gradient
    times the cell size g (columns 1-3) and the distance at the cell's corner by that gradient,
    d_centre - g . (0.5, 0.5, 0.5) (column 0), so a query is d = data0 + g . (rel - cell index).
    outside: "far" fields carry a one-cell border of FAR (gradient 0) that clamped queries from
    beyond the box land on; "extend" fields clamp and add the distance to the box.
    """

    origin: torch.Tensor
    cell: float
    shape: tuple[int, int, int]
    data: torch.Tensor
    outside: str
    _hi: torch.Tensor = field(init=False, repr=False)
    _strides: torch.Tensor = field(init=False, repr=False)

    def __post_init__(self) -> None:
        nx, ny, nz = self.shape
        dev = self.data.device
        object.__setattr__(self, "_hi", torch.tensor([nx - 1, ny - 1, nz - 1], dtype=torch.float32, device=dev))
        object.__setattr__(self, "_strides", torch.tensor([ny * nz, nz, 1], dtype=torch.float32, device=dev))

    def query(self, p: torch.Tensor) -> torch.Tensor:
        """p: (..., 3) metres, in the field's frame -> (...) distances, metres."""
        rel = (p - self.origin) * (1.0 / self.cell)
        idx_c = torch.clamp(torch.floor(rel), min=torch.zeros_like(self._hi), max=self._hi)
        row = self.data[(idx_c @ self._strides).long()]  # (..., 4)
        offset = rel - idx_c  # in cells, from the cell's corner
        value = row[..., 0] + (row[..., 1:] * offset).sum(-1)
        if self.outside == "far":
            return value
        out_dist = ((offset - 0.5).abs() - 0.5).clamp_min(0.0).square().sum(-1).sqrt() * self.cell
        centre = row[..., 0] + 0.5 * row[..., 1:].sum(-1)
        return torch.where(out_dist > 0, centre + out_dist, value)


def sphere_distance_field(
    centers: np.ndarray,
    radii: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    cell: float,
    cutoff: float,
    device: str = "cpu",
    outside: str = "far",
) -> DistanceField:
    """Distance to the union of spheres, min_j (|x - c_j| - r_j), over the box [lo, hi].

    centers: (M, 3), radii: (M,) metres. Cells farther than `cutoff` from every centre store
    the cutoff (nothing near can penetrate). M = 0 gives a field of FAR.
    """
    pad = outside == "far"
    if pad:
        lo, hi = lo - cell, hi + cell
    shape = tuple(int(v) for v in np.maximum(np.ceil((hi - lo) / cell), 1).astype(int))
    nx, ny, nz = shape
    g = np.stack(
        np.meshgrid(*(lo[a] + (np.arange(shape[a]) + 0.5) * cell for a in range(3)), indexing="ij"), -1
    ).reshape(-1, 3)
    data = np.zeros((len(g), 4))
    data[:, 0] = FAR
    if len(centers):
        k = min(8, len(centers))
        tree = cKDTree(centers)
        d, j = tree.query(g, k=k, distance_upper_bound=cutoff)
        d, j = d.reshape(len(g), k), j.reshape(len(g), k)
        valid = np.isfinite(d)
        jj = np.where(valid, j, 0)
        sd = np.where(valid, d - radii[jj], np.inf)
        best = np.argmin(sd, axis=1)
        rows = np.arange(len(g))
        near = np.isfinite(sd[rows, best])
        data[:, 0] = np.where(near, sd[rows, best], cutoff)
        c = centers[jj[rows, best]]
        v = g - c
        n = np.linalg.norm(v, axis=1, keepdims=True)
        grad = np.where(n > 1e-9, v / np.maximum(n, 1e-9), 0.0)
        data[:, 1:] = np.where(near[:, None], grad, 0.0) * cell
    if pad:
        border = np.zeros(shape, dtype=bool)
        border[[0, -1], :, :] = border[:, [0, -1], :] = border[:, :, [0, -1]] = True
        data[border.ravel()] = (FAR, 0.0, 0.0, 0.0)
    data[:, 0] -= 0.5 * data[:, 1:].sum(axis=1)
    return DistanceField(
        origin=torch.tensor(lo, dtype=torch.float32, device=device),
        cell=cell,
        shape=(nx, ny, nz),
        data=torch.tensor(data, dtype=torch.float32, device=device),
        outside=outside,
    )
