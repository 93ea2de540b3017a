"""`densepack bench planner`: the three planners and ablations A1-A3 on the paper's sequences.

Runs kinematic episodes in one process and prints utilisation, objects packed, median and max
planner seconds per object, and the process's peak memory, then checks the planner's bars
(`bar_lines`) on what ran.
"""

from __future__ import annotations

import json
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from core.catalog import Catalog
from core.config import DensepackConfig
from core.episode import BodyCache, run_episode
from core.sequencing import sequence_order
from robot.sim.cache import write_atomic

CONFIGS: tuple[tuple[str, str, str], ...] = (
    # label, planner, ablation
    ("CMA (A0)", "cma", "A0"),
    ("HM_Low", "hm-low", "A0"),
    ("HM_High", "hm-high", "A0"),
    ("A1 prism", "cma", "A1"),
    ("A2 no push", "cma", "A2"),
    ("A3 no gripper", "cma", "A3"),
)
#: the planner's bars: CMA-ES median seconds per object, CMA / HM_High seconds, peak memory (MB),
#: and how far CMA's utilisation must lie above HM_High's on Optimized (fraction)
BAR_SECONDS = 1.0
BAR_RATIO = 1.5
BAR_PEAK_MB = 1500.0
BAR_MARGIN = 0.05

#: CMA with the other z grounding rule than the config's, for comparison
OTHER_Z = ("CMA other z*", "cma", "A0")
#: CMA with the other restart start than the config's (scan or the paper's random means)
OTHER_START = ("CMA other start", "cma", "A0")
#: CMA-ES as the paper runs it: random means at sigma0, no early stops beyond patience, no
#: infeasible retries, no lookahead (the defaults start from a grid scan, stop a converged restart
#: early and choose among the best poses by what they leave for the coming objects)
PAPER_CMA = ("CMA paper", "cma", "A0")


def row_config(label: str, config: DensepackConfig) -> tuple[DensepackConfig, str]:
    """The config a row runs under and the row's label."""
    if label == OTHER_Z[0]:
        rule = "per_cell" if config.heightmap.grounding == "paper" else "paper"
        return config.model_copy(
            update={"heightmap": config.heightmap.model_copy(update={"grounding": rule})}
        ), f"CMA {rule} z*"
    if label == PAPER_CMA[0]:
        exact = {"start": "random", "tol_fun": 0.0, "improvement_tol": 0.0, "infeasible_retries": 0}
        greedy = config.lookahead.model_copy(update={"objects": 0})
        return config.model_copy(update={"cma": config.cma.model_copy(update=exact), "lookahead": greedy}), label
    if label == OTHER_START[0]:
        start = "random" if config.cma.start == "scan" else "scan"
        return config.model_copy(update={"cma": config.cma.model_copy(update={"start": start})}), f"CMA {start} start"
    return config, label


def peak_memory_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_planner_bench(
    catalog: Catalog,
    config: DensepackConfig,
    sequences: tuple[str, ...] = ("optimized", "random1", "random2"),
    configs: tuple[tuple[str, str, str], ...] = CONFIGS,
    seeds: tuple[int, ...] = (0,),
    json_path: str | Path | None = None,
    log: Callable[[str], object] = print,
) -> list[dict[str, Any]]:
    """One row per (sequence, configuration): means over seeds, seconds over all placements."""
    rows = []
    bodies = BodyCache(config)  # the rows' configs differ only in search and z rule, not in bodies
    for seq in sequences:
        for label, planner, ablation in configs:
            cfg, name = row_config(label, config)
            t0 = time.perf_counter()
            runs = [
                run_episode(
                    catalog,
                    list(sequence_order(catalog, seq)),
                    cfg,
                    planner=planner,
                    ablation=ablation,
                    seed=s,
                    bodies=bodies,
                )
                for s in seeds
            ]
            secs = [t for r in runs for t in r.summary["planner_seconds"]]
            failures: dict[str, int] = {}
            for r in runs:
                for k, v in r.summary["failures"].items():
                    failures[k] = failures.get(k, 0) + v
            utils = [r.summary["utilization"] for r in runs]
            row = {
                "sequence": seq,
                "config": name,
                "grounding": cfg.heightmap.grounding,
                "planner": planner,
                "ablation": ablation,
                "seeds": list(seeds),
                "utilization": statistics.mean(utils),
                "utilization_runs": utils,
                "objects_packed": statistics.mean(r.summary["objects_packed"] for r in runs),
                "objects_total": runs[0].summary["objects_total"],
                "planner_s_median": statistics.median(secs),
                "planner_s_mean": statistics.mean(secs),  # the paper's figure: retries make a long tail
                "planner_s_max": max(secs),
                "failures": failures,
                "gripper_collisions": sum(r.summary["gripper_collisions"] for r in runs),
                "placements": sum(len(r.placements) for r in runs),
                "episode_s": (time.perf_counter() - t0) / len(seeds),
                "peak_mb": peak_memory_mb(),
            }
            rows.append(row)
            log(format_row(row))
            if json_path:  # after every configuration: an interruption loses none of those done
                write_atomic(Path(json_path), lambda tmp: tmp.write_text(json.dumps(rows, indent=2)))
    log(summary_lines(rows))
    return rows


HEADER = (
    f"{'sequence':<10} {'config':<14} {'util %':>7} {'packed':>7} {'s/obj med':>10} {'s/obj mean':>10} "
    f"{'s/obj max':>10} {'peak MB':>8}  notes"
)


