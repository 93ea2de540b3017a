"""The paper's tables and bars from stored trials: mean ± std per configuration, beside the paper's numbers."""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from bench.paper_plan import OVERALL, PAPER, TABLES, PaperFigure


@dataclass(frozen=True)
class MeanStd:
    mean: float
    std: float  # sample standard deviation over trials (0 for one trial)

    @staticmethod
    def of(values: Sequence[float]) -> MeanStd:
        vals = list(values)
        if not vals:
            return MeanStd(float("nan"), float("nan"))
        return MeanStd(statistics.mean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0)

    def text(self, digits: int = 2) -> str:
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}"


@dataclass
class ConfigStats:
    """One configuration over its trials: the paper's metrics."""

    name: str
    seeds: list[int]
    utilization: MeanStd  # percent of the set's volume
    fill_density: MeanStd  # percent of planform x vase height
    objects_packed: MeanStd
    objects_total: int
    end_to_end: int  # trials with every object placed and no failure (the paper's definition)
    end_to_end_upright: int  # those in which every object also came to rest as planned
    fell_over: int  # placements that came to rest off their planned orientation (not failures)
    placements_ok: int
    placements_total: int
    failures: dict[str, int]  # category -> placements
    ended_outside_later: int  # objects placed with no failure that the in/out rule counts out at the end
    planner_seconds: MeanStd  # over trials, of each trial's mean planner wall seconds per object
    planner_seconds_max: float
    episode_seconds: float  # mean wall seconds of one trial (perception, planning, physics)
    collided_trials: int  # trials with an approach collision (the carried gripper hit something)
    failed_or_collided: int  # trials not end to end, or with an approach collision
    station_faults: int = 0  # trials a station fault ended early (fewer placements attempted)
    utilization_runs: list[float] = field(default_factory=list)  # percent, by seed
    packed_runs: list[int] = field(default_factory=list)

    @property
    def trials(self) -> int:
        return len(self.seeds)


def config_stats(name: str, records: list[dict[str, Any]]) -> ConfigStats:
    """Pool `records` (bench.paper_run.run_trial records) into the paper's metrics."""
    records = sorted(records, key=lambda r: r["seed"])
    sums = [r["summary"] for r in records]
    placements = [p for r in records for p in r["placements"]]
    failures: dict[str, int] = {}
    for p in placements:
        if p["failure"]:
            failures[p["failure"]] = failures.get(p["failure"], 0) + 1
    collided = [any(p["failure"] == "approach collision" for p in r["placements"]) for r in records]
    later = 0
    for r in records:
        failed = [p["failure"] for p in r["placements"]]  # placement k is the k-th record
        later += sum(e["k"] < len(failed) and failed[e["k"]] is None for e in r["summary"].get("ended_outside", []))
    per_trial_planner = [statistics.mean(s["planner_seconds"]) for s in sums if s["planner_seconds"]]
    return ConfigStats(
        name=name,
        seeds=[r["seed"] for r in records],
        utilization=MeanStd.of([100 * s["utilization"] for s in sums]),
        fill_density=MeanStd.of([100 * s["fill_density"] for s in sums]),
        objects_packed=MeanStd.of([s["objects_packed"] for s in sums]),
        objects_total=max((s["objects_total"] for s in sums), default=0),
        end_to_end=sum(bool(s["end_to_end_success"]) for s in sums),
        # records from before fell_over was kept apart (a6d3936-54a3f4a) count a fall as a failure
        end_to_end_upright=sum(bool(s.get("end_to_end_upright", s["end_to_end_success"])) for s in sums),
        fell_over=sum(bool(p.get("fell_over")) for p in placements),
        placements_ok=sum(p["failure"] is None for p in placements),
        placements_total=len(placements),
        failures=dict(sorted(failures.items(), key=lambda kv: -kv[1])),
        ended_outside_later=later,
        planner_seconds=MeanStd.of(per_trial_planner),
        planner_seconds_max=max((t for s in sums for t in s["planner_seconds"]), default=0.0),
        episode_seconds=statistics.mean(r["wall_seconds"] for r in records) if records else 0.0,
        collided_trials=sum(collided),
        failed_or_collided=sum(c or not s["end_to_end_success"] for c, s in zip(collided, sums, strict=True)),
        station_faults=sum(bool(s.get("station_fault")) for s in sums),
        utilization_runs=[100 * s["utilization"] for s in sums],
        packed_runs=[s["objects_packed"] for s in sums],
    )


