"""Shared fixtures: the default config and the shipped catalogs, loaded once per session."""

from __future__ import annotations

import faulthandler
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from core.catalog import Catalog, load_catalog
from core.config import DensepackConfig, load_config

ROOT = Path(__file__).resolve().parents[1]
#: pytest-timeout fails a test at 900 s by a signal, which only a thread running Python sees; a
#: process whose threads are all stuck in C (a lock, a pipe, a frozen disk) never sees it and would
#: hold CI until its own limit. faulthandler's watchdog is a C thread: past this it prints every
#: thread's stack and ends the run.
HARD_LIMIT_S = 1200
_stderr = None  # the terminal's stderr, kept before capture redirects fd 2 during each test


def pytest_configure(config: pytest.Config) -> None:
    global _stderr
    _stderr = os.fdopen(os.dup(2), "w")


def pytest_unconfigure(config: pytest.Config) -> None:
    if _stderr is not None:
        _stderr.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    faulthandler.dump_traceback_later(HARD_LIMIT_S, exit=True, file=_stderr)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The slow tests first, in their order: `make test`'s two workers start the longest at once,
    not one of them alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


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
    return load_catalog(path, config)


@pytest.fixture(scope="session")
def printed(config: DensepackConfig) -> Catalog:
    return _shipped(config, "printed")


@pytest.fixture(scope="session")
def ycb(config: DensepackConfig) -> Catalog:
    return _shipped(config, "ycb")


@pytest.fixture(scope="session")
def off_origin_support(printed: Catalog, config: DensepackConfig, tmp_path_factory: pytest.TempPathFactory) -> Catalog:
    """The printed support box as a CAD export might give it: its mesh 300 mm off the mesh origin."""
    folder = tmp_path_factory.mktemp("off-origin")
    mesh = printed["support"].mesh.copy()
    mesh.apply_translation([0.3, 0.02, 0.0])
    mesh.export(folder / "support_off.stl")
    (folder / "catalog.yaml").write_text(
        "objects:\n  - id: support\n    mesh: support_off.stl\n    mass: 0.2\n    friction: 0.6\n"
    )
    return load_catalog(folder / "catalog.yaml", config)


@pytest.fixture(scope="session")
def sim_config(config: DensepackConfig, tmp_path_factory: pytest.TempPathFactory) -> DensepackConfig:
    """The default config with the simulator's caches (convex parts, URDF, marker) in a session folder."""
    cache = str(tmp_path_factory.mktemp("sim-cache"))
    return config.model_copy(update={"sim": config.sim.model_copy(update={"cache_dir": cache})})
