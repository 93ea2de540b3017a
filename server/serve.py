"""`densepack serve`: the station in one process (uvicorn for the API, the worker thread for the
station, the 3D view), on the simulated Panda unless the config names real hardware."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import uvicorn

from core.catalog import Catalog, load_catalog
from core.config import DensepackConfig
from robot.episode import PhysicsEpisode
from server.app import create_app
from server.db import Order, Store
from server.runner import Runner

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CATALOG = ROOT / "core" / "objects" / "printed" / "catalog.yaml"


def database_url(config: DensepackConfig) -> str:
    return config.server.db_url or os.environ.get("DENSEPACK_DB_URL") or f"sqlite:///{ROOT / 'var' / 'densepack.db'}"


def api_token(config: DensepackConfig) -> str | None:
    return config.server.token or os.environ.get("DENSEPACK_TOKEN") or None


def sim_loop_factory(catalog: Catalog, config: DensepackConfig, seed: int = 0):
    """Each order gets a fresh simulated station; an interrupted one gets its placements back."""

    def make(order: Order, finished: list[dict[str, Any]]) -> PhysicsEpisode:
        episode = PhysicsEpisode(catalog, config, seed=seed + order.id)
        episode.begin(list(order.items))
        episode.restore(finished)
        return episode

    return make


def build(config: DensepackConfig, catalog_path: str | Path | None = None):
    catalog = load_catalog(
        catalog_path or config.server.catalog or DEFAULT_CATALOG,
        config.container,
        config.gripper,
        config.geometry.cloud_spacing,
    )
    store = Store(database_url(config))
    runner = Runner(store, sim_loop_factory(catalog, config))
    return create_app(runner, catalog, token=api_token(config)), runner


def serve(config: DensepackConfig, *, host: str | None = None, port: int | None = None) -> None:
    app, runner = build(config)
    runner.start()
    try:
        uvicorn.run(app, host=host or config.server.host, port=port or config.server.port, log_level="warning")
    finally:
        runner.stop()
