"""`densepack bench paper`: the paper's experiments in physics, with perception in the loop.

Plans the trials (bench.paper_plan), runs those not yet finished under `--out` (bench.paper_run),
then rebuilds the report from the stored JSON lines alone (bench.paper_report, bench.paper_figures):
REPORT.md with the paper's tables and the bar verdicts, report.json, config_bars.png and
packings.png.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from bench.paper_figures import config_bars, packings_grid
from bench.paper_plan import CONFIGURATIONS, QUICK, Trial, catalog_file, code_version, is_shipped, plan_trials
from bench.paper_report import all_stats, bar_checks, markdown_tables
from bench.paper_run import RunReport, run_trials
from bench.paper_store import TrialStore
from core.catalog import Catalog, load_catalog
from core.config import DensepackConfig

#: wall-time bars of the issue: the full run and --quick, on the 2-core machine
FULL_RUN_BAR_S = 3600.0
QUICK_BAR_S = 300.0
#: the full run the 60 min bar was set for: 5 trials of each configuration on the shipped sets
#: (fewer trials or another set would meet it cheaply; more that meet it meet it, more that miss
#: it say nothing)
FULL_RUN_TRIALS = 5 * len(CONFIGURATIONS)


def paper_trials(
    config: DensepackConfig, catalogs: dict[str, Catalog], *, trials: int = 5, quick: bool = False
) -> list[Trial]:
    """The trials of a full run (every configuration, `trials` seeds) or of --quick (one seed of
    Optimized A0, A3 and HM_High)."""
    if quick:
        return plan_trials(config, catalogs, names=QUICK, trials=1)
    return plan_trials(config, catalogs, names=tuple(c.name for c in CONFIGURATIONS), trials=trials)


def run_paper(
    trials: list[Trial],
    config: DensepackConfig,
    out: str | Path,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    command: str = "",
    quick: bool = False,
    code: str | None = None,
    log: Callable[[str], object] = print,
) -> RunReport:
    """Run what is missing under `out`, record the invocation, and print its wall-time verdict.
    `code`: the code each record names (see run_trials)."""
    started = time.time()
    report = run_trials(trials, config, out, workers=workers, ray_address=ray_address, code=code, log=log)
    TrialStore(out).append_invocation(
        {
            "command": command,
            "started": started,
            "quick": quick,
            "workers": workers,
            "ray": ray_address,
            **asdict(report),
        }
    )
    for line in report.failed:
        log(f"crashed (will run again next time): {line}")
    log(timing_line(report, quick, full_run=is_full_run(trials)))
    return report


def is_full_run(trials: list[Trial]) -> bool:
    """Whether `trials` are at least the run the full-run bar was set for: FULL_RUN_TRIALS or
    more, every configuration on the shipped sets."""
    names = {c.name for c in CONFIGURATIONS}
    return (
        len(trials) >= FULL_RUN_TRIALS
        and {t.configuration for t in trials} == names
        and all(is_shipped(t.catalog_path) for t in trials)
    )


def timing_line(report: RunReport, quick: bool, *, full_run: bool = False) -> str:
    """The wall-time bar, judged only on an invocation that ran every trial itself, and (the full
    run's) only on the trials it was set for (`full_run`, see is_full_run)."""
    limit, what = (QUICK_BAR_S, "--quick") if quick else (FULL_RUN_BAR_S, "full run")
    if not quick and not full_run:
        return (
            f"wall time {report.wall_seconds:.0f} s for {report.ran} trials: the full-run bar (<= "
            f"{limit / 60:.0f} min) is set for {FULL_RUN_TRIALS} trials, 5 of each configuration on the "
            "shipped sets: not judged"
        )
    if report.skipped or report.failed or not report.ran:
        return (
            f"wall time {report.wall_seconds:.0f} s for {report.ran} trials ({report.skipped} skipped, "
            f"{len(report.failed)} crashed): not a measure of the {what} bar"
        )
    verdict = "met" if report.wall_seconds <= limit else "MISSED"
    if not quick and verdict == "MISSED" and report.ran > FULL_RUN_TRIALS:
        return (
            f"wall time {report.wall_seconds:.0f} s for {report.ran} trials, over {limit / 60:.0f} min but more than "
            f"the {FULL_RUN_TRIALS} the full-run bar is set for: not judged"
        )
    return f"bar {what} in <= {limit / 60:.0f} min: {verdict} ({report.wall_seconds:.0f} s for {report.ran} trials)"


def made_by(invocations: list[dict[str, Any]]) -> list[str]:
    """Where the stored trials came from: the one invocation that ran them all, or, for a run
    resumed or extended (`--trials 10` over a finished 5), every invocation that ran some."""
    ran = [i for i in invocations if i["ran"]]
    if not ran:
        return []

    def took(i: dict[str, Any]) -> str:
        on = i["ray"] or f"{i['workers']} worker(s)"
        return f"{i['ran']} trials in {i['wall_seconds']:.0f} s wall ({i['wall_seconds'] / 60:.1f} min) on {on}"

    if len(ran) == 1 and not ran[0]["skipped"] and not ran[0]["failed"]:
        return [f"Made by `{ran[0]['command']}`: {took(ran[0])}."]
    lines = [f"Made by {len(ran)} invocations, oldest first, each running the trials not yet stored:", ""]
    for i in ran:
        stored = f", {i['skipped']} already stored" if i["skipped"] else ""
        crashed = f", {len(i['failed'])} crashed" if i["failed"] else ""
        lines.append(f"- `{i['command']}`: {took(i)}{stored}{crashed}")
    return lines


def _invocations_of(invocations: list[dict[str, Any]], records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The invocations that were running when one of `records` finished (a report of one run's
    trials credits that run, not every command ever logged in the folder)."""
    done = [r["finished_at"] for r in records if "finished_at" in r]
    return [
        i
        for i in invocations
        if "started" not in i or any(i["started"] <= t <= i["started"] + i["wall_seconds"] + 1.0 for t in done)
    ]


def code_lines(records: list[dict[str, Any]], current: str) -> list[str]:
    """Which code made the reported trials, and a warning when it is not this checkout's."""
    codes = Counter(r.get("code", "unrecorded") for r in records)
    made = ", ".join(f"{code} ({n} trial{'s' * (n != 1)})" for code, n in codes.most_common())
    lines = ["", f"Code: {made}."]
    if set(codes) != {current}:
        lines.append(
            f"**Not this checkout's code ({current})**: a resume skips stored trials whatever code made them; "
            "rerun into a fresh --out to report the current code."
        )
    return lines


class ReportError(ValueError):
    """Stored trials that must not make one report (none, or a configuration's trials of
    different configs or catalogs)."""


def build_report(
    out: str | Path,
    config: DensepackConfig,
    *,
    keys: set[str] | None = None,
    log: Callable[[str], object] = print,
) -> dict[str, Any]:
    """REPORT.md, report.json and the two PNGs under `out`, from its JSON lines only.

    `keys`: the trials of the run just made; stored trials of another config or catalog (an
    older run in the same folder) are left out, not pooled with them. Without `keys` (a report
    of whatever is stored), a configuration whose trials come from different configs or
    catalogs is refused."""
    out = Path(out)
    store = TrialStore(out)
    records = store.load()
    if keys is not None:
        other = [r for r in records if r["key"] not in keys]
        records = [r for r in records if r["key"] in keys]
        if other:
            log(
                f"{len(other)} stored trial(s) under {out} are not this run's (another config, catalog or "
                "configuration): left out of the report"
            )
    else:
        if not records:  # an empty report looked like a finished one
            raise ReportError(f"no trials under {out} (its trials.jsonl is missing or empty): nothing to report")
        digests: dict[str, Counter[str]] = {}
        for r in records:
            digests.setdefault(r["configuration"], Counter())[r["config_digest"]] += 1
        mixed = {name: d for name, d in digests.items() if len(d) > 1}
        if mixed:
            name, d = next(iter(mixed.items()))
            counts = ", ".join(f"{n} of config {digest}" for digest, n in d.most_common())
            raise ReportError(
                f"{out}: the trials of {name} come from {len(d)} different configs or catalogs ({counts}); "
                "one report must not pool them: rerun into a fresh --out, or run without --report-only to "
                "report the current config's trials"
            )
    if not records:
        log(f"no finished trials under {out}" + (" for this run" if keys is not None else ""))
        return {"stats": {}, "bars": []}
    stats = all_stats(records)
    bars = bar_checks(stats)
    catalogs = {path: load_catalog(catalog_file(path), config) for path in {r["catalog_path"] for r in records}}
    # the paper's numbers are of its own object sets: beside a user's catalog they compare nothing
    paper = all(is_shipped(r["catalog_path"]) for r in records)
    bars_png = config_bars({k: v for k, v in stats.items() if k != "Overall"}, out / "config_bars.png", paper=paper)
    grid_png = packings_grid(records, catalogs, config, out / "packings.png")
    header = ["# The paper's experiments in simulation", "", *made_by(_invocations_of(store.invocations(), records))]
    header += code_lines(records, code_version())
    beside = (
        "ours first, the paper's real-robot number in brackets"
        if paper
        else "ours alone (the trials ran on another catalog than the paper's sets, so its numbers are left out)"
    )
    header += [
        "",
        f"{len(records)} trials; {beside}; mean ± sample std over "
        "trials; planner seconds are each trial's mean CMA-ES (or HM) wall time per object, then mean ± std over "
        "trials.",
        "",
    ]
    text = "\n".join(
        [
            *header,
            "## Bars",
            "",
            *(f"- {b.line()}" for b in bars),
            "",
            markdown_tables(stats, paper=paper),
            "## Figures",
            "",
            f"![utilisation and objects packed]({bars_png.name})",
            "",
            f"![final packings]({grid_png.name})",
            "",
        ]
    )
    (out / "REPORT.md").write_text(text)
    doc = {"stats": {k: asdict(v) for k, v in stats.items()}, "bars": [asdict(b) for b in bars]}
    (out / "report.json").write_text(json.dumps(doc, indent=2))
    for b in bars:
        log(b.line())
    log(f"report: {out / 'REPORT.md'}, figures: {bars_png}, {grid_png}")
    return doc
