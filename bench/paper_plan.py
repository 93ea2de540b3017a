"""What `densepack bench paper` runs: the paper's configurations, their trials, and its own numbers.

A configuration is one column of one of the paper's tables (a sequence, an ablation or a
planner); a trial is one physics episode of it with one seed. The seed sets the staging poses,
the depth noise and the CMA-ES seeds (robot.episode.PhysicsEpisode, server.station.Station), so
trial i of every configuration uses seed i: the configurations are compared on paired trials,
and no two trials of one configuration share a seed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import subprocess
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

from core.catalog import Catalog
from core.config import DensepackConfig
from core.sequencing import sequence_order

REPO = Path(__file__).resolve().parents[1]
OBJECTS = REPO / "core" / "objects"
PRINTED = OBJECTS / "printed" / "catalog.yaml"
YCB = OBJECTS / "ycb" / "catalog.yaml"


@dataclass(frozen=True)
class Configuration:
    """One column of the paper's tables."""

    name: str  # short id, also the figure label: "Optimized", "A1", "HM_High", ...
    catalog: str  # "printed" or "ycb": which object set (the user's --catalog replaces "printed")
    sequence: str  # a key of SEQUENCES
    planner: str  # "cma", "hm-low", "hm-high"
    ablation: str  # "A0" .. "A3"


#: every configuration once; Optimized A0 serves Tables real, ablation and hm_compare
CONFIGURATIONS: tuple[Configuration, ...] = (
    Configuration("Optimized", "printed", "optimized", "cma", "A0"),
    Configuration("Random 1", "printed", "random1", "cma", "A0"),
    Configuration("Random 2", "printed", "random2", "cma", "A0"),
    Configuration("YCB", "ycb", "ycb", "cma", "A0"),
    Configuration("A1 prism", "printed", "optimized", "cma", "A1"),
    Configuration("A2 no push", "printed", "optimized", "cma", "A2"),
    Configuration("A3 no gripper", "printed", "optimized", "cma", "A3"),
    Configuration("HM_Low", "printed", "optimized", "hm-low", "A0"),
    Configuration("HM_High", "printed", "optimized", "hm-high", "A0"),
)
BY_NAME = {c.name: c for c in CONFIGURATIONS}
#: `--quick`: one trial each of the full system, the no-gripper ablation and the stronger baseline
QUICK = ("Optimized", "A3 no gripper", "HM_High")

#: the paper's tables as columns: (table title, configuration names)
TABLES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Table real: the printed-like set on three sequences", ("Optimized", "Random 1", "Random 2", "Overall")),
    ("Table ycb: the YCB-like set", ("YCB",)),
    ("Table ablation: paired ablations on Optimized", ("Optimized", "A1 prism", "A2 no push", "A3 no gripper")),
    ("Table hm_compare: ours against Wang & Hauser's heightmap minimisation", ("Optimized", "HM_Low", "HM_High")),
)
#: the pooled column of Table real
OVERALL = ("Optimized", "Random 1", "Random 2")


@dataclass(frozen=True)
class PaperFigure:
    """One reported number: mean and standard deviation over five trials, or a count of a total."""

    mean: float
    std: float | None = None  # None: a count (`mean` of `total`)
    total: int | None = None

    def text(self) -> str:
        if self.total is not None:
            return f"{self.mean:.0f}/{self.total}"
        return f"{self.mean:.2f} ± {self.std:.2f}"


def _f(mean: float, std: float) -> PaperFigure:
    return PaperFigure(mean, std)


def _n(count: int, total: int) -> PaperFigure:
    return PaperFigure(count, None, total)


