"""What the planner sees: the moving composite body and the container configuration C_k.

`PlanningBody` is built once per object and gripper (sphere trees, packing-gap field);
`ContainerState` once per container configuration (sphere tree S_k, heightmap, collision field).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from core.catalog import CatalogObject
from core.config import DensepackConfig
from core.fields import DistanceField, sphere_distance_field
from core.gripper import FinRayGripper, sample_surface
from core.heightmap import floor_occupancy, heightmap_from_points, overhead_heightmap
from core.spheretree import SphereTree, build_sphere_tree


def extreme_points(points: np.ndarray, k: int) -> np.ndarray:
    """The points extreme along k directions spread over the sphere (unique): (<= k, 3).

    Keeps the support function of the cloud, which is what bounds and AABB terms need.
    """
    i = np.arange(k) + 0.5
    polar = np.arccos(1 - 2 * i / k)
    azimuth = np.pi * (1 + 5**0.5) * i
    d = np.c_[np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)]
    return points[np.unique(np.argmax(points @ d.T, axis=0))]


def prism_cloud(cloud: np.ndarray, spacing: float) -> np.ndarray:
    """Ablation A1: surface samples of the prism extruded from the cloud's XY planform.

    cloud: (N, 3) object frame -> (K, 3): top and bottom faces over the occupied planform
    cells, side walls along its boundary cells, from the cloud's min z to its max z. Samples
    sit on cell corners, so the prism covers every point of the cloud.
    """
    from scipy.ndimage import binary_closing, binary_fill_holes

    lo, top = cloud[:, :2].min(axis=0), cloud[:, :2].max(axis=0)
    ij = np.floor((cloud[:, :2] - lo) / spacing).astype(np.int64)
    shape = ij.max(axis=0) + 1
    occ = np.zeros(shape, dtype=bool)
    occ[ij[:, 0], ij[:, 1]] = True
    occ = binary_fill_holes(binary_closing(np.pad(occ, 1), iterations=1))[1:-1, 1:-1] | occ
    padded = np.pad(occ, 1)
    interior = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    corners = np.array([[0, 0], [1, 0], [0, 1], [1, 1]])

    def cell_corners(mask: np.ndarray) -> np.ndarray:
        c = (np.argwhere(mask)[:, None, :] + corners[None]).reshape(-1, 2)
        return np.minimum(lo + np.unique(c, axis=0) * spacing, top)

    z0, z1 = cloud[:, 2].min(), cloud[:, 2].max()
    xy = cell_corners(occ)
    rim = cell_corners(occ & ~interior)
    faces = [np.c_[xy, np.full(len(xy), z0)], np.c_[xy, np.full(len(xy), z1)]]
    for z in np.arange(z0 + spacing, z1, spacing):
        faces.append(np.c_[rim, np.full(len(rim), z)])
    return np.concatenate(faces, axis=0)


#: metres around C_k where the collision field is resolved; beyond it nothing can penetrate,
#: since moving leaf radii plus container leaf radii stay below it
FIELD_REACH = 0.04
HULL_POINTS = 256  # hull vertices kept for extremes; the rest is covered by `hull_margin`
FOOTPRINT_HULL_POINTS = 48  # of those, the ones the heightmap lookup for z grounding uses
#: surface samples for the insertion check lie this many cloud spacings apart
INSERTION_SPACING_FACTOR = 2.0
#: ... and those the stability rule reads beside the hull, this many: close enough that a
#: contact inside a face (an L's flat underside on a duck's head) is seen
SUPPORT_SPACING_FACTOR = 3.0


def upright_rotvecs(rest: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(K, 3) rotation vectors of the planners' upright poses: the part in its rest pose `rest`
    (`CatalogObject.rest`, from the mesh frame), turned about the vertical by each of `yaws` (K,).
    For a part that stands as its mesh is given they are the pure yaws (0, 0, yaw), exactly; the
    YCB banana's rest is 12 deg off its mesh frame, the pose its generated grasp comes straight
    down on and where it stays when let go."""
    yaws = np.asarray(yaws, dtype=float)
    if np.array_equal(rest, np.eye(3)):
        return np.c_[np.zeros((len(yaws), 2)), yaws]
    return np.asarray((Rotation.from_euler("z", yaws[:, None]) * Rotation.from_matrix(rest)).as_rotvec())


