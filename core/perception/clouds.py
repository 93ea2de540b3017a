"""Depth to clouds: one depth over captures, back-projection, table removal (RANSAC), crops, clusters (DBSCAN)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.distance import pdist

from core.geometry import transform_points

#: (m) returns of one pixel spread wider than this are two surfaces (or noise far past a D4xx's),
#: not one surface's noise
FLICKER_STEP = 0.01


def depth_over_captures(frames: np.ndarray, min_valid_fraction: float) -> np.ndarray:
    """(H, W) depth of each pixel over the captures (n, H, W): the mean of the returns it got,
    where they agree within `FLICKER_STEP`; their median where they do not; 0 where fewer than
    `min_valid_fraction` of the captures returned depth (holes and dropouts are dropped, not
    counted in). No return is 0, or NaN or inf (as ROS 32FC1 images mark holes). A pixel on a
    silhouette flips between the part and what lies behind it from one capture to the next, and
    the mean of the two is a depth no capture saw, a point in mid-air; the median is one of them,
    and where the two middle returns of an even count are two surfaces, the nearer, which reads
    a column no lower than it is. The mean elsewhere: on one surface's noise it is the steadier."""
    frames = np.asarray(frames, np.float32)
    valid = np.isfinite(frames) & (frames > 0)
    count = valid.sum(axis=0)
    mean = np.where(valid, frames, 0.0).sum(axis=0) / np.maximum(count, 1)
    spread = np.where(valid, frames, -np.inf).max(axis=0) - np.where(valid, frames, np.inf).min(axis=0)
    depth = mean.astype(np.float32)
    # the median only where the returns disagree (a silhouette's few pixels): sorting every
    # pixel's returns took six times the mean's time
    flicker = (count > 0) & (spread > FLICKER_STEP)
    if flicker.any():
        ordered = np.sort(np.where(valid[:, flicker], frames[:, flicker], np.inf), axis=0)  # returns first
        n, pixel = count[flicker], np.arange(int(flicker.sum()))
        lo, hi = ordered[(n - 1) // 2, pixel], ordered[n // 2, pixel]
        depth[flicker] = np.where(hi - lo > FLICKER_STEP, lo, (lo + hi) / 2)
    depth[(count < min_valid_fraction * len(frames)) | (count == 0)] = 0.0
    return depth


#: image directions a flying pixel is told along: row, column and both diagonals
_DIRECTIONS = ((0, 1), (1, 0), (1, 1), (1, -1))


def settle_flying_pixels(depth: np.ndarray, step: float) -> np.ndarray:
    """(H, W) depth, 0 for no return, with its flying pixels settled. A stereo or ToF pixel
    across an edge mixes the near surface with what lies behind it: its depth falls between the
    two, off both, a point in mid-air. A pixel is flying where along some direction (row, column,
    diagonal) neither neighbour returned a depth within `step` (m) of it. A flying pixel beside a
    pixel that is not, and lies within `step`, is on that surface and stays (holes beside it made
    it look flying); else one beside a nearer surface takes that surface's depth, the nearest:
    across a part's edge it is the part's, a pixel wider, and the silhouette of a curved part seen
    edge-on is never lowered (a column read lower than it is would be planned into); else it goes.
    A surface seen at a slant steeper than `step` a pixel is flying too, and settles the same way."""
    d = np.asarray(depth, np.float32)
    height, width = d.shape
    padded = np.pad(d, 1, mode="edge")  # past the image's border a pixel is its own neighbour

    def shifted(image: np.ndarray, dy: int, dx: int) -> np.ndarray:
        return image[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]

    def close(n: np.ndarray) -> np.ndarray:  # a return within the step of each pixel's own
        return (n > 0) & (np.abs(n - d) <= step)

    flying = np.zeros(d.shape, bool)
    for dy, dx in _DIRECTIONS:
        flying |= ~close(shifted(padded, dy, dx)) & ~close(shifted(padded, -dy, -dx))
    flying &= d > 0
    solid = np.pad(np.where(flying, np.float32(0.0), d), 1, mode="edge")  # the returns that are not flying
    on_surface = np.zeros(d.shape, bool)
    nearer = np.full(d.shape, np.inf, np.float32)
    for dy, dx in [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]:
        n = shifted(solid, dy, dx)
        on_surface |= close(n)
        nearer = np.minimum(nearer, np.where((n > 0) & (n < d - step), n, np.inf))
    out = d.copy()
    snap = flying & ~on_surface & np.isfinite(nearer)
    out[snap] = nearer[snap]
    out[flying & ~on_surface & ~snap] = 0.0
    return out


def depth_to_points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points (OpenCV: x right, y down, z forward) of the pixels with depth."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.column_stack([x, y, z])


FOOTPRINT_SLACK = 0.05  # pixels


def register_depth(
    depth: np.ndarray, corner_rays: np.ndarray, T_to_from: np.ndarray, K: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """Depth seen by one camera, (H, W) metres with 0 for no return, as the pinhole camera K at
    T_to_from sees it: a (h, w) image for size (w, h), z along that camera's axis. Each pixel
    covers the rectangle its two corners project to (`corner_rays` (2, H, W, 3): the rays through
    its top-left and bottom-right corners at z = 1), so a finer target image gets no holes; where
    two surfaces land on one pixel the nearer is kept."""
    w, h = size
    valid = depth > 0
    z = depth[valid].astype(np.float64)[:, None]
    corners = [transform_points(T_to_from, rays[valid] * z) for rays in corner_rays]
    z_to = 0.5 * (corners[0][:, 2] + corners[1][:, 2])
    lo, hi = (K[:2, :2] @ (c[:, :2] / c[:, 2:]).T + K[:2, 2:] for c in corners)
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)  # a camera turned about its axis swaps them
    # the pixels whose centres fall in [lo, hi): the footprints of a surface's pixels tile the
    # image, so each centre gets one of them, neither holes nor a grown edge. FOOTPRINT_SLACK
    # closes the slivers between footprints that a turn between the cameras skews.
    first = np.ceil(lo - FOOTPRINT_SLACK).astype(np.int64)
    extent = np.minimum(np.ceil(hi + FOOTPRINT_SLACK).astype(np.int64) - 1 - first, 8)  # a footprint, not a smear
    image = np.full(h * w, np.inf)
    for dv in range(int(extent[1].max(initial=0)) + 1):
        for du in range(int(extent[0].max(initial=0)) + 1):
            u, v = first[0] + du, first[1] + dv
            keep = (extent[0] >= du) & (extent[1] >= dv) & (u >= 0) & (u < w) & (v >= 0) & (v < h) & (z_to > 0)
            np.minimum.at(image, v[keep] * w + u[keep], z_to[keep])
    image[np.isinf(image)] = 0.0
    return image.reshape(h, w).astype(np.float32)


def crop_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    keep = np.all((points >= lo) & (points <= hi), axis=1)
    return points[keep]


def limit_threads(threads: int) -> None:
    """Bound open3d's CPU threads for this process (0: no bound). It uses TBB, which ignores
    OMP_NUM_THREADS; one thread keeps its reductions, hence ICP, reproducible."""
    o3d.utility.set_max_threads(threads)


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


#: clouds leaving open3d are rounded to this (m) and sorted: its parallel loops change the last bits
#: and the order of points from run to run, and planning amplifies that into another episode
CANONICAL = 1e-7


def rounded(a: np.ndarray) -> np.ndarray:
    """Points or a pose rounded to CANONICAL: the bits open3d's parallel loops vary are gone."""
    return np.round(np.asarray(a, np.float64) / CANONICAL) * CANONICAL


def canonical(points: np.ndarray) -> np.ndarray:
    """The same cloud every run: rounded, and in lexicographic order."""
    p = rounded(points)
    return p[np.lexsort(p.T[::-1])] if len(p) else p


def voxel_down(points: np.ndarray, voxel: float) -> np.ndarray:
    if len(points) == 0:
        return np.zeros((0, 3))
    return canonical(np.asarray(_cloud(points).voxel_down_sample(voxel).points))


def fit_plane(points: np.ndarray, distance: float, iterations: int, seed: int = 0) -> np.ndarray:
    """(a, b, c, d) of the dominant plane (RANSAC), normal facing +z: a x + b y + c z + d = 0."""
    if len(points) < 3:
        raise ValueError("too few points to fit a plane")
    o3d.utility.random.seed(seed % 2**31)  # open3d takes a C int; any non-negative seed runs
    plane, _ = _cloud(points).segment_plane(distance, 3, iterations)
    plane = np.asarray(plane, np.float64)
    norm = np.linalg.norm(plane[:3])
    if not np.isfinite(plane).all() or norm == 0:  # points on one line or one spot span no plane
        raise ValueError(f"the {len(points)} points span no plane")
    plane /= norm
    return -plane if plane[2] < 0 else plane


def above_plane(points: np.ndarray, plane: np.ndarray, clearance: float) -> np.ndarray:
    """The points more than `clearance` above the plane."""
    return points[points @ plane[:3] + plane[3] > clearance]


def clusters(points: np.ndarray, eps: float, min_points: int) -> list[np.ndarray]:
    """DBSCAN clusters, largest first (noise dropped)."""
    if len(points) == 0:
        return []
    labels = np.asarray(_cloud(points).cluster_dbscan(eps, min_points, print_progress=False))
    groups = [points[labels == k] for k in range(labels.max() + 1)]
    return sorted(groups, key=len, reverse=True)


def other_objects(found: list[np.ndarray], fraction: float, gap: float) -> list[np.ndarray]:
    """The clusters after the first (the largest) that are objects of their own, not pieces of it.

    found: object-sized clusters, largest first, each (N_i, 3) in one frame, metres. A piece the
    depth holes or an occlusion cut off one object lies just past the DBSCAN neighbourhood from
    it and is small beside it (a mug's handle seen by one camera: 18 % of the body, 9 mm off);
    another object is at least `fraction` of the largest's points, or further than `gap` (m) from
    it. Two touching objects of which the smaller has under `fraction` of the points are one."""
    if len(found) < 2:
        return []
    largest = cKDTree(found[0])
    return [c for c in found[1:] if len(c) >= fraction * len(found[0]) or largest.query(c)[0].min() > gap]


def stray_pieces(pieces: list[np.ndarray], surface: np.ndarray, distance: float) -> list[np.ndarray]:
    """Those of `pieces` (clusters `other_objects` took for parts of the staged object) that do
    not lie on its identified surface (`surface`: its model's points at its pose, in the pieces'
    frame): the median distance of their points to it is over `distance` (m). A separate small
    item a few cm beside the part (a nut, a roll of tape) passed as a piece of it, and the
    fingers may meet it in the pick."""
    if not pieces:
        return []
    tree = cKDTree(surface)
    return [c for c in pieces if float(np.median(tree.query(c)[0])) > distance]


def edge_distance(points: np.ndarray, T_base_cam: np.ndarray, K: np.ndarray, shape: tuple[int, int]) -> float:
    """Pixels from the image's edge to the nearest of `points` (base) as the camera (T_base_cam,
    intrinsics K, image (height, width)) sees them; negative for a point outside its image or
    behind it. A cluster at 0 reaches the edge: the camera sees it cut off there."""
    p = transform_points(np.linalg.inv(T_base_cam), points)
    if np.any(p[:, 2] <= 0):
        return -1.0
    u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
    v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    h, w = shape
    return float(np.min(np.minimum.reduce([u, v, w - 1 - u, h - 1 - v])))


def span(points: np.ndarray) -> float:
    """The largest distance between two of `points` (N, 3): the diameter, whatever the pose."""
    if len(points) < 2:
        return 0.0
    if len(points) > 16:  # the farthest pair are hull vertices (QJ: a flat or straight set has a hull too)
        points = points[ConvexHull(points, qhull_options="QJ").vertices]
    return float(pdist(points).max())


def merge_views(views: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """One cloud in `base` from (T_base_cam, camera-frame points) pairs."""
    parts = [transform_points(T, p) for T, p in views]
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def chamfer(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean nearest-neighbour distance a -> b and b -> a (metres)."""
    if len(a) == 0 or len(b) == 0:
        return float("inf"), float("inf")
    return float(cKDTree(b).query(a)[0].mean()), float(cKDTree(a).query(b)[0].mean())


def extrude_to_floor(points: np.ndarray, cell: float, floor: float = 0.0) -> np.ndarray:
    """The cameras see tops and camera-facing sides; the rest of each side is filled in: per
    `cell` column the highest point seen, and below it, down to the lowest neighbouring column
    (or the floor), a wall of points every `cell`. So C_k holds every side the heightmap implies,
    as the full surface would (the planner's collision test and the push reach need them)."""
    if len(points) == 0:
        return points
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    lo = ij.min(axis=0)
    ij -= lo
    shape = ij.max(axis=0) + 3
    top = np.full(shape, floor)
    np.maximum.at(top, (ij[:, 0] + 1, ij[:, 1] + 1), points[:, 2])
    # the lowest of the 8 neighbours of every column (the pad around the grid is floor)
    padded = np.pad(top, 1, constant_values=floor)
    neighbours = np.stack(
        [
            padded[1 + di : 1 + di + shape[0], 1 + dj : 1 + dj + shape[1]]
            for di in (-1, 0, 1)
            for dj in (-1, 0, 1)
            if di or dj
        ]
    )
    bottom = np.maximum(neighbours.min(axis=0), floor)
    walls = []
    for i, j in zip(*np.nonzero(top - bottom > cell), strict=True):
        zs = np.arange(top[i, j] - cell, bottom[i, j], -cell)
        x, y = (np.array([i, j]) - 1 + lo + 0.5) * cell
        walls.append(np.column_stack([np.full(len(zs), x), np.full(len(zs), y), zs]))
    return np.concatenate([points, *walls]) if walls else points
