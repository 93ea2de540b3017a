"""The fin-ray parallel-jaw gripper: one geometry for the planner's clouds and the simulator's bodies.

TCP frame: origin midway between the finger pads, +z the approach direction (palm towards
fingertips), y the jaw axis along which the fingers close, x completing a right-handed frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh

from core.config import GripperConfig

#: metres of the palm's sides, above its underside, that the planner's cloud keeps
PALM_BAND = 0.025


#: the hand is mounted on the Panda flange turned by this about the flange z (radians)
HAND_YAW = -np.pi / 4


class GraspWidthError(ValueError):
    """A jaw width the gripper cannot open to."""


@dataclass(frozen=True)
class FinRayGripper:
    config: GripperConfig

    @property
    def finger_base_z(self) -> float:
        """z (tcp frame, metres) of the palm face where the fingers are mounted."""
        return self.config.pad_offset - self.config.finger_length

    @property
    def flange_to_tcp(self) -> float:
        """Distance (metres) from the Panda flange down the tool axis to the tcp."""
        return self.config.palm[2] - self.finger_base_z

    def T_flange_tcp(self) -> np.ndarray:
        """The tcp in the flange frame: the hand turned by HAND_YAW, the tcp flange_to_tcp below."""
        c, s = np.cos(HAND_YAW), np.sin(HAND_YAW)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[2, 3] = self.flange_to_tcp
        return T

    @property
    def tip_z(self) -> float:
        """z (tcp frame, metres) of the fingertips."""
        return self.config.pad_offset

    def check_width(self, width: float) -> None:
        if not 0.0 <= width <= self.config.max_opening:
            raise GraspWidthError(
                f"jaw width {width * 1000:.1f} mm is outside the gripper's opening "
                f"0-{self.config.max_opening * 1000:.1f} mm"
            )

    def release_width(self, width: float, opening: float) -> float:
        """Jaw width (metres) at release: `opening` wider than the grasp, within the stroke. The
        planner keeps the fingers' room at this width, so letting go never presses a finger into
        a neighbour."""
        return min(width + opening, self.config.max_opening)

    def palm_mesh(self) -> trimesh.Trimesh:
        px, py, pz = self.config.palm
        T = np.eye(4)
        T[2, 3] = self.finger_base_z - pz / 2
        return trimesh.creation.box(extents=(px, py, pz), transform=T)

    def finger_mesh(self, width: float, side: int) -> trimesh.Trimesh:
        """One fin-ray wedge; side +1 or -1 along the jaw axis. width: pad gap, metres."""
        self.check_width(width)
        c = self.config
        half_w = c.finger_width / 2
        inner = side * width / 2
        verts = []
        for z, thick in ((self.finger_base_z, c.finger_base_thickness), (self.tip_z, c.finger_tip_thickness)):
            for x in (-half_w, half_w):
                verts.append((x, inner, z))
                verts.append((x, inner + side * thick, z))
        return trimesh.convex.convex_hull(np.asarray(verts))

    def meshes(self, width: float) -> dict[str, trimesh.Trimesh]:
        """Palm and both fingers in the tcp frame, closed to `width` (metres)."""
        return {
            "palm": self.palm_mesh(),
            "finger_left": self.finger_mesh(width, +1),
            "finger_right": self.finger_mesh(width, -1),
        }

    def cloud(self, width: float, spacing: float, palm_spacing: float | None = None, seed: int = 0) -> np.ndarray:
        """Surface samples of palm and fingers: (N, 3) in the tcp frame, metres.

        The palm may be sampled more coarsely (`palm_spacing`). Only its underside and the
        lowest `PALM_BAND` of its sides are kept: within the 45 deg orientation cone the rest of
        the hand is always farther from the container than those.
        """
        parts = []
        for i, (name, mesh) in enumerate(self.meshes(width).items()):
            step = palm_spacing if (name == "palm" and palm_spacing) else spacing
            pts = sample_surface(mesh, step, seed + i)
            if name == "palm":
                pts = pts[pts[:, 2] > self.finger_base_z - PALM_BAND]
            parts.append(pts)
        return np.concatenate(parts, axis=0)

    def corners_and_edges(self, width: float) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (V, 3) of the convex parts (tcp frame) and their edges (E, 2) as vertex indices.

        The parts are convex, so a bounds test on corners plus the points where edges cross a
        plane (the container rim) is exact.
        """
        verts, edges, offset = [], [], 0
        for mesh in self.meshes(width).values():
            verts.append(np.asarray(mesh.vertices))
            edges.append(np.asarray(mesh.edges_unique) + offset)
            offset += len(mesh.vertices)
        return np.concatenate(verts, axis=0), np.concatenate(edges, axis=0)


def sample_surface(mesh: trimesh.Trimesh, spacing: float, seed: int = 0) -> np.ndarray:
    """Roughly even surface samples about `spacing` metres apart: (N, 3)."""
    count = max(int(np.ceil(mesh.area / spacing**2)), 16)
    # sample_surface_even logs when rejection leaves fewer points than asked; that is expected here
    log = logging.getLogger("trimesh.sample")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        points, _ = trimesh.sample.sample_surface_even(mesh, count, radius=spacing * 0.7, seed=seed)
    finally:
        log.setLevel(level)
    return np.asarray(points, dtype=np.float64)