def voxel_subsample(points: np.ndarray, size: float) -> np.ndarray:
    """One point per occupied voxel of `size` metres (the one nearest the voxel's centre)."""
    ij = np.floor(points / size).astype(np.int64)
    off = np.linalg.norm(points / size - ij - 0.5, axis=1)
    order = np.lexsort((off, *ij.T[::-1]))
    _, first = np.unique(ij[order], axis=0, return_index=True)
    return points[order[first]]


def support_gap(full: np.ndarray, subset: np.ndarray, directions: int = 512, seed: int = 0) -> float:
    """Largest amount (metres) by which `subset` underestimates `full`'s extent in any direction."""
    d = np.random.default_rng(seed).normal(size=(directions, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return float(np.max((full @ d.T).max(axis=0) - (subset @ d.T).max(axis=0)))


@dataclass(frozen=True)
class PlanningBody:
    """The composite body in the object frame (metres). Gripper arrays are empty for ablation A3."""

    object_id: str
    obj_tree: SphereTree
    obj_radii: np.ndarray  # (No,) leaf radii after the contact skin
    grip_centers: np.ndarray  # (Ng, 3) gripper leaf centres in the object frame
    grip_radii: np.ndarray  # (Ng,) gripper leaf radii plus the clearance
    obj_hull: np.ndarray  # (Nh, 3) a subset of the cloud's hull vertices, the most extreme first
    hull_margin: float  # metres the subset may fall short of the true extremes (bounds use it)
    grip_hull: np.ndarray  # (Nv, 3) corners of the gripper's convex parts in the object frame
    grip_edges: np.ndarray  # (Ne, 2) edges between those corners, as indices
    approach: np.ndarray  # (3,) gripper approach axis (tcp +z) in the object frame
    rest: np.ndarray  # (3, 3) the mesh frame to the part's upright pose (`upright_rotvecs`)
    surface: np.ndarray  # (Ns, 3) object and finger surface samples for the straight-down insertion check
    #: (Nu, 3) object surface samples that, beside the hull, may carry the object (`support_points`)
    support_samples: np.ndarray
    gap_field: DistanceField = field(repr=False)  # distance to the nearest object leaf centre
    #: (3,) the object-frame point whose ws x, y the search moves (`search_point`)
    search_point: np.ndarray

    @property
    def obj_centers(self) -> np.ndarray:
        return self.obj_tree.leaf_centers

    def support_points(self, config: DensepackConfig) -> np.ndarray:
        """(Ns, 3) the points the stability rule reads: the hull, and with `stability_support:
        surface` surface samples too. The hull alone misses a contact inside a face: an L lying
        flat on a duck's head had every hull vertex 48 mm above the floor and its centroid inside
        them, and tipped off the head."""
        if config.objective.stability_support == "hull":
            return self.obj_hull
        return np.r_[self.obj_hull, self.support_samples]


#: (m) a mesh origin this close to the body's hull counts as on it: the search box then loses at
#: most this much beside a wall (the printed L's corner origin lies 0.4 mm off its sampled hull)
SEARCH_POINT_TOLERANCE = 0.005


def search_point(hull: ConvexHull) -> np.ndarray:
    """The point of the object's convex hull nearest the mesh origin: the origin itself when it lies
    inside or within SEARCH_POINT_TOLERANCE (the printed set's all do).

    The search holds this point's x, y inside the container. A point of the body lies over the
    container's floor whenever the body does, so no pose is lost; the mesh origin may lie anywhere
    (a CAD export's 300 mm off the part, YCB's banana 47 mm beyond its end), and holding it inside
    kept every upright pose of such an object out of reach.
    """
    if hull.equations[:, 3].max() <= 0.0:  # n . 0 + d <= 0 for every face: inside
        return np.zeros(3)
    triangles = hull.points[hull.simplices]
    nearest = trimesh.triangles.closest_point(triangles, np.zeros((len(triangles), 3)))
    point = nearest[np.argmin(np.linalg.norm(nearest, axis=1))]
    return point if np.linalg.norm(point) > SEARCH_POINT_TOLERANCE else np.zeros(3)


def body_inputs(config: DensepackConfig) -> tuple[object, ...]:
    """The config parts a planning body is built from (every one `build_body` reads): bodies built
    under configs that agree here are the same, bit for bit."""
    return (config.geometry, config.gripper, config.execution.release_opening)


def build_body(
    obj: CatalogObject,
    config: DensepackConfig,
    gripper: FinRayGripper | None = None,
    *,
    prism: bool = False,
    with_gripper: bool = True,
    device: str = "cpu",
) -> PlanningBody:
    g = config.geometry
    cloud = prism_cloud(obj.cloud, g.cloud_spacing) if prism else obj.cloud
    tree = build_sphere_tree(cloud, g.leaf_size)
    radii = np.maximum(tree.leaf_radii - g.contact_skin, 0.0)
    if with_gripper:
        hand = gripper or FinRayGripper(config.gripper)
        T = obj.grasp.T_obj_tcp
        # the fingers as they stand at release, the widest they open beside the placed object
        width = hand.release_width(obj.grasp.width, config.execution.release_opening)
        gcloud = hand.cloud(width, 1.5 * g.cloud_spacing, palm_spacing=1.5 * g.cloud_spacing)
        gtree = build_sphere_tree(gcloud @ T[:3, :3].T + T[:3, 3], g.leaf_size)
        gc, gr = gtree.leaf_centers, gtree.leaf_radii + g.gripper_clearance
        gv, ge = hand.corners_and_edges(width)
        gv = gv @ T[:3, :3].T + T[:3, 3]
        # the fingers go down beside the object: they too must not end under a neighbour
        fingers = [sample_surface(m, g.cloud_spacing) for name, m in hand.meshes(width).items() if name != "palm"]
        gs = np.concatenate(fingers) @ T[:3, :3].T + T[:3, 3]
    else:
        gc, gr, gv, ge = np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int64)
        gs = np.zeros((0, 3))
    centers = tree.leaf_centers
    convex = ConvexHull(cloud)
    hull_all = cloud[convex.vertices]
    hull = extreme_points(hull_all, HULL_POINTS)
    # the most extreme few first: the footprint for z grounding reads only those and the leaves
    first = extreme_points(hull, FOOTPRINT_HULL_POINTS)
    rest = hull[~(hull[:, None, :] == first[None, :, :]).all(-1).any(-1)]
    hull = np.r_[first, rest]
    lo, hi = centers.min(axis=0) - 0.06, centers.max(axis=0) + 0.06
    gap = sphere_distance_field(
        centers, np.zeros(len(centers)), lo, hi, 2 * g.field_cell, cutoff=0.2, device=device, outside="extend"
    )
    return PlanningBody(
        object_id=obj.id,
        obj_tree=tree,
        obj_radii=radii,
        grip_centers=gc,
        grip_radii=gr,
        obj_hull=hull,
        hull_margin=support_gap(hull_all, hull),
        grip_hull=gv,
        grip_edges=ge,
        approach=obj.grasp.T_obj_tcp[:3, 2].copy(),
        rest=obj.rest,
        surface=voxel_subsample(np.r_[cloud, gs], INSERTION_SPACING_FACTOR * g.cloud_spacing),
        support_samples=voxel_subsample(cloud, SUPPORT_SPACING_FACTOR * g.cloud_spacing),
        gap_field=gap,
        search_point=search_point(convex),
    )


@dataclass(frozen=True)
class ContainerState:
    """C_k: the container configuration (ws, metres)."""

    cloud: np.ndarray  # (N, 3) merged cloud of what is in the container
    tree: SphereTree | None
    radii: np.ndarray  # (M,) leaf radii after the contact skin
    heightmap: np.ndarray  # (nx, ny)
    occupancy: float
    field: DistanceField = field(repr=False)
    overhead: np.ndarray | None = None  # (nx, ny) at geometry.insertion_cell (None: check off); see overhead_heightmap

    @property
    def centers(self) -> np.ndarray:
        return self.tree.leaf_centers if self.tree is not None else np.zeros((0, 3))


def build_container_state(cloud: np.ndarray, config: DensepackConfig, device: str = "cpu") -> ContainerState:
    c, g = config.container, config.geometry
    cloud = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    hmap = heightmap_from_points(cloud, c.inner[:2], config.heightmap.cell)
    if len(cloud):
        tree = build_sphere_tree(cloud, g.leaf_size)
        radii = np.maximum(tree.leaf_radii - g.contact_skin, 0.0)
        centers = tree.leaf_centers
        lo, hi = centers.min(axis=0) - FIELD_REACH, centers.max(axis=0) + FIELD_REACH
    else:
        tree, radii, centers = None, np.zeros(0), np.zeros((0, 3))
        lo, hi = np.zeros(3), np.ones(3) * g.field_cell
    fld = sphere_distance_field(centers, radii, lo, hi, g.field_cell, cutoff=FIELD_REACH, device=device)
    overhead = (
        overhead_heightmap(cloud, c.inner[:2], g.insertion_cell, g.insertion_clearance) if g.insertion_check else None
    )
    return ContainerState(cloud, tree, radii, hmap, floor_occupancy(hmap), fld, overhead)
