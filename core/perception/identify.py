"""Which catalog object lies in the staging area, and where: ICP against every catalog model from
several initial yaws, scored by a visibility-aware Chamfer distance.

The observed cluster sees only the object's camera-facing surface, so the match registers the
cluster onto the full model (every observed point has a true partner) and scores it both ways:
cluster -> model, and the model points the cameras could see (facing one by more than SEEN_COS,
with nothing of the model between them, above the table) -> cluster. Objects whose meshes are
identical are one model (geometry cannot tell them apart).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh
from scipy.spatial import cKDTree

from core.geometry import transform_points
from core.perception.clouds import span
from core.perception.errors import ObjectsTouching, UnrecognisedObject

#: model points this close above the table are hidden underneath the object
HIDDEN_BOTTOM = 0.004
#: a surface counts as seen by a camera only where it faces it by more than this cosine (~75 deg
#: incidence): a depth camera's pixels thin out as cos(incidence) on a grazing face (and real ones
#: lose the returns), so the few points it gives there cannot stand for every model point on it
SEEN_COS = 0.25
#: a model point's ray to a camera starts this far off the surface, so it does not hit its own face
RAY_OFFSET = 1e-4
#: fewest model points seen at a registration for the last ICP to refine onto them alone
MIN_SEEN_TARGET = 30
#: Chamfer scores are compared at this many decimals (metres): 1 nm
SCORE_DECIMALS = 9
#: observed points kept for the coarse registration from every initial yaw
COARSE_POINTS = 300
#: every this-many model samples make the coarse model
COARSE_MODEL_STRIDE = 4
#: stable rests this likely and within this tilt of upright are starting orientations too
REST_PROBABILITY = 0.1
REST_TILT = np.radians(30.0)
#: a staged object lies near one of its rests: a registration that tilts it further than this from
#: every one has slid into a look-alike (a banana upside down fits its visible side as well as the
#: banana does) and ranks behind every registration that does not
RESTING_FIT_TILT = np.radians(45.0)
#: a registration tilted more than this from its nearest rest is tried turned towards it about each
#: principal axis; the turn is taken when it fits within SYMMETRIC_TIE (a fraction of the Chamfer,
#: at least SYMMETRIC_TIE_FLOOR metres) and comes SYMMETRIC_TILT_GAIN nearer the rest
SYMMETRIC_TILT = np.radians(5.0)
SYMMETRIC_TIE, SYMMETRIC_TIE_FLOOR = 0.05, 0.0002
SYMMETRIC_TILT_GAIN = np.radians(3.0)


@dataclass
class ModelCloud:
    """One catalog shape: its surface samples and normals in the object frame."""

    ids: tuple[str, ...]  # catalog ids with this exact mesh, first is reported
    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3)
    rests: list[np.ndarray]  # (3, 3) starting orientations: as modelled, and near-upright rests
    span: float  # metres, the largest distance between two points of the mesh
    tree: cKDTree = field(repr=False)
    target: o3d.geometry.PointCloud = field(repr=False)  # for ICP (point-to-plane)
    #: the mesh (object frame), to tell the points the object hides from a camera behind itself
    surface: o3d.t.geometry.RaycastingScene = field(repr=False)
    coarse: ModelCloud | None = field(default=None, repr=False)  # thinned, for the coarse stage


@dataclass
class Identification:
    object_id: str
    same_shape: tuple[str, ...]  # every catalog id that shares the matched mesh
    T_base_obj: np.ndarray
    chamfer: float  # metres, symmetric mean of the two directions
    scores: dict[str, float]  # best Chamfer per model (its first id)
    points: int  # observed points used


def mesh_digest(mesh: trimesh.Trimesh) -> str:
    return hashlib.sha1(
        np.ascontiguousarray(mesh.vertices, np.float64).tobytes() + np.ascontiguousarray(mesh.faces, np.int64).tobytes()
    ).hexdigest()


def model_library(meshes: Sequence[tuple[str, trimesh.Trimesh]], spacing: float, seed: int = 0) -> list[ModelCloud]:
    """Surface samples (one per spacing^2 of area) of every distinct mesh among (id, mesh) pairs."""
    groups: dict[str, list[tuple[str, trimesh.Trimesh]]] = {}
    for object_id, mesh in meshes:
        groups.setdefault(mesh_digest(mesh), []).append((object_id, mesh))
    models = []
    for members in groups.values():
        mesh = members[0][1]
        count = max(int(mesh.area / spacing**2), 200)
        points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
        normals = np.asarray(mesh.face_normals)[faces]
        ids, rests = tuple(i for i, _ in members), resting_orientations(mesh)
        surface = o3d.t.geometry.RaycastingScene()
        surface.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.vertices, np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.faces, np.uint32)),
        )
        extent = span(np.asarray(mesh.vertices))
        model = _model(ids, points, normals, rests, extent, surface)
        thin = slice(None, None, COARSE_MODEL_STRIDE)
        model.coarse = _model(ids, points[thin], normals[thin], rests, extent, surface)
        models.append(model)
    return models


def _model(
    ids: tuple[str, ...],
    points: np.ndarray,
    normals: np.ndarray,
    rests: list[np.ndarray],
    extent: float,
    surface: o3d.t.geometry.RaycastingScene,
) -> ModelCloud:
    return ModelCloud(ids, points, normals, rests, extent, cKDTree(points), _oriented_cloud(points, normals), surface)


def _oriented_cloud(points: np.ndarray, normals: np.ndarray) -> o3d.geometry.PointCloud:
    """A point-to-plane ICP target: the points with their normals."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(normals)
    return cloud


