"""Parallel trial workers share one simulator cache: none may read another's half-written file."""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import numpy as np
import pytest

from core.catalog import load_catalog
from core.config import load_config
from robot.sim.cache import write_atomic
from robot.sim.cameras import add_marker
from robot.sim.world import SimWorld

ROOT = Path(__file__).resolve().parents[2]


def _build_station(cache_dir: str) -> int:
    """A fresh world with every printed object (the concave ones go through CoACD) and the marker."""
    base = load_config(ROOT / "config" / "default.yaml")
    config = base.model_copy(update={"sim": base.sim.model_copy(update={"cache_dir": cache_dir})})
    catalog = load_catalog(ROOT / "core" / "objects" / "printed" / "catalog.yaml", config)
    world = SimWorld(config, seed=0)
    try:
        add_marker(world, config.perception.marker)
        bodies = []
        for i, obj in enumerate(catalog.objects.values()):
            T = np.eye(4)
            T[:3, 3] = [0.2 * i, 1.0, 0.2]
            bodies.append(world.add_object(f"o{i}", obj, T).body)
        return len(set(bodies))
    finally:
        world.close()


@pytest.mark.slow
def test_workers_building_one_fresh_cache_at_once_all_succeed(tmp_path):
    cache = str(tmp_path / "cache")
    with multiprocessing.get_context("spawn").Pool(3) as pool:
        results = pool.map(_build_station, [cache] * 3)
    assert results == [7, 7, 7]
    # only finished files are left: no private temporaries
    left = sorted(p.name for p in Path(cache).rglob("*") if p.name.startswith(".") or p.name.startswith("tmp"))
    assert left == []
    # one parts file per distinct mesh (the printed set holds four shapes, three of them twice)
    parts = sorted(p.name for p in (Path(cache) / "parts").iterdir())
    assert len(parts) == 4 and all(name.endswith(".obj") for name in parts)


def test_a_reader_sees_the_old_file_or_the_new_one_never_a_part(tmp_path):
    path = tmp_path / "parts.obj"
    old, new = "a" * 1_000_000, "b" * 2_000_000
    write_atomic(path, lambda tmp: tmp.write_text(old))
    seen = []

    def write_and_peek(tmp: Path) -> None:
        tmp.write_text(new[: len(new) // 2])
        seen.append(path.read_text())  # mid-write, the published file is untouched
        tmp.write_text(new)

    write_atomic(path, write_and_peek)
    assert seen == [old]
    assert path.read_text() == new
    assert [p.name for p in tmp_path.iterdir()] == ["parts.obj"]