#: the paper's own numbers (Tables real, ycb, ablation_results, hm_compare and the text beside
#: them), keyed by configuration and metric; a metric the paper does not report is absent
PAPER: dict[str, dict[str, PaperFigure]] = {
    "Optimized": {
        "utilization": _f(95.59, 6.06),
        "objects_packed": _f(6.60, 0.55),
        "end_to_end": _n(5, 5),
        "per_placement": _n(35, 35),
        "planner_seconds": _f(3.56, 0.20),
    },
    "Random 1": {
        "utilization": _f(81.37, 0.02),
        "objects_packed": _f(6.00, 0.00),
        "end_to_end": _n(4, 5),
        "per_placement": _n(34, 35),
        "planner_seconds": _f(3.32, 0.21),
    },
    "Random 2": {
        "utilization": _f(75.19, 5.66),
        "objects_packed": _f(5.40, 0.55),
        "end_to_end": _n(5, 5),
        "per_placement": _n(35, 35),
        "planner_seconds": _f(3.19, 0.11),
    },
    "Overall": {
        "utilization": _f(84.05, 9.89),
        "objects_packed": _f(6.00, 0.65),
        "end_to_end": _n(14, 15),
        "per_placement": _n(104, 105),
        "planner_seconds": _f(3.34, 0.22),
    },
    "YCB": {
        "utilization": _f(82.45, 10.36),
        "objects_packed": _f(6.60, 0.89),
        "end_to_end": _n(5, 5),
        "per_placement": _n(40, 40),
        "planner_seconds": _f(3.00, 0.46),
    },
    "A1 prism": {
        "utilization": _f(80.00, 9.50),
        "objects_packed": _f(5.20, 0.84),
        "end_to_end": _n(5, 5),
        "per_placement": _n(35, 35),
        "planner_seconds": _f(1.87, 0.12),
    },
    "A2 no push": {
        "utilization": _f(70.62, 12.43),
        "objects_packed": _f(5.20, 0.84),
        "end_to_end": _n(5, 5),
        "per_placement": _n(35, 35),
        "planner_seconds": _f(3.30, 0.28),
    },
    "A3 no gripper": {
        "utilization": _f(26.09, 21.23),
        "objects_packed": _f(1.40, 1.14),
        "end_to_end": _n(0, 5),
        "per_placement": _n(7, 35),
        "planner_seconds": _f(2.69, 0.39),
    },
    # the end-to-end and per-placement records of both HM settings are in the text beside Table
    # hm_compare: "All three configurations complete every trial end-to-end (5/5) with a clean
    # per-placement record (35/35)"
    "HM_Low": {
        "utilization": _f(77.66, 8.33),
        "objects_packed": _f(5.00, 0.71),
        "end_to_end": _n(5, 5),
        "per_placement": _n(35, 35),
        "planner_seconds": _f(0.42, 0.03),
    },
    "HM_High": {
        "utilization": _f(82.35, 6.06),
        "objects_packed": _f(5.40, 0.55),
        "end_to_end": _n(5, 5),
        "per_placement": _n(35, 35),
        "planner_seconds": _f(1.04, 0.03),
    },
}


@dataclass(frozen=True)
class Trial:
    """One physics episode: a configuration's order on a catalog, with one seed."""

    configuration: str  # Configuration.name
    catalog_path: str  # catalog.yaml, relative to the repository when inside it (see catalog_file)
    order: tuple[str, ...]  # catalog ids in packing order
    planner: str
    ablation: str
    seed: int
    config_digest: str  # sha1 of the DensepackConfig and the catalog file: what makes results comparable

    @property
    def key(self) -> str:
        """What a finished trial is remembered by: the same key is never run twice in one --out."""
        text = json.dumps(asdict(self), sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


def portable(path: str | Path) -> str:
    """A catalog path as trials record it: relative to the repository when inside it, so keys and
    stored records mean the same in every checkout."""
    p = Path(path).resolve()
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p)


def is_shipped(recorded: str) -> bool:
    """Whether a recorded catalog path is one of the paper's sets as shipped (the printed-like
    or the YCB-like catalog), not a user's `--catalog`."""
    return catalog_file(recorded).resolve() in (PRINTED.resolve(), YCB.resolve())


def catalog_file(recorded: str) -> Path:
    """Where a recorded catalog path points from this checkout."""
    p = Path(recorded)
    return p if p.is_absolute() else REPO / p


def config_digest(config: DensepackConfig, catalog_path: str | Path, meshes: Iterable[Path] = ()) -> str:
    """A digest of everything that changes an episode besides the trial's own fields: the config,
    the catalog file and the mesh files it names (a regenerated mesh is another set)."""
    h = hashlib.sha1(config.model_dump_json().encode())
    h.update(Path(catalog_path).read_bytes())
    for mesh in sorted(set(meshes)):
        h.update(Path(mesh).read_bytes())
    return h.hexdigest()[:16]


@functools.cache
def code_version() -> str:
    """The code a trial ran: this checkout's commit, "+changes" when tracked files differ from it,
    or the installed package's version outside a git checkout. The config digest does not see a
    code change, so each record keeps this and the report names it."""
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "diff", "--quiet", "HEAD"], capture_output=True).returncode != 0
        return head + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        from importlib.metadata import PackageNotFoundError, version

        try:
            return f"densepack {version('densepack')}"
        except PackageNotFoundError:
            return "unknown"


def plan_trials(
    config: DensepackConfig,
    catalogs: dict[str, Catalog],
    *,
    names: tuple[str, ...],
    trials: int,
) -> list[Trial]:
    """The trials of the named configurations, seed by seed (a run cut short still has as many
    trials of every configuration); `catalogs` maps "printed"/"ycb" to a loaded catalog, and a
    configuration whose set is missing from it is left out."""
    columns = []
    for name in names:
        c = BY_NAME[name]
        catalog = catalogs.get(c.catalog)
        if catalog is None:
            continue
        order = sequence_order(catalog, c.sequence)
        meshes = [o.mesh_path for o in catalog.objects.values()]
        columns.append((c, portable(catalog.path), order, config_digest(config, catalog.path, meshes)))
    return [
        Trial(c.name, path, order, c.planner, c.ablation, seed, digest)
        for seed in range(trials)
        for c, path, order, digest in columns
    ]
