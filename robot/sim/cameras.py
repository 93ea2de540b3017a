"""Simulated RealSense-like RGB-D cameras and the ArUco marker they calibrate on.

pybullet renders colour and depth (TinyRenderer, CPU) through a projection built from the
camera's intrinsics, so pixels follow the same pinhole model the pipeline inverts. Depth gets a
stereo noise model, seeded: Gaussian error growing with depth squared, 1 mm quantisation,
holes next to depth steps (or, as `flying_pixel_rate` asks, depths mixed across them) and random
dropouts. A static scene is rendered once and every capture
draws fresh noise on it, as ten real frames of a still scene would differ only by sensor noise.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb
from scipy import ndimage

from core.config import MarkerConfig, SimCameraConfig
from core.perception.calibration import marker_dictionary, marker_frame
from robot.base import CameraFrame, Device, requires_connection
from robot.sim.cache import cache_root, write_atomic
from robot.sim.world import SimWorld, matrix_to_pose

NEAR, FAR = 0.05, 5.0
#: RealSense z16 depth unit
DEPTH_UNIT = 0.001
#: white border around the marker's black square, in marker cells
MARKER_BORDER_CELLS = 1
#: colour is rendered at this many times the resolution and area-averaged
COLOR_SUPERSAMPLE = 3


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_base_cam of an OpenCV camera (x right, y down, z forward) at `position` facing `target`."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = position
    return T


def intrinsics(spec: SimCameraConfig) -> np.ndarray:
    return np.array([[spec.fx, 0.0, spec.cx], [0.0, spec.fy, spec.cy], [0.0, 0.0, 1.0]])


def _gl_matrices(spec: SimCameraConfig, T_base_cam: np.ndarray) -> tuple[list[float], list[float]]:
    """pybullet (OpenGL, column-major) view and projection matrices for an OpenCV camera."""
    W, H = spec.width, spec.height
    # OpenCV puts pixel centres on integers, OpenGL half a pixel in
    cx, cy = spec.cx + 0.5, spec.cy + 0.5
    P = np.array(
        [
            [2 * spec.fx / W, 0.0, 1 - 2 * cx / W, 0.0],
            [0.0, 2 * spec.fy / H, 2 * cy / H - 1, 0.0],
            [0.0, 0.0, -(FAR + NEAR) / (FAR - NEAR), -2 * FAR * NEAR / (FAR - NEAR)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    V = np.linalg.inv(T_base_cam @ np.diag([1.0, -1.0, -1.0, 1.0]))  # OpenGL looks down -z, y up
    return V.T.flatten().tolist(), P.T.flatten().tolist()


def add_marker(world: SimWorld, marker: MarkerConfig) -> int:
    """A flat textured ArUco marker lying on the table at the configured pose; returns the body."""
    dictionary = marker_dictionary(marker.dictionary)
    cells = dictionary.markerSize + 2
    px = 40 * cells  # pixels of the black square, border bits included
    image = cv2.aruco.generateImageMarker(dictionary, marker.id, px)
    pad = px // cells * MARKER_BORDER_CELLS
    image = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    stem = cache_root(world.config) / "marker" / f"{marker.dictionary}_{marker.id}"
    rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    texture = write_atomic(Path(f"{stem}.png"), lambda tmp: cv2.imwrite(str(tmp), rgb))
    half = marker.length / 2 * image.shape[0] / px
    # a quad in the marker frame (x right, y up as the printed image is read); the image's top row is +y
    quad = (
        f"v {-half} {-half} 0\nv {half} {-half} 0\nv {half} {half} 0\nv {-half} {half} 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n"
    )
    mesh = write_atomic(Path(f"{stem}.obj"), lambda tmp: tmp.write_text(quad))
    vis = world.p.createVisualShape(pb.GEOM_MESH, fileName=str(mesh), rgbaColor=[1, 1, 1, 1])
    T = marker_frame(marker.position, marker.yaw)
    pos, quat = matrix_to_pose(T)
    body = world.p.createMultiBody(0.0, -1, vis, basePosition=pos, baseOrientation=quat)
    world.p.changeVisualShape(body, -1, textureUniqueId=world.p.loadTexture(str(texture)))
    world.static["marker"] = body
    return body


class SimCamera(Device):
    """A RealSense-like camera rendered from the simulator (implements robot.base.Camera)."""

    def __init__(self, world: SimWorld, spec: SimCameraConfig, seed: int = 0) -> None:
        super().__init__()
        self.world = world
        self.spec = spec
        self.name = spec.name
        self.K = intrinsics(spec)
        self.T_base_cam = look_at(np.asarray(spec.position), np.asarray(spec.target))  # the truth
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self._view, self._projection = _gl_matrices(spec, self.T_base_cam)
        self._color_cache: tuple[int, np.ndarray] | None = None
        self._depth_cache: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
        #: a fault to simulate: "no depth" makes every capture return an empty depth image
        self.fault: str | None = None

    def move(self, T_base_cam: np.ndarray) -> None:
        """Put the camera elsewhere (a knock on its mount, simulated): what it renders follows,
        the perception's calibration of it does not."""
        self.T_base_cam = np.asarray(T_base_cam, float)
        self._view, self._projection = _gl_matrices(self.spec, self.T_base_cam)
        self._color_cache = self._depth_cache = None

    def _image(self, scale: int) -> tuple[np.ndarray, np.ndarray]:
        s = self.spec
        # the projection is in normalised device coordinates: the same matrix at any resolution
        _, _, rgba, buffer, _ = self.world.p.getCameraImage(
            s.width * scale,
            s.height * scale,
            self._view,
            self._projection,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            shadow=0,
        )
        return np.asarray(rgba, np.uint8).reshape(s.height * scale, s.width * scale, 4), np.asarray(buffer)

    def _color(self) -> np.ndarray:
        """Colour with each pixel the mean of COLOR_SUPERSAMPLE^2 rendered ones: a real sensor pixel
        integrates the light over its area, which gives edges the grey levels sub-pixel corner
        refinement needs (TinyRenderer alone does not anti-alias)."""
        revision = self.world.revision
        if self._color_cache is None or self._color_cache[0] != revision:
            s, k = self.spec, COLOR_SUPERSAMPLE
            rgba, _ = self._image(k)
            color = rgba[:, :, :3].reshape(s.height, k, s.width, k, 3).mean(axis=(1, 3))
            self._color_cache = (revision, color.astype(np.float32))
        return self._color_cache[1]

    def _depth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(truth, seen, holes): the rendered depth; the depth the sensor reads before its noise
        (the truth, but where a pixel flies its mix across the step); and the pixels next to a step
        over `edge_step` that may lose their return (a flying one returns its mix instead)."""
        revision = self.world.revision
        if self._depth_cache is None or self._depth_cache[0] != revision:
            s = self.spec
            _, buffer = self._image(1)
            d = buffer.astype(np.float32).reshape(s.height, s.width)
            depth = FAR * NEAR / (FAR - (FAR - NEAR) * d)
            near, far = ndimage.minimum_filter(depth, 3), ndimage.maximum_filter(depth, 3)
            edges = far - near > s.edge_step
            seen, holes = depth, edges
            if s.flying_pixel_rate > 0:
                # which pixels fly and how they mix is fixed by the scene, as a real sensor's are;
                # drawn apart from the per-capture noise so the rate leaves that stream as it was
                rng = np.random.default_rng((self.seed, revision))
                fly = edges & (rng.random(depth.shape, dtype=np.float32) < s.flying_pixel_rate)
                mix = near + rng.random(depth.shape, dtype=np.float32) * (far - near)
                seen, holes = np.where(fly, mix, depth), edges & ~fly
            self._depth_cache = (revision, depth, seen, holes)
        return self._depth_cache[1], self._depth_cache[2], self._depth_cache[3]

    @requires_connection
    def capture(self, *, color: bool = True, depth: bool = True) -> CameraFrame:
        s = self.spec
        rgb = None
        if color:
            clean = self._color()
            rgb = np.clip(clean + self.rng.normal(0.0, s.color_noise, clean.shape), 0, 255).astype(np.uint8)
        z = None
        if depth:
            truth, seen, holes = self._depth()
            shape = truth.shape
            sigma = seen**2 * np.float32(s.subpixel / (s.fx * s.baseline))
            z = seen + self.rng.standard_normal(shape, dtype=np.float32) * sigma
            z = np.round(z / DEPTH_UNIT) * DEPTH_UNIT
            u = self.rng.random(shape, dtype=np.float32)
            lost = (holes & (u < s.edge_hole_rate)) | (self.rng.random(shape, dtype=np.float32) < s.dropout_rate)
            z[lost | (truth < s.min_depth) | (truth > s.max_depth)] = 0.0
            if self.fault == "no depth":
                z[:] = 0.0
        return CameraFrame(rgb, z, self.K.copy(), self.world.time)

    def captures(self, count: int, *, color: bool = True, depth: bool = True) -> Iterator[CameraFrame]:
        for _ in range(count):
            yield self.capture(color=color, depth=depth)

    def true_depth(self) -> np.ndarray:
        """The noise-free depth image (ground truth for benchmarks; no real camera has it)."""
        return self._depth()[0].copy()
