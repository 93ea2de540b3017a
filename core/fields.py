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
    times the cell size g (columns 1-3) and that cell's first-order expansion read at the grid
    origin, d_centre - g . (index + 0.5) (column 0), so a query at rel (cells from the origin)
    is d = data0 + g . rel: one gather and one dot product, no per-query offset.
    outside: "far" fields carry a one-cell border of FAR (gradient 0) that clamped queries from
    beyond the box land on; "extend" fields clamp and add the distance to the box.
    """

    origin: torch.Tensor
    cell: float
    shape: tuple[int, int, int]
    data: torch.Tensor
    outside: str
    _origin: tuple[float, float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_origin", tuple(float(v) for v in self.origin.cpu()))

    def query(self, p: torch.Tensor) -> torch.Tensor:
        """p: (..., 3) metres, in the field's frame -> (...) distances, metres."""
        return self.query_xyz(p[..., 0], p[..., 1], p[..., 2])

    def query_xyz(self, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """query with the coordinates as separate (...) tensors (the planner's layout)."""
        inv = 1.0 / self.cell
        rel = [(c - o) * inv for c, o in zip((x, y, z), self._origin, strict=True)]
        idx = [r.floor().clamp_(0.0, n - 1) for r, n in zip(rel, self.shape, strict=True)]
        _, ny, nz = self.shape
        flat = (idx[0] * (ny * nz)).add_(idx[1], alpha=nz).add_(idx[2]).long()
        # index_select, not data[flat]: on CPU advanced indexing is several times slower
        row = self.data.index_select(0, flat.reshape(-1)).view(*flat.shape, 4)
        value = torch.addcmul(row[..., 0], row[..., 1], rel[0])
        value.addcmul_(row[..., 2], rel[1]).addcmul_(row[..., 3], rel[2])
        if self.outside == "far":
            return value
        offset = [r - i for r, i in zip(rel, idx, strict=True)]  # in cells, from the clamped cell's corner
        out_sq = sum(((o - 0.5).abs_() - 0.5).clamp_min_(0.0).square_() for o in offset)
        assert isinstance(out_sq, torch.Tensor)
        out_dist = out_sq.sqrt_() * self.cell
        centre = value - sum(row[..., c + 1] * (offset[c] - 0.5) for c in range(3))
        return torch.where(out_dist > 0, centre + out_dist, value)


#: edge, in cells, of the blocks that `_cells_within` tests whole before any cell of them is queried
_BLOCK = 4


def _cells_within(tree: cKDTree, axes: list[np.ndarray], cell: float, reach: float, workers: int) -> np.ndarray:
    """Flat indices (C order) of a superset of the grid cells whose centre lies within
    `reach` of some tree point: every cell of each _BLOCK^3 block whose centre lies within reach
    plus the block's half-diagonal. The others need no query: nothing lies within reach of them."""
    shape = [len(a) for a in axes]
    blocks = [np.arange(0, n, _BLOCK) for n in shape]
    # a block's own centre, of its cells that exist (the last block of an axis may be short)
    last = [np.minimum(b + _BLOCK, n) - 1 for b, n in zip(blocks, shape, strict=True)]
    centres = [(a[b] + a[e]) / 2 for a, b, e in zip(axes, blocks, last, strict=True)]
    bc = np.stack(np.meshgrid(*centres, indexing="ij"), -1).reshape(-1, 3)
    half_diagonal = _BLOCK * cell * np.sqrt(3) / 2
    d, _ = tree.query(bc, k=1, distance_upper_bound=reach + half_diagonal, workers=workers)
    hit = np.flatnonzero(np.isfinite(d))
    if len(hit) == 0:
        return np.zeros(0, dtype=np.int64)
    nb = [len(b) for b in blocks]
    bi, bj, bk = np.unravel_index(hit, nb)
    off = np.arange(_BLOCK)
    i, j, k = np.broadcast_arrays(
        bi[:, None, None, None] * _BLOCK + off[:, None, None],
        bj[:, None, None, None] * _BLOCK + off[None, :, None],
        bk[:, None, None, None] * _BLOCK + off[None, None, :],
    )
    ok = (i < shape[0]) & (j < shape[1]) & (k < shape[2])
    return (i[ok] * shape[1] + j[ok]) * shape[2] + k[ok]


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
    the cutoff (nothing near can penetrate), and are found by blocks without a query of their
    own. M = 0 gives a field of FAR.
    """
    pad = outside == "far"
    if pad:
        lo, hi = lo - cell, hi + cell
    shape = tuple(int(v) for v in np.maximum(np.ceil((hi - lo) / cell), 1).astype(int))
    nx, ny, nz = shape
    axes = [lo[a] + (np.arange(shape[a]) + 0.5) * cell for a in range(3)]
    data = np.zeros((nx * ny * nz, 4))
    data[:, 0] = cutoff if len(centers) else FAR
    if len(centers):
        k = min(8, len(centers))
        tree = cKDTree(centers)
        # as many threads as torch may use: the bench's single-threaded workers stay single
        workers = torch.get_num_threads()
        cells = _cells_within(tree, axes, cell, cutoff, workers)
        ijk = np.unravel_index(cells, shape)
        g = np.stack([axes[a][ijk[a]] for a in range(3)], -1)
        d, j = tree.query(g, k=k, distance_upper_bound=cutoff, workers=workers)
        d, j = d.reshape(len(g), k), j.reshape(len(g), k)
        valid = np.isfinite(d)
        jj = np.where(valid, j, 0)
        sd = np.where(valid, d - radii[jj], np.inf)
        best = np.argmin(sd, axis=1)
        rows = np.arange(len(g))
        near = np.isfinite(sd[rows, best])
        c = centers[jj[rows, best]]
        v = g - c
        n = np.linalg.norm(v, axis=1, keepdims=True)
        grad = np.where(n > 1e-9, v / np.maximum(n, 1e-9), 0.0)
        data[cells, 0] = np.where(near, sd[rows, best], cutoff)
        data[cells, 1:] = np.where(near[:, None], grad, 0.0) * cell
    if pad:
        border = np.zeros(shape, dtype=bool)
        border[[0, -1], :, :] = border[:, [0, -1], :] = border[:, :, [0, -1]] = True
        data[border.ravel()] = (FAR, 0.0, 0.0, 0.0)
    # the expansion at the grid origin; cells without a gradient subtract nothing
    moved = np.flatnonzero(data[:, 1:].any(axis=1))
    index = np.stack(np.unravel_index(moved, shape), -1)
    data[moved, 0] -= (data[moved, 1:] * (index + 0.5)).sum(axis=1)
    return DistanceField(
        origin=torch.tensor(lo, dtype=torch.float32, device=device),
        cell=cell,
        shape=(nx, ny, nz),
        data=torch.tensor(data, dtype=torch.float32, device=device),
        outside=outside,
    )
