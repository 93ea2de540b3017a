"""`densepack bench sim`: packing episodes in physics (the pybullet station), A0 against A2.

Prints one line per (ablation, seed) and a summary checked against the physics-station bars:
end-to-end success on at least 4 of 5 A0 seeds (as the paper counts it: no aborted insertion,
dropped grasp or toppled neighbour; the share with every object also resting as planned, "upright",
is printed beside it), mean A0 utilisation >= 90 %, A2 below A0, and
simulation at least 3x faster than real time. Seconds are wall seconds on this machine, split
per placement into planning (perception + planner) and execution (physics + skills).
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from core.catalog import Catalog
from core.config import DensepackConfig
from core.sequencing import sequence_order
from robot.sim.cache import write_atomic
from server.headless import run_physics_episode

HEADER = (
    f"{'ablation':<8} {'seed':>4} {'util %':>7} {'packed':>6} {'e2e':>5} {'fell':>4} {'plan s':>7} {'exec s':>7} "
    f"{'sim s':>6} {'x real':>6}  failures"
)


def run_sim_bench(
    catalog: Catalog,
    config: DensepackConfig,
    *,
    sequence: str = "optimized",
    ablations: tuple[str, ...] = ("A0", "A2"),
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4),
    json_path: str | Path | None = None,
    log: Callable[[str], object] = print,
) -> dict[str, Any]:
    runs: list[dict[str, Any]] = []
    order = list(sequence_order(catalog, sequence))  # the paper's on its shipped set, a user's set whole
    for ablation in ablations:
        for seed in seeds:
            t0 = time.perf_counter()
            result = run_physics_episode(catalog, order, config, ablation=ablation, seed=seed)  # type: ignore[arg-type]
            s = result.summary
            planning = [p.planner_seconds + p.scene_seconds for p in result.placements]
            run = {
                "sequence": sequence,
                "ablation": ablation,
                "seed": seed,
                "utilization": s["utilization"],
                "objects_packed": s["objects_packed"],
                "objects_total": s["objects_total"],
                "end_to_end_success": s["end_to_end_success"],
                "end_to_end_upright": s["end_to_end_upright"],
                "fell_over": s["fell_over"],
                "failures": s["failures"],
                "station_fault": s["station_fault"],
                "planning_seconds": planning,
                "execution_seconds": s["execution_seconds"],
                "sim_seconds": s["sim_seconds_total"],
                "real_time_factor": s["real_time_factor"],
                "wall_seconds": time.perf_counter() - t0,
                "placements": result.to_json()["placements"],
            }
            runs.append(run)
            log(format_run(run))
            if json_path:  # after every episode: a fault or Ctrl-C later loses none of those done
                _write(json_path, runs, summarise_runs(runs), complete=False)
    summary = summarise_runs(runs)
    for line in summary_lines(summary):
        log(line)
    if json_path:
        _write(json_path, runs, summary, complete=True)
        log(f"json: {json_path}")
    return {"summary": summary, "runs": runs}


def _write(json_path: str | Path, runs: list[dict[str, Any]], summary: dict[str, Any], *, complete: bool) -> None:
    """The runs so far and their summary; `complete` false while episodes are still to come."""
    doc = {"complete": complete, "summary": summary, "runs": runs}
    # whole or not at all, should the process die while writing
    write_atomic(Path(json_path), lambda tmp: tmp.write_text(json.dumps(doc, indent=2)))


def _median(values: list[float]) -> float:
    """NaN for none: a station fault at the first object leaves a run without placements."""
    return statistics.median(values) if values else float("nan")


def format_run(r: dict[str, Any]) -> str:
    failures = [f"{k} {v}" for k, v in r["failures"].items()]
    if r.get("station_fault"):
        failures.append(f"station fault: {r['station_fault']}")
    return (
        f"{r['ablation']:<8} {r['seed']:>4} {100 * r['utilization']:>7.1f} "
        f"{r['objects_packed']:>3}/{r['objects_total']:<2} {'yes' if r['end_to_end_success'] else 'no':>5} "
        f"{r['fell_over']:>4} "
        f"{_median(r['planning_seconds']):>7.2f} {_median(r['execution_seconds']):>7.2f} "
        f"{r['sim_seconds']:>6.0f} {r['real_time_factor']:>6.1f}  {', '.join(failures) or '-'}"
    )


def summarise_runs(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for ablation in dict.fromkeys(r["ablation"] for r in runs):
        rs = [r for r in runs if r["ablation"] == ablation]
        planning = [t for r in rs for t in r["planning_seconds"]]
        execution = [t for r in rs for t in r["execution_seconds"]]
        out[ablation] = {
            "seeds": [r["seed"] for r in rs],
            "utilization_mean": statistics.mean(r["utilization"] for r in rs),
            "utilization_runs": [r["utilization"] for r in rs],
            "end_to_end": sum(r["end_to_end_success"] for r in rs),
            "end_to_end_upright": sum(r["end_to_end_upright"] for r in rs),
            "fell_over": sum(r["fell_over"] for r in rs),
            "planning_seconds_median": _median(planning),
            "execution_seconds_median": _median(execution),
            "real_time_factor": sum(r["sim_seconds"] for r in rs)
            / max(sum(sum(r["execution_seconds"]) for r in rs), 1e-9),
        }
    return out


def summary_lines(summary: dict[str, Any]) -> list[str]:
    lines = [""]
    for ablation, s in summary.items():
        lines.append(
            f"{ablation}: mean utilization {100 * s['utilization_mean']:.1f} %, end-to-end {s['end_to_end']}/"
            f"{len(s['seeds'])} (upright {s['end_to_end_upright']}/{len(s['seeds'])}, {s['fell_over']} fell over), "
            f"per placement: planning {s['planning_seconds_median']:.2f} s, execution "
            f"{s['execution_seconds_median']:.2f} s (medians), simulation {s['real_time_factor']:.1f}x real time"
        )
    a0 = summary.get("A0")
    if a0:
        # the bar is 4 of 5 seeds: the same fraction of however many seeds ran
        share = a0["end_to_end"] / len(a0["seeds"])
        lines.append(f"bar A0 end-to-end >= 4 of 5 seeds (80 %): {'met' if share >= 0.8 else 'MISSED'} ({share:.0%})")
        lines.append(f"bar A0 mean utilization >= 90 %: {'met' if a0['utilization_mean'] >= 0.9 else 'MISSED'}")
        rtf = min(s["real_time_factor"] for s in summary.values())
        lines.append(f"bar simulation >= 3x real time: {'met' if rtf >= 3 else 'MISSED'} ({rtf:.1f}x)")
    if a0 and "A2" in summary:
        below = summary["A2"]["utilization_mean"] < a0["utilization_mean"]
        lines.append(f"bar A2 utilization below A0: {'met' if below else 'MISSED'}")
    return lines
