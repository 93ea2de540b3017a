"""Sphere trees: recursive PCA binary split with a Ritter bounding sphere per node.

Built level by level, all nodes of a level at once, so a 20 k-point container cloud takes
tens of milliseconds rather than a Python call per node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SphereTree:
    """A binary sphere tree over a point cloud.

    points: (N, 3) the cloud, reordered so every node covers a contiguous range.
    centers: (M, 3) node sphere centres; radii: (M,) metres.
    start, end: (M,) point range of each node; children: (M, 2), -1 for leaves. Node 0 is the root.
    """

    points: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    start: np.ndarray
    end: np.ndarray
    children: np.ndarray

    @property
    def is_leaf(self) -> np.ndarray:
        return self.children[:, 0] < 0

    @property
    def leaf_centers(self) -> np.ndarray:
        return self.centers[self.is_leaf]

    @property
    def leaf_radii(self) -> np.ndarray:
        return self.radii[self.is_leaf]

    @property
    def depth(self) -> int:
        depth, frontier = 0, np.array([0])
        while True:
            kids = self.children[frontier].ravel()
            kids = kids[kids >= 0]
            if kids.size == 0:
                return depth
            depth, frontier = depth + 1, kids


def _segment_ids(starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions covered by the segments [start, end) and the segment index of each."""
    lengths = ends - starts
    seg = np.repeat(np.arange(len(starts)), lengths)
    offsets = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    return starts[seg] + offsets, seg


def _segment_argmax(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Index (into values) of the first maximum of each contiguous segment starting at offsets."""
    vmax = np.maximum.reduceat(values, offsets)
    seg_max = np.repeat(vmax, np.diff(np.r_[offsets, len(values)]))
    candidates = np.where(values == seg_max, np.arange(len(values)), len(values))
    return np.minimum.reduceat(candidates, offsets)


def ritter_spheres(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ritter bounding spheres of disjoint point ranges, vectorised over ranges.

    points: (N, 3); starts, ends: (S,) -> centres (S, 3), radii (S,). Every point of a range
    lies inside its sphere (the last pass sets the radius to the farthest point).
    """
    pos, seg = _segment_ids(starts, ends)
    p = points[pos]
    offsets = np.r_[0, np.cumsum(ends - starts)[:-1]]
    x0 = points[starts]
    y = p[_segment_argmax(np.linalg.norm(p - x0[seg], axis=1), offsets)]
    z = p[_segment_argmax(np.linalg.norm(p - y[seg], axis=1), offsets)]
    center = (y + z) / 2
    radius = np.linalg.norm(y - z, axis=1) / 2
    for _ in range(64):
        d = np.linalg.norm(p - center[seg], axis=1)
        far = _segment_argmax(d, offsets)
        dmax = d[far]
        out = dmax > radius * (1 + 1e-9) + 1e-12
        if not out.any():
            break
        new_r = (radius[out] + dmax[out]) / 2
        shift = (dmax[out] - new_r) / dmax[out]
        center[out] += shift[:, None] * (p[far[out]] - center[out])
        radius[out] = new_r
    d = np.linalg.norm(p - center[seg], axis=1)
    radius = np.maximum(radius, d[_segment_argmax(d, offsets)])
    return center, radius


def build_sphere_tree(points: np.ndarray, leaf_size: int = 10) -> SphereTree:
    """points: (N, 3), N >= 1 -> SphereTree whose leaves hold at most `leaf_size` points."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {points.shape}")
    if leaf_size < 2:
        raise ValueError(f"leaf_size must be >= 2, got {leaf_size}")
    bad = int((~np.isfinite(points).all(axis=1)).sum())
    if bad:  # else an eigen-solver's "did not converge" deep in the split
        raise ValueError(f"{bad} of the {len(points)} points are not finite (nan or inf)")
    pts = points.copy()
    # Node arrays grow a level at a time; children of node i are children[i] (-1: leaf).
    starts, ends = [np.array([0])], [np.array([len(pts)])]
    parents, n_nodes = [], 1
    depth_nodes = [np.array([0])]
    level_s, level_e = starts[0], ends[0]
    while True:
        split_mask = (level_e - level_s) > leaf_size
        if not split_mask.any():
            break
        s, e = level_s[split_mask], level_e[split_mask]
        pos, seg = _segment_ids(s, e)
        p = pts[pos]
        counts = e - s
        offsets = np.r_[0, np.cumsum(counts)[:-1]]
        mean = np.add.reduceat(p, offsets, axis=0) / counts[:, None]
        q = p - mean[seg]
        cov = np.add.reduceat(q[:, :, None] * q[:, None, :], offsets, axis=0)
        _, vecs = np.linalg.eigh(cov)
        axis = vecs[:, :, -1]  # principal direction of each node
        proj = (q * axis[seg]).sum(axis=1)
        pts[pos] = p[np.lexsort((proj, seg))]
        # cut at the centroid along the principal axis (so separate surfaces part ways), falling
        # back to the median when every point lands on one side
        below = np.add.reduceat((proj < 0).astype(np.int64), offsets)
        mid = s + np.where((below > 0) & (below < counts), below, counts // 2)
        ids = n_nodes + np.arange(2 * len(s))
        parents.append((depth_nodes[-1][split_mask], ids[0::2], ids[1::2]))
        level_s = np.stack([s, mid], axis=1).ravel()
        level_e = np.stack([mid, e], axis=1).ravel()
        starts.append(level_s)
        ends.append(level_e)
        depth_nodes.append(ids)
        n_nodes += len(ids)
    start_arr, end_arr = np.concatenate(starts), np.concatenate(ends)
    child_arr = np.full((n_nodes, 2), -1, dtype=np.int64)
    for parent, left, right in parents:
        child_arr[parent, 0], child_arr[parent, 1] = left, right
    centers = np.zeros((n_nodes, 3))
    radii = np.zeros(n_nodes)
    # Nodes of one depth cover disjoint ranges, so spheres are computed a depth at a time.
    for nodes in depth_nodes:
        c, r = ritter_spheres(pts, start_arr[nodes], end_arr[nodes])
        centers[nodes], radii[nodes] = c, r
    return SphereTree(pts, centers, radii, start_arr, end_arr, child_arr)