def all_stats(records: list[dict[str, Any]]) -> dict[str, ConfigStats]:
    """Per configuration, in the order first seen, plus "Overall" (Optimized, Random 1, Random 2 pooled)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by.setdefault(r["configuration"], []).append(r)
    out = {name: config_stats(name, rs) for name, rs in by.items()}
    pooled = [r for name in OVERALL for r in by.get(name, [])]
    if all(name in by for name in OVERALL):
        out["Overall"] = config_stats("Overall", pooled)
    return out


# --- tables ------------------------------------------------------------------------------------
ROWS: tuple[tuple[str, str], ...] = (
    ("Space utilisation (%)", "utilization"),
    ("Fill density (%)", "fill_density"),
    ("Objects packed", "objects_packed"),
    ("End-to-end success", "end_to_end"),
    ("End to end, all upright", "end_to_end_upright"),
    ("Per-placement success", "per_placement"),
    ("Failures (placements)", "failures"),
    ("Planner wall time (s/obj)", "planner_seconds"),
    ("Planner max (s/obj)", "planner_seconds_max"),
    ("Episode wall time (s)", "episode_seconds"),
    ("Trials (seeds)", "seeds"),
)


def cell(s: ConfigStats, metric: str) -> str:
    """Our figure for one metric of one configuration, as the table shows it."""
    if metric == "utilization":
        return s.utilization.text()
    if metric == "fill_density":
        return s.fill_density.text()
    if metric == "objects_packed":
        return f"{s.objects_packed.text()} of {s.objects_total}"
    if metric == "end_to_end":
        return f"{s.end_to_end}/{s.trials}"
    if metric == "end_to_end_upright":
        return f"{s.end_to_end_upright}/{s.trials}" + (f" ({s.fell_over} fell over)" if s.fell_over else "")
    if metric == "per_placement":
        return f"{s.placements_ok}/{s.placements_total}"
    if metric == "failures":
        parts = [f"{k} {v}" for k, v in s.failures.items()]
        if s.ended_outside_later:  # no placement failed, yet it is why "packed" falls short
            parts.append(f"ended outside after a clean placement {s.ended_outside_later}")
        if s.station_faults:  # no placement failed: the trial stopped, its later objects unattempted
            parts.append(f"trials ended by a station fault {s.station_faults}")
        return ", ".join(parts) or "none"
    if metric == "planner_seconds":
        return s.planner_seconds.text()
    if metric == "planner_seconds_max":
        return f"{s.planner_seconds_max:.2f}"
    if metric == "episode_seconds":
        return f"{s.episode_seconds:.0f}"
    if metric == "seeds":
        return f"{s.trials} ({', '.join(map(str, s.seeds))})"
    raise KeyError(metric)


def paper_cell(name: str, metric: str) -> str | None:
    figure: PaperFigure | None = PAPER.get(name, {}).get(metric)
    return figure.text() if figure else None


def markdown_table(title: str, names: Sequence[str], stats: dict[str, ConfigStats], *, paper: bool = True) -> str:
    """One of the paper's tables: a column per configuration, ours first and the paper's in brackets
    (`paper`: False for trials on a user's catalog, which the paper's numbers are not of)."""
    present = [n for n in names if n in stats]
    if not present:
        return f"### {title}\n\nnot run\n"
    lines = [f"### {title}", "", "| Metric | " + " | ".join(present) + " |", "|---" * (len(present) + 1) + "|"]
    for label, metric in ROWS:
        cells = []
        for n in present:
            ours, theirs = cell(stats[n], metric), paper_cell(n, metric) if paper else None
            cells.append(f"{ours} (paper {theirs})" if theirs else ours)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown_tables(stats: dict[str, ConfigStats], *, paper: bool = True) -> str:
    return "\n".join(markdown_table(title, names, stats, paper=paper) for title, names in TABLES)


# --- bars --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bar:
    claim: str
    met: bool | None  # None: a configuration it needs was not run
    numbers: str

    def line(self) -> str:
        verdict = "not run" if self.met is None else ("met" if self.met else "MISSED")
        return f"bar {self.claim}: {verdict}" + (f" ({self.numbers})" if self.numbers else "")


def _u(stats: dict[str, ConfigStats], name: str) -> float:
    return stats[name].utilization.mean


def bar_checks(stats: dict[str, ConfigStats]) -> list[Bar]:
    """The paper's findings, checked on our trials (mean utilisation unless said otherwise)."""
    bars = []

    def need(*names: str) -> bool:
        return all(n in stats for n in names)

    for other in ("A1 prism", "A2 no push"):
        claim = f"A0 > {other.split()[0]} on utilisation"
        if need("Optimized", other):
            a0, a = _u(stats, "Optimized"), _u(stats, other)
            bars.append(Bar(claim, a0 > a, f"A0 {a0:.1f} % vs {other} {a:.1f} %"))
        else:
            bars.append(Bar(claim, None, ""))
    claim = "A3 fails end to end or collides on most trials"
    if need("A3 no gripper"):
        s = stats["A3 no gripper"]
        bars.append(
            Bar(
                claim,
                2 * s.failed_or_collided > s.trials,
                f"{s.failed_or_collided}/{s.trials} trials fail or collide: {s.trials - s.end_to_end} not end to end, "
                f"approach collisions in {s.collided_trials}; utilisation {s.utilization.mean:.1f} %",
            )
        )
    else:
        bars.append(Bar(claim, None, ""))
    claim = "A0 > HM_High >= HM_Low on utilisation"
    if need("Optimized", "HM_High", "HM_Low"):
        a0, hi, lo = _u(stats, "Optimized"), _u(stats, "HM_High"), _u(stats, "HM_Low")
        bars.append(Bar(claim, a0 > hi >= lo, f"A0 {a0:.1f} %, HM_High {hi:.1f} %, HM_Low {lo:.1f} %"))
    else:
        bars.append(Bar(claim, None, ""))
    claim = "Optimized > Random 1 and Random 2 on utilisation"
    if need("Optimized", "Random 1", "Random 2"):
        o, r1, r2 = _u(stats, "Optimized"), _u(stats, "Random 1"), _u(stats, "Random 2")
        bars.append(Bar(claim, o > r1 and o > r2, f"Optimized {o:.1f} %, Random 1 {r1:.1f} %, Random 2 {r2:.1f} %"))
    else:
        bars.append(Bar(claim, None, ""))
    return bars
