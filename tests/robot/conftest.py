"""Physics fixtures: an oracle-perception config and a fresh station per test."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from core.catalog import Catalog, CatalogObject
from core.config import DensepackConfig
from robot.episode import PhysicsEpisode


@pytest.fixture(scope="session")
def oracle_config(sim_config: DensepackConfig) -> DensepackConfig:
    """The sim config with ground-truth perception, for tests about execution rather than sight."""
    return sim_config.model_copy(update={"perception": sim_config.perception.model_copy(update={"source": "oracle"})})


@pytest.fixture
def station(printed: Catalog, oracle_config: DensepackConfig) -> Iterator[PhysicsEpisode]:
    with PhysicsEpisode(printed, oracle_config, seed=3) as episode:
        yield episode


def place_in_container(
    episode: PhysicsEpisode, key: str, obj: CatalogObject, xy_ws: tuple[float, float], yaw: float = 0.0
) -> np.ndarray:
    """Put `obj` upright on the container floor at ws (x, y) of its bounding-box centre; settle it."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    lo, hi = obj.bounds
    T_ws = np.eye(4)
    T_ws[:3, :3] = R
    centre = R @ ((lo + hi) / 2)
    T_ws[:3, 3] = [xy_ws[0] - centre[0], xy_ws[1] - centre[1], -lo[2] + 0.0005]
    episode.world.add_object(key, obj, episode.world.T_base_ws @ T_ws)
    episode.world.step(120)
    episode.placed.append(key)
    return np.linalg.inv(episode.world.T_base_ws) @ episode.world.object_pose(key)
