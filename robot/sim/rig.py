"""The simulated camera rig: the table marker, two RGB-D cameras, and the perception they feed."""

from __future__ import annotations

from core.catalog import Catalog
from core.config import DensepackConfig
from robot.loop import StationFault
from robot.perception import CameraPerception, Perception
from robot.sim.cameras import SimCamera, add_marker
from robot.sim.oracle import OraclePerception
from robot.sim.world import SimWorld


def sim_cameras(world: SimWorld, config: DensepackConfig, seed: int = 0) -> list[SimCamera]:
    """The marker on the table and the configured cameras, connected."""
    add_marker(world, config.perception.marker)
    cameras = [SimCamera(world, spec, seed=seed * 10 + i) for i, spec in enumerate(config.sim.cameras)]
    for cam in cameras:
        cam.connect()
    return cameras


def sim_perception(world: SimWorld, catalog: Catalog, config: DensepackConfig, seed: int = 0) -> Perception:
    """`perception.source` decides: the camera pipeline, calibrated now (CalibrationError names a
    camera that cannot see the marker; StationFault when there is none), or the ground-truth oracle."""
    if config.perception.source == "oracle":
        return OraclePerception(world, seed=seed)
    if not config.sim.cameras:  # else the fault read "cameras  see no table ... knocked off its mount?"
        raise StationFault("no cameras configured (sim.cameras): list them there, or use --perception oracle")
    perception = CameraPerception(sim_cameras(world, config, seed), catalog, config, world.T_base_ws, seed=seed)
    perception.calibrate()
    return perception
