"""The station's perception step: cameras in, C_k and the staged object's id and pose out.

`CameraPerception` runs the core/perception pipeline on any `robot.base.Camera` (simulated or
RealSense): calibrate each camera on the table marker once, then per step average depth over
captures and settle its flying pixels, merge both views in `base`, remove the table (RANSAC),
crop the container (C_k, in ws) and the staging area, cluster it (DBSCAN) and identify the
largest cluster (ICP + Chamfer); a second object beside it is refused (StagingCrowded), not ignored.

Both cameras look over the same container wall, so a low object just behind it can be hidden from
both. C_k takes the models of the objects placed so far (`remember`) in the columns that no camera
sees at all, each re-located on the fresh view first (core/perception/tracking).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from core.catalog import Catalog, CatalogObject
from core.config import DensepackConfig
from core.geometry import transform_points
from core.perception.calibration import (
    LevellingError,
    camera_extrinsics,
    check_depth_scale,
    level_on_table,
    marker_frame,
    plane_change,
    table_plane,
)
from core.perception.clouds import (
    above_plane,
    clusters,
    crop_box,
    depth_over_captures,
    depth_to_points,
    edge_distance,
    extrude_to_floor,
    fit_plane,
    limit_threads,
    merge_views,
    other_objects,
    rounded,
    settle_flying_pixels,
    stray_pieces,
    voxel_down,
)
from core.perception.errors import (
    CalibrationError,
    CameraMoved,
    NoObjectFound,
    ObjectNotLocated,
    ObjectOutOfView,
    StagingCrowded,
)
from core.perception.identify import Identification, ModelCloud, identify, model_library
from core.perception.tracking import View, second_look, track, track_placed
from robot.base import Camera, CameraFault

#: a cluster taken for a piece of the staged object lies on its identified model within this
#: many times perception.unrecognised_chamfer, or it is another object beside it
PIECE_TOLERANCE = 2.0
#: the table plane is fitted on a cloud thinned to this voxel (metres): plenty for a plane
PLANE_VOXEL = 0.01
#: the table a calibrated camera sees is looked for this close to its height (below a 28 mm part's
#: top, so a flat part staged on the table is not taken for it): a camera knocked so
#: far that its table leaves the band has moved too
MOVED_BAND = 0.015
#: calibration levels each camera on the depth points this close to the table (metres, as first
#: calibrated) outside the container's footprint: the table, the marker, nothing standing on them
LEVEL_BAND = 0.02
#: at most this many cluster points go into identification
MAX_MATCH_POINTS = 1500
#: pixels: a staged object this close to the edge of a camera's image is cut off there (what the
#: image's edge cuts reads 0-1 px; with the default cameras every staged object lies 91 px or more
#: inside both images, in 45 stagings of both sets)
EDGE_PIXELS = 2.0
#: (m) a table whose depth points scatter more than this about its plane (median distance) is
#: seen through noisy depth: the simulated D415 and D455 read 0.2 mm, and at ten times their depth
#: noise 3-4 mm, where the plane's fit alone tilts 0.4 degrees with the camera still
NOISY_TABLE = 0.001


@dataclass
class Percept:
    container_cloud: np.ndarray  # (N, 3) C_k in ws, what the planner gets
    target: Identification
    seconds: float
    timings: dict[str, float] = field(default_factory=dict)
    observed: np.ndarray | None = None  # (M, 3) ws: the container as seen, before the sides are filled
    #: catalog ids of placed objects no registration on this view agrees with: C_k holds what the
    #: cameras see of them, but not their model where no camera sees
    untracked: tuple[str, ...] = ()


class Perception(Protocol):
    name: str

    def perceive(self) -> Percept:
        """C_k and the staged object; raises NoObjectFound / StagingCrowded / UnrecognisedObject /
        CameraFault."""
        ...

    def locate(self, obj: CatalogObject, T_base_guess: np.ndarray) -> np.ndarray:
        """T_base_obj of a known object near a close guess (one just released); raises
        ObjectNotLocated when the view shows no such object there, or CameraFault."""
        ...

    def remember(self, obj: CatalogObject, T_base_obj: np.ndarray) -> None:
        """`obj` now lies in the container at about T_base_obj: C_k holds it where no camera sees."""
        ...


def staging_box(config: DensepackConfig) -> tuple[np.ndarray, np.ndarray]:
    """xy bounds (base) of where a staged object can lie: the staging area plus a margin."""
    lay = config.layout
    half = np.asarray(lay.staging_half_size) + config.perception.staging_margin
    return np.asarray(lay.staging_center) - half, np.asarray(lay.staging_center) + half


def container_box(config: DensepackConfig) -> tuple[np.ndarray, np.ndarray]:
    """The C_k crop in ws: inside the walls, above the floor, up to a little over the rim."""
    p, c = config.perception, config.container
    lo = np.array([p.container_inset, p.container_inset, p.container_floor_clearance])
    hi = np.array([c.inner[0] - p.container_inset, c.inner[1] - p.container_inset, c.inner[2] + 0.05])
    return lo, hi


def _crowded(crowd: list[np.ndarray]) -> StagingCrowded:
    """StagingCrowded for these clusters (base), the staged object's first."""
    return StagingCrowded([len(c) for c in crowd], [(float(c[:, 0].mean()), float(c[:, 1].mean())) for c in crowd])