def format_row(r: dict[str, Any]) -> str:
    notes = ", ".join(f"{k}: {v}" for k, v in r["failures"].items())
    if r["ablation"] == "A3":
        notes = (notes + "; " if notes else "") + (
            f"gripper collides in {r['gripper_collisions']}/{r['placements']} placements"
        )
    return (
        f"{r['sequence']:<10} {r['config']:<14} {100 * r['utilization']:>7.1f} "
        f"{r['objects_packed']:>4.1f}/{r['objects_total']:<2} {r['planner_s_median']:>10.3f} "
        f"{r.get('planner_s_mean', float('nan')):>10.3f} {r['planner_s_max']:>10.3f} {r['peak_mb']:>8.0f}  {notes}"
    )


def summary_lines(rows: list[dict[str, Any]]) -> str:
    by = {(r["sequence"], r["config"]): r for r in rows}
    out = ["", "summary"]
    c, h, lo_s = (_median_seconds(rows, name) for name in ("CMA (A0)", "HM_High", "HM_Low"))
    if c is not None and h is not None:
        low = f"HM_Low {lo_s:.3f}; " if lo_s is not None else ""
        out.append(f"CMA median s/obj {c:.3f}; HM_High {h:.3f}; {low}CMA / HM_High = {c / h:.2f}")
    cm, hm = _mean_seconds(rows, "CMA (A0)"), _mean_seconds(rows, "HM_High")
    if cm is not None and hm is not None:
        out.append(f"CMA mean s/obj {cm:.3f}; HM_High {hm:.3f}; CMA / HM_High on means = {cm / hm:.2f}")
    for seq in dict.fromkeys(r["sequence"] for r in rows):
        a, hi, lo = by.get((seq, "CMA (A0)")), by.get((seq, "HM_High")), by.get((seq, "HM_Low"))
        if a and hi:
            low = f", HM_Low {100 * lo['utilization']:.1f}" if lo else ""
            out.append(
                f"{seq}: CMA {100 * a['utilization']:.1f} vs HM_High {100 * hi['utilization']:.1f} "
                f"({100 * (a['utilization'] - hi['utilization']):+.1f} pts){low}"
            )
    paper = _median_seconds(rows, PAPER_CMA[0])
    if paper is not None:
        mean = _mean_seconds(rows, PAPER_CMA[0])
        out.append(
            f"CMA with the paper's settings (random starts, patience only, no retries): median s/obj {paper:.3f}, "
            f"mean {mean:.3f}; the bars are judged on the default CMA (A0)"
        )
    peak = peak_memory_mb()
    out.append(f"peak memory {peak:.0f} MB")
    out.extend(bar_lines(rows, peak))
    return "\n".join(out)


def _median_seconds(rows: list[dict[str, Any]], config: str) -> float | None:
    """Median over a configuration's rows of their median planner seconds; None where it did not run."""
    seconds = [r["planner_s_median"] for r in rows if r["config"] == config]
    return statistics.median(seconds) if seconds else None


def _mean_seconds(rows: list[dict[str, Any]], config: str) -> float | None:
    """Mean planner seconds per object over a configuration's rows (each row's mean weighted by its
    placements); None where it did not run or its rows predate the mean."""
    mine = [r for r in rows if r["config"] == config and "planner_s_mean" in r]
    if not mine:
        return None
    return sum(r["planner_s_mean"] * r["placements"] for r in mine) / sum(r["placements"] for r in mine)


def _verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def bar_lines(rows: list[dict[str, Any]], peak_mb: float) -> list[str]:
    """The planner's bars, each checked where the rows it needs ran (means over their seeds; the
    utilisation bars hang on a placement, so judge them over many seeds)."""
    by = {(r["sequence"], r["config"]): r for r in rows}
    c, h_s = _median_seconds(rows, "CMA (A0)"), _median_seconds(rows, "HM_High")
    out = []
    if c is not None:
        out.append(f"bar CMA-ES median <= {BAR_SECONDS:.1f} s/object: {_verdict(c <= BAR_SECONDS)} ({c:.2f} s)")
        if h_s is not None:
            ratio = c / h_s
            cm, hm = _mean_seconds(rows, "CMA (A0)"), _mean_seconds(rows, "HM_High")
            means = f"; {cm / hm:.1f} on means" if cm is not None and hm is not None else ""
            out.append(
                f"bar CMA / HM_High <= {BAR_RATIO}: {_verdict(ratio <= BAR_RATIO)} ({ratio:.1f} on medians{means})"
            )
    out.append(f"bar peak memory <= {BAR_PEAK_MB:.0f} MB: {_verdict(peak_mb <= BAR_PEAK_MB)} ({peak_mb:.0f} MB)")
    for seq in dict.fromkeys(r["sequence"] for r in rows):
        a, h, lo = by.get((seq, "CMA (A0)")), by.get((seq, "HM_High")), by.get((seq, "HM_Low"))
        margin = BAR_MARGIN if seq == "optimized" else 0.0
        if a and h:
            gap = a["utilization"] - h["utilization"]
            need = f" + {100 * margin:.0f}" if margin else ""
            out.append(f"bar {seq}: CMA >= HM_High{need}: {_verdict(gap >= margin - 1e-9)} ({100 * gap:+.1f} pts)")
        if seq == "optimized" and h and lo:
            out.append(
                f"bar optimized: HM_High >= HM_Low: {_verdict(h['utilization'] >= lo['utilization'] - 1e-9)} "
                f"({100 * (h['utilization'] - lo['utilization']):+.1f} pts)"
            )
    return out
