"""Orders without the console: `densepack pack --mode sim` and the benchmarks run the physics
station through the same state machine the server uses, in auto mode, in this thread."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from core.catalog import Catalog
from core.choices import Ablation, Planner
from core.config import DensepackConfig
from core.episode import EpisodeResult, Placement
from robot.episode import PhysicsEpisode
from server.station import Mode, Station


def run_order(
    episode: PhysicsEpisode,
    order: list[str],
    *,
    planner: Planner = "cma",
    ablation: Ablation = "A0",
    on_placement: Callable[[Placement], None] | None = None,
) -> EpisodeResult:
    """Pack `order` on an open physics station. A station fault (a blind camera, a physics
    blow-up) ends the order; the summary's `station_fault` says what it was."""
    n = episode.begin(order, planner=planner, ablation=ablation)

    def relay(event: dict[str, Any]) -> None:
        if event["type"] == "placement" and on_placement is not None:
            on_placement(episode.placements[-1])

    station = Station(episode, n, Mode.AUTO, seed=episode.seed, on_event=relay, wait_on_fault=False)
    station.run()
    episode.station_fault = station.fault
    return episode.result()


def run_physics_episode(
    catalog: Catalog,
    order: list[str],
    config: DensepackConfig,
    *,
    planner: Planner = "cma",
    ablation: Ablation = "A0",
    seed: int = 0,
    on_placement: Callable[[Placement], None] | None = None,
) -> EpisodeResult:
    """Pack `order` (catalog ids) with the simulated Panda; unknown ids fail before any motion."""
    catalog.resolve(order)
    with PhysicsEpisode(catalog, config, seed=seed) as episode:
        return run_order(episode, order, planner=planner, ablation=ablation, on_placement=on_placement)