class CameraPerception:
    name = "cameras"

    def __init__(
        self, cameras: Sequence[Camera], catalog: Catalog, config: DensepackConfig, T_base_ws: np.ndarray, seed: int = 0
    ) -> None:
        self.cameras = list(cameras)
        self.config = config
        self.T_base_ws = T_base_ws
        self.seed = seed
        limit_threads(config.perception.threads)
        self.models: list[ModelCloud] = model_library(
            [(o.id, o.mesh) for o in catalog.objects.values()], config.perception.model_spacing, seed=seed
        )
        self.extrinsics: dict[str, np.ndarray] = {}
        self.tables: dict[str, np.ndarray] = {}  # base: the table plane each camera saw when calibrated
        self.table_scatter: dict[str, float] = {}  # m: how far its points lay from that plane (median)
        self.images: dict[str, tuple[np.ndarray, tuple[int, int]]] = {}  # K and (height, width) of its depth
        self.T_base_marker = marker_frame(config.perception.marker.position, config.perception.marker.yaw)
        self.placed: list[tuple[ModelCloud, np.ndarray]] = []  # in the container: shape, T_ws_obj as last located
        self.placed_ids: list[str] = []  # their catalog ids, in the same order

    def calibrate(self) -> dict[str, np.ndarray]:
        """T_base_cam of every camera from the marker, levelled on the table its depth shows
        (`perception.level_on_table`); CalibrationError names a camera that fails."""
        m, p = self.config.perception.marker, self.config.perception
        for cam in self.cameras:
            colors = [f.color for f in cam.captures(p.calibration_captures, depth=False) if f.color is not None]
            K = cam.capture(color=False, depth=False).K
            T = camera_extrinsics(
                cam.name, colors, K, self.T_base_marker, dictionary=m.dictionary, marker_id=m.id, length=m.length
            )
            depth, K_depth = self._depth(cam)
            check_depth_scale(cam.name, depth, K_depth, T, self.T_base_marker[:3, 3], m.length)
            points = self._points(depth, K_depth)
            if p.level_on_table:
                try:
                    T = level_on_table(
                        T,
                        self._off_the_container(T, points),
                        self.T_base_marker[:3, 3],
                        band=LEVEL_BAND,
                        distance=p.plane_distance,
                        iterations=p.plane_iterations,
                        table_z=m.position[2],  # the marker lies on the table (to a sheet's thickness)
                        seed=self.seed,
                    )
                except LevellingError as err:
                    raise CalibrationError(cam.name, f"{err} (perception.level_on_table)") from None
            self.extrinsics[cam.name] = T
            self.tables.pop(cam.name, None)
            with contextlib.suppress(LevellingError):  # no table beside the container: nothing to tell a move by
                self.tables[cam.name], self.table_scatter[cam.name] = self._table_seen(T, points)
        return dict(self.extrinsics)

    def _table_seen(self, T_base_cam: np.ndarray, points_cam: np.ndarray) -> tuple[np.ndarray, float]:
        """((4,) base, m): the table plane a camera's points show beside the container, and the
        median distance of the points it was fitted on from it (the depth's noise on the table)."""
        p = self.config.perception
        return table_plane(
            T_base_cam,
            voxel_down(self._off_the_container(T_base_cam, points_cam), PLANE_VOXEL / 2),
            p.marker.position[2],
            band=MOVED_BAND,
            distance=p.plane_distance,
            iterations=p.plane_iterations,
            seed=self.seed,
        )

    def _check_still(self, name: str, points_cam: np.ndarray) -> None:
        """CameraMoved when the table this camera sees has tilted or shifted since calibration:
        a knocked camera's clouds would be put where nothing is, and planned on."""
        p, before = self.config.perception, self.tables.get(name)
        if before is None or (p.moved_tilt == 0 and p.moved_shift == 0):
            return
        try:
            after, scatter = self._table_seen(self.extrinsics[name], points_cam)
        except LevellingError:
            raise CameraMoved(name, "its depth shows no table where calibration saw it; calibrate it again") from None
        tilt, shift = plane_change(before, after, self.T_base_marker[:3, 3])
        if (p.moved_tilt and np.degrees(tilt) > p.moved_tilt) or (p.moved_shift and shift > p.moved_shift):
            # noisy depth tilts a still camera's table too, and calibrating again does not cure it
            noisy = (
                f"; but its depth is noisy: the table's points lie {scatter * 1000:.1f} mm from its plane (median; "
                f"{self.table_scatter.get(name, scatter) * 1000:.1f} mm at calibration, 0.2 mm for a clean camera), "
                "which tilts the plane fitted on them with the camera still: check the camera's depth (lighting, "
                "the IR projector, its preset) before calibrating"
                if scatter > NOISY_TABLE
                else ""
            )
            raise CameraMoved(
                name,
                f"the table its depth shows is tilted {np.degrees(tilt):.2f} degrees and shifted {shift * 1000:.1f} mm "
                f"from where calibration saw it (perception.moved_tilt {p.moved_tilt}, moved_shift {p.moved_shift} m); "
                f"calibrate it again{noisy}",
            )

    def _off_the_container(self, T_base_cam: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
        """The camera-frame points that fall outside the container's footprint, walls included."""
        lo, hi = container_box(self.config)
        wall = self.config.layout.wall_thickness + self.config.perception.container_inset
        ws = transform_points(np.linalg.inv(self.T_base_ws) @ T_base_cam, points_cam)
        inside = np.all((ws[:, :2] > lo[:2] - wall) & (ws[:, :2] < hi[:2] + wall), axis=1)
        return points_cam[~inside]

    def _depth(self, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """(depth, K): `perception.captures` depth frames as one (`depth_over_captures`) and their intrinsics;
        CameraFault when too little of the image has depth."""
        p = self.config.perception
        frames = list(cam.captures(p.captures, color=False))
        depth = depth_over_captures(np.stack([f.depth for f in frames if f.depth is not None]), p.min_valid_fraction)
        coverage = float(np.mean(depth > 0))
        if coverage < p.min_depth_coverage:
            raise CameraFault(f"camera {cam.name!r} returned no depth ({coverage:.0%} of its pixels)")
        self.images[cam.name] = (frames[0].K, (int(depth.shape[0]), int(depth.shape[1])))
        return depth, frames[0].K

    def _points(self, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(N, 3) camera frame: `depth` back-projected, its flying pixels settled first."""
        step = self.config.perception.flying_pixel_step
        return depth_to_points(settle_flying_pixels(depth, step) if step > 0 else depth, K)

    def _depth_points(self, cam: Camera) -> np.ndarray:
        """(N, 3) camera frame: the captures' depth (`_depth`), back-projected (`_points`)."""
        return self._points(*self._depth(cam))

    def _views(self) -> list[tuple[np.ndarray, np.ndarray]]:
        views = []
        for cam in self.cameras:
            if cam.name not in self.extrinsics:
                raise CalibrationError(cam.name, "not calibrated; run calibrate() first")
            points = self._depth_points(cam)
            self._check_still(cam.name, points)
            views.append((self.extrinsics[cam.name], points))
        return views

    def locate(self, obj: CatalogObject, T_base_guess: np.ndarray) -> np.ndarray:
        """The released object's pose on a fresh view: the guess or its ICP re-fit, whichever agrees
        better with the view, else the wider search (core/perception/tracking). Where nothing agrees
        on the whole view, it is tracked again on what the objects placed before it leave
        unexplained; where nothing agrees there either, ObjectNotLocated (the caller keeps its
        guess, and says so: it may be hidden, or gone)."""
        cloud, _, above = self._table(merge_views(self._views()))
        view = self._view(cloud, self._observed(above))
        model, guess = self._model(obj.id), np.linalg.inv(self.T_base_ws) @ T_base_guess
        iterations = self.config.perception.icp_iterations
        T = track(view, model, guess, iterations)
        if T is None:
            # again on what the objects placed before it do not explain, those the view still agrees
            # with where they were last seen (the push may have shoved one, a lost one is not there)
            neighbours = [transform_points(T_n, m.points) for m, T_n in self.placed]
            neighbours = [points for points in neighbours if view.trusts(points)]
            if neighbours:
                T = second_look(view.without(np.concatenate(neighbours)), model, guess, iterations)
        if T is None:
            centre = transform_points(guess, model.points).mean(axis=0)  # not the mesh origin: may lie off it
            raise ObjectNotLocated(obj.id, (float(centre[0]), float(centre[1]), float(centre[2])))
        return rounded(self.T_base_ws @ T)

    def _model(self, object_id: str) -> ModelCloud:
        return next(m for m in self.models if object_id in m.ids)

    def remember(self, obj: CatalogObject, T_base_obj: np.ndarray) -> None:
        self.placed.append((self._model(obj.id), np.linalg.inv(self.T_base_ws) @ T_base_obj))
        self.placed_ids.append(obj.id)

    def _hidden_placed(self, view: View) -> tuple[np.ndarray, tuple[str, ...]]:
        """(N, 3) ws: the placed objects' model surfaces in the columns no camera sees at all, each
        re-located on this view first; and the ids of those no registration agrees with, which
        are left out: each moved or cannot be told, and a wrong fill would be worse than none."""
        parts, untracked = [], []
        found = track_placed(view, self.placed, self.config.perception.icp_iterations)
        for n, ((model, _), T) in enumerate(zip(self.placed, found, strict=True)):
            if T is None:
                untracked.append(self.placed_ids[n])
                continue
            T = rounded(T)
            self.placed[n] = (model, T)
            parts.append(view.unseen(transform_points(T, model.points)))
        return (np.concatenate(parts) if parts else np.zeros((0, 3))), tuple(untracked)

    def _table(self, cloud: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cloud, plane, above) base: the merged cloud cropped to a box around the container and
        the staging area, the table plane fitted on it, and what stands above that plane."""
        p = self.config.perception
        (slo, shi), (clo, chi) = staging_box(self.config), container_box(self.config)
        ws_lo, ws_hi = transform_points(self.T_base_ws, clo[None])[0], transform_points(self.T_base_ws, chi[None])[0]
        table_z = self.config.perception.marker.position[2]  # the marker lies on the table
        lo = np.minimum(np.r_[slo, table_z - 0.05], ws_lo) - [0.03, 0.03, 0.0]
        hi = np.maximum(np.r_[shi, ws_hi[2]], ws_hi) + [0.03, 0.03, 0.0]
        cloud = crop_box(cloud, lo, hi)
        try:
            plane = fit_plane(voxel_down(cloud, PLANE_VOXEL), p.plane_distance, p.plane_iterations, seed=self.seed)
        except ValueError as err:  # something fills the views, or a camera was knocked off its mount
            names = ", ".join(repr(c.name) for c in self.cameras)
            raise CameraFault(
                f"cameras {names} see no table around the container and the staging area ({err}): "
                "is a camera knocked off its mount, or is something in front of them?"
            ) from None
        return cloud, plane, above_plane(cloud, plane, p.plane_distance)

    def _observed(self, above: np.ndarray) -> np.ndarray:
        """(N, 3) ws: the container as seen, the points above the table in it, thinned."""
        clo, chi = container_box(self.config)
        in_ws = transform_points(np.linalg.inv(self.T_base_ws), above)
        return voxel_down(crop_box(in_ws, clo, chi), self.config.perception.voxel)

    def _view(self, cloud: np.ndarray, observed: np.ndarray) -> View:
        """The View of `observed`, with the highest point of every column of the whole cloud over
        the container, its floor included."""
        clo, chi = container_box(self.config)
        seen = crop_box(transform_points(np.linalg.inv(self.T_base_ws), cloud), np.r_[clo[:2], -np.inf], chi)
        return View.of(observed, seen, self.config.container.inner[:2], self.config.perception.fill_cell)

    def perceive(self) -> Percept:
        p = self.config.perception
        t0 = time.perf_counter()
        cloud = merge_views(self._views())
        t1 = time.perf_counter()
        cloud, plane, above = self._table(cloud)
        t2 = time.perf_counter()
        observed = container = self._observed(above)
        untracked: tuple[str, ...] = ()
        tracked = time.perf_counter()
        if p.remember_placed and self.placed:  # the column tops are wanted only to track placed objects
            clo, chi = container_box(self.config)
            hidden, untracked = self._hidden_placed(self._view(cloud, observed))
            hidden = crop_box(hidden, clo, chi)
            container = np.concatenate([observed, voxel_down(hidden, p.voxel)])
        tracked = time.perf_counter() - tracked
        if p.fill_sides:
            container = extrude_to_floor(container, p.fill_cell)
        slo, shi = staging_box(self.config)
        staged = voxel_down(crop_box(above, np.r_[slo, -np.inf], np.r_[shi, np.inf]), p.voxel)
        found = [c for c in clusters(staged, p.dbscan_eps, p.dbscan_min_points) if len(c) >= p.min_cluster_points]
        if not found:
            raise NoObjectFound(f"no object found in the staging area ({len(staged)} points above the table there)")
        others = other_objects(found, p.crowded_fraction, p.crowded_gap)
        if others:  # the largest is not necessarily the one meant; a pick would take it regardless
            raise _crowded([found[0], *others])
        # its pieces too: a mug's body alone registers at any yaw, and one camera saw its handle
        # apart (registered on the body, the model's handle lay 27 mm off the one seen)
        cluster = np.concatenate(found)
        cut = [
            c.name
            for c in self.cameras
            if edge_distance(cluster, self.extrinsics[c.name], *self.images[c.name]) <= EDGE_PIXELS
        ]
        if cut and len(cut) == len(self.cameras):  # a camera that sees all of it makes up for the others
            raise ObjectOutOfView(cut)
        if len(cluster) > MAX_MATCH_POINTS:
            cluster = cluster[np.random.default_rng(self.seed).choice(len(cluster), MAX_MATCH_POINTS, replace=False)]
        t3 = time.perf_counter()
        centre = cluster.mean(axis=0)
        table_z = -(plane[0] * centre[0] + plane[1] * centre[1] + plane[3]) / plane[2]
        target = identify(
            cluster,
            self.models,
            table_z=float(table_z),
            viewpoints=np.array([T[:3, 3] for T in self.extrinsics.values()]),
            yaws=p.icp_yaws,
            max_distance=p.icp_max_distance,
            iterations=p.icp_iterations,
            unrecognised=p.unrecognised_chamfer,
            touching_margin=p.touching_margin,
        )
        t4 = time.perf_counter()
        timings = {
            "capture": t1 - t0,
            "table": t2 - t1,
            "crop_cluster": t3 - t2 - tracked,
            "placed": tracked,
            "identify": t4 - t3,
        }
        target.T_base_obj = rounded(target.T_base_obj)
        surface = transform_points(target.T_base_obj, self._model(target.object_id).points)
        stray = stray_pieces(found[1:], surface, PIECE_TOLERANCE * p.unrecognised_chamfer)
        if stray:  # beside the part but not of it: which is meant is clear, but the pick may meet it
            raise _crowded([found[0], *stray])
        return Percept(container, target, t4 - t0, timings, observed, untracked)
