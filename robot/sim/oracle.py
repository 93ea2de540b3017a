"""Oracle perception: what the cameras would report, taken from the simulator's ground truth.

C_k is the union of the placed objects' surface clouds at their true poses; the staged object's
pose is the truth plus configurable noise, so perception drift is present. The perception
pipeline (two RGB-D cameras) replaces it; the oracle stays as a switch.
"""

from __future__ import annotations

import numpy as np

from core.geometry import transform_points
from robot.sim.world import SimWorld


class OraclePerception:
    name = "oracle"

    def __init__(self, world: SimWorld, seed: int = 0) -> None:
        self.world = world
        self.rng = np.random.default_rng(seed)

    def container_cloud(self, keys: list[str]) -> np.ndarray:
        """(N, 3) in ws: the surfaces of the objects `keys` where they truly lie."""
        T_ws_base = np.linalg.inv(self.world.T_base_ws)
        parts = [transform_points(T_ws_base @ self.world.object_pose(k), self.world.objects[k].obj.cloud) for k in keys]
        return np.concatenate(parts) if parts else np.zeros((0, 3))

    def staged_pose(self, key: str) -> np.ndarray:
        """T_base_obj of the staged object as perception would estimate it (truth + noise)."""
        return self.object_pose(key)

    def object_pose(self, key: str) -> np.ndarray:
        """T_base_obj of object `key` (staged or just released) as perception would estimate it:
        the truth plus the configured position and yaw noise."""
        sim = self.world.config.sim
        T = self.world.object_pose(key)
        noise = np.eye(4)
        a = self.rng.normal(0.0, sim.perception_yaw_noise)
        noise[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        noise[:2, 3] = self.rng.normal(0.0, sim.perception_position_noise, 2)
        # yaw about the object's own position, then a shift in the table plane
        centre = np.eye(4)
        centre[:3, 3] = T[:3, 3]
        return centre @ noise @ np.linalg.inv(centre) @ T
