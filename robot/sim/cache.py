"""The simulator's on-disk cache (collision parts, visuals, URDF, marker), safe for parallel workers.

Trial workers share one cache folder; each file is written under a private name and renamed into
place, so a reader never sees another process's half-written file."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable
from pathlib import Path

from core.config import DensepackConfig


def cache_root(config: DensepackConfig) -> Path:
    if config.sim.cache_dir:
        return Path(config.sim.cache_dir)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "densepack"


def write_atomic(path: Path, write: Callable[[Path], object]) -> Path:
    """Call `write(tmp)` for a private file beside `path` (same suffix), then rename it onto `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
