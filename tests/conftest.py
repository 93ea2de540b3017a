"""Shared fixtures: the default config and the shipped catalogs, loaded once per session."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from core.catalog import Catalog, load_catalog
from core.config import DensepackConfig, load_config

ROOT = Path(__file__).resolve().parents[1]


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--device", default="cpu", help="torch device for objective tests (cpu or cuda)")


@pytest.fixture(scope="session")
def device(request: pytest.FixtureRequest) -> str:
    dev = request.config.getoption("--device")
    if dev == "cuda" and not torch.cuda.is_available():
        pytest.skip("CUDA requested but not available")
    return dev


@pytest.fixture(scope="session")
def config() -> DensepackConfig:
    return load_config()


def _shipped(config: DensepackConfig, name: str) -> Catalog:
    path = ROOT / "core" / "objects" / name / "catalog.yaml"
    return load_catalog(path, config.container, config.gripper, config.geometry.cloud_spacing)


@pytest.fixture(scope="session")
def printed(config: DensepackConfig) -> Catalog:
    return _shipped(config, "printed")


@pytest.fixture(scope="session")
def ycb(config: DensepackConfig) -> Catalog:
    return _shipped(config, "ycb")


@pytest.fixture(scope="session")
def sim_config(config: DensepackConfig, tmp_path_factory: pytest.TempPathFactory) -> DensepackConfig:
    """The default config with the simulator's caches (convex parts, URDF, marker) in a session folder."""
    cache = str(tmp_path_factory.mktemp("sim-cache"))
    return config.model_copy(update={"sim": config.sim.model_copy(update={"cache_dir": cache})})