def resting_orientations(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """Where a staged object can start from: upright as modelled, plus the stable rests (trimesh's
    quasi-static estimate) within REST_TILT of it that are likely, e.g. a banana rolled onto its side."""
    rests = [np.eye(3)]
    if mesh.is_watertight:
        transforms, probabilities = mesh.compute_stable_poses(n_samples=1)
        for T, prob in zip(transforms, probabilities, strict=True):
            R = np.asarray(T)[:3, :3]
            tilt = np.arccos(np.clip(R[2, 2], -1.0, 1.0))
            if prob >= REST_PROBABILITY and tilt <= REST_TILT and all(_tilt_between(R, Q) > 0.09 for Q in rests):
                rests.append(R)
    return rests


def _tilt_between(R: np.ndarray, Q: np.ndarray) -> float:
    """Angle between the directions the two orientations turn the object's z axis to (yaw is free)."""
    return float(np.arccos(np.clip(R[2] @ Q[2], -1.0, 1.0)))


def near_a_rest(model: ModelCloud, T_base_obj: np.ndarray) -> bool:
    """Whether the pose tilts the object within RESTING_FIT_TILT of one of its resting orientations."""
    return _rest_tilt(model, T_base_obj) <= RESTING_FIT_TILT


def seen_mask(
    model: ModelCloud, T_base_obj: np.ndarray, viewpoints: np.ndarray, table_z: float, min_cos: float = SEEN_COS
) -> np.ndarray:
    """(N,) which model points at `T_base_obj` face at least one viewpoint (by more than
    `min_cos`) with nothing of the model itself between them, and are not under the object. The
    ray test works in the object frame."""
    eyes = transform_points(np.linalg.inv(T_base_obj), viewpoints)
    rays = eyes[:, None, :] - model.points[None]  # (C, N, 3)
    seen = np.einsum("nk,cnk->cn", model.normals, rays) > min_cos * np.linalg.norm(rays, axis=2)
    if seen.any():
        origins = np.broadcast_to(model.points + RAY_OFFSET * model.normals, rays.shape)[seen]
        rays_o3d = o3d.core.Tensor.from_numpy(np.hstack([origins, rays[seen]]).astype(np.float32))
        hits = model.surface.cast_rays(rays_o3d, nthreads=1)  # perception keeps to its configured threads
        seen[seen] = hits["t_hit"].numpy() >= 1.0  # the first hit lies beyond the camera (inf: none)
    z = model.points @ T_base_obj[2, :3] + T_base_obj[2, 3]  # base z, without moving every point
    return seen.any(axis=0) & (z > table_z + HIDDEN_BOTTOM)


def visible_points(
    model: ModelCloud, T_base_obj: np.ndarray, viewpoints: np.ndarray, table_z: float, min_cos: float = SEEN_COS
) -> np.ndarray:
    """The model points (base) `seen_mask` keeps."""
    return transform_points(T_base_obj, model.points[seen_mask(model, T_base_obj, viewpoints, table_z, min_cos)])


def yaw_pose(a: float) -> np.ndarray:
    """(4, 4): a turn by `a` about z."""
    R = np.eye(4)
    R[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return R


def _icp(
    source: o3d.geometry.PointCloud,
    target: o3d.geometry.PointCloud,
    T_obj_base: np.ndarray,
    distance: float,
    iters: int,
):
    return o3d.pipelines.registration.registration_icp(
        source,
        target,
        distance,
        T_obj_base,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iters),
    ).transformation


def _seen_target(
    model: ModelCloud, T_base_obj: np.ndarray, viewpoints: np.ndarray, table_z: float
) -> o3d.geometry.PointCloud | None:
    """The ICP target of the model points the cameras could see at `T_base_obj`, at any angle
    (None when fewer than MIN_SEEN_TARGET: a registration far off, nothing to refine on).

    Point-to-plane ICP ignores which way a surface faces, so on the whole model it can lay a thin
    wall's observed outside onto the model's inside: a mug settled one 4 mm wall off, toward the
    cameras, and stayed there. That inside faces away from the cameras: without it there is no
    such twin."""
    seen = seen_mask(model, T_base_obj, viewpoints, table_z, min_cos=0.0)
    if seen.sum() < MIN_SEEN_TARGET:
        return None
    return _oriented_cloud(model.points[seen], model.normals[seen])


def match_model(
    cluster: np.ndarray,
    model: ModelCloud,
    *,
    table_z: float,
    viewpoints: np.ndarray,
    yaws: int,
    max_distance: float,
    iterations: int,
) -> tuple[float, np.ndarray]:
    """(Chamfer, T_base_obj) of the best registration of `cluster` onto `model` over `yaws` starts.

    Each start stands the model upright on the table at the cluster's xy centre, turned by one
    yaw; a coarse ICP runs from every start and the best two are refined at a tighter distance,
    onto the model points the cameras could see at the coarse pose (`_seen_target`).
    Registrations near one of the model's rests rank before those that are not (`near_a_rest`),
    whatever their Chamfer; the best of the others is returned only when no registration is."""
    # the coarse stage works on a thinned cluster: a few hundred points settle the yaw
    sparse = cluster[:: max(len(cluster) // COARSE_POINTS, 1)]
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cluster))
    sparse_source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sparse))
    centre = cluster[:, :2].mean(axis=0)
    model_centre = model.points[:, :2].mean(axis=0)
    trees = {len(cluster): cKDTree(cluster), len(sparse): cKDTree(sparse)}

    def score(m: ModelCloud, T_base_obj: np.ndarray, observed: np.ndarray) -> float:
        seen = visible_points(m, T_base_obj, viewpoints, table_z)
        forward = m.tree.query(transform_points(np.linalg.inv(T_base_obj), observed))[0].mean()
        backward = trees[len(observed)].query(seen)[0].mean() if len(seen) else np.inf
        # rounded, so near-ties (a symmetric shape's equivalent poses) break by start order, not by
        # the last bits of open3d's parallel sums, which differ from run to run
        return round(float((forward + backward) / 2), SCORE_DECIMALS)

    rough = model.coarse or model
    coarse = []
    for R_rest in model.rests:
        for a in np.arange(yaws) * 2 * np.pi / yaws:
            T = yaw_pose(a)
            T[:3, :3] = T[:3, :3] @ R_rest
            T[:2, 3] = centre - (T[:3, :3] @ np.r_[model_centre, 0.0])[:2]
            T[2, 3] = table_z - float((model.points @ T[:3, :3].T)[:, 2].min())
            T_obj_base = _icp(sparse_source, rough.target, np.linalg.inv(T), max_distance, max(iterations // 3, 5))
            T_base_obj = np.linalg.inv(T_obj_base)
            coarse.append((not near_a_rest(model, T_base_obj), score(rough, T_base_obj, sparse), T_base_obj))
    coarse.sort(key=lambda c: c[:2])  # stable: ties keep the order of the starts

    def fine(T_base_obj: np.ndarray) -> tuple[bool, float, np.ndarray]:
        seen = _seen_target(model, T_base_obj, viewpoints, table_z)
        target = model.target if seen is None else seen
        T_fine = np.linalg.inv(_icp(source, target, np.linalg.inv(T_base_obj), max_distance / 3, iterations))
        return not near_a_rest(model, T_fine), score(model, T_fine, cluster), T_fine

    best = (True, np.inf, np.eye(4))
    for _, _, T_base_obj in coarse[:2]:
        refined = fine(T_base_obj)
        if refined[:2] < best[:2]:
            best = refined
    # a shape that registers as well at other poses (a lying capsule at any roll about its axis)
    # is reported at the one nearest its rests: its grasp, set in the object frame, was meant for
    # that one (a capsule seen rolled 32 deg was grasped from 32 deg off vertical, a finger on the
    # table). The turn is scored as it is: ICP from it slides back along the symmetry, to where the
    # mesh's facets happen to fit a hair better
    for turned in _turned_towards_a_rest(model, best[2]):
        fit = score(model, turned, cluster)
        nearer = _rest_tilt(model, turned) < _rest_tilt(model, best[2]) - SYMMETRIC_TILT_GAIN
        if near_a_rest(model, turned) and nearer and fit <= best[1] + max(SYMMETRIC_TIE * best[1], SYMMETRIC_TIE_FLOOR):
            best = (False, fit, turned)
    return best[1], best[2]


def _rest_tilt(model: ModelCloud, T_base_obj: np.ndarray) -> float:
    """How far (rad) the pose tilts the object from its nearest rest (yaw is free)."""
    return min(_tilt_between(T_base_obj[:3, :3], R) for R in model.rests)


def _turned_towards_a_rest(model: ModelCloud, T_base_obj: np.ndarray) -> list[np.ndarray]:
    """The pose turned about each principal axis of the model (through its centroid) by the angle
    that brings it nearest its nearest rest; none when it lies within SYMMETRIC_TILT of a rest."""
    if _rest_tilt(model, T_base_obj) <= SYMMETRIC_TILT:
        return []
    c = model.points.mean(axis=0)
    axes = np.linalg.eigh(np.cov((model.points - c).T))[1].T
    up = T_base_obj[2, :3]  # the table's up in the object frame
    rest = max(model.rests, key=lambda R: float(R[2] @ up))[2]
    turned = []
    for u in axes:
        # turning the object by t about u moves its up direction to R_u(-t) up; the angle that
        # brings it nearest the rest's: maximise rest . R_u(t)^T up = (R_u(t) rest) . up
        a = float(rest @ up - (u @ rest) * (u @ up))
        b = float(np.cross(u, rest) @ up)
        t = float(np.arctan2(b, a))
        if abs(t) < SYMMETRIC_TILT:
            continue
        R = _axis_angle(u, t)
        about = np.eye(4)
        about[:3, :3], about[:3, 3] = R, c - R @ c
        turned.append(T_base_obj @ about)
    return turned


def _axis_angle(u: np.ndarray, t: float) -> np.ndarray:
    k = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * (k @ k)


def refine_pose(
    cloud: np.ndarray, model: ModelCloud, T_base_guess: np.ndarray, *, max_distance: float, iterations: int
) -> tuple[np.ndarray, float]:
    """(T_base_obj, mean distance of the matched points) of `model` registered onto `cloud` from a
    close guess (a just-released object near its planned pose): the points within `max_distance`
    of the model at the guess, then ICP at that distance and at a third of it."""
    near = model.tree.query(transform_points(np.linalg.inv(T_base_guess), cloud), distance_upper_bound=max_distance)[0]
    observed = cloud[np.isfinite(near)]
    if len(observed) < 30:
        return T_base_guess, float("inf")
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(observed))
    T_obj_base = np.linalg.inv(T_base_guess)
    for distance in (max_distance, max_distance / 3):
        T_obj_base = _icp(source, model.target, T_obj_base, distance, iterations)
    residual = model.tree.query(transform_points(T_obj_base, observed))[0]
    return np.linalg.inv(T_obj_base), float(np.median(residual))


def identify(
    cluster: np.ndarray,
    models: Sequence[ModelCloud],
    *,
    table_z: float,
    viewpoints: np.ndarray,
    yaws: int,
    max_distance: float,
    iterations: int,
    unrecognised: float,
    touching_margin: float,
) -> Identification:
    """The catalog shape and pose that explain `cluster` (base) best. Where even the best Chamfer
    exceeds `unrecognised` metres: ObjectsTouching when the cluster spans more than that shape by
    over `touching_margin` metres, else UnrecognisedObject. Only there: a span is a maximum, which
    a few stray points set (flying pixels added to the simulated depth took a lone duck 10 mm
    past its shape, identified at 1.7 mm), while a second object in the cluster lies far from any
    one shape's surface (the pairs seen as one matched at 6.7 to 13.5 mm)."""
    results = []
    for model in models:
        chamfer, T = match_model(
            cluster,
            model,
            table_z=table_z,
            viewpoints=np.asarray(viewpoints, np.float64).reshape(-1, 3),
            yaws=yaws,
            max_distance=max_distance,
            iterations=iterations,
        )
        results.append((chamfer, T, model))
    chamfer, T, model = min(results, key=lambda r: r[0])
    if chamfer > unrecognised:
        extent = span(cluster)
        if extent > model.span + touching_margin:
            x, y = cluster[:, :2].mean(axis=0)
            raise ObjectsTouching(len(cluster), (float(x), float(y)), extent, model.ids[0], model.span)
        raise UnrecognisedObject(model.ids[0], chamfer, unrecognised)
    scores = {m.ids[0]: c for c, _, m in results}
    return Identification(model.ids[0], model.ids, T, chamfer, scores, len(cluster))
