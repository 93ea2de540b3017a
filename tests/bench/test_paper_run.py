"""Running trials: a crashing trial is reported and left to the next run; the fallback progress line."""

from __future__ import annotations

import sys

from bench.paper_plan import Trial, config_digest
from bench.paper_run import ProgressBar, run_trials
from bench.paper_store import TrialStore


def test_a_crashing_trial_is_reported_not_stored(config, printed, tmp_path):
    trial = Trial("Optimized", "core/objects/printed/catalog.yaml", ("teapot",), "cma", "A0", 0, "x")
    logged: list[str] = []
    report = run_trials([trial], config, tmp_path, workers=1, log=logged.append)
    assert (report.ran, report.skipped, len(report.failed)) == (0, 0, 1)
    assert "Optimized      seed 0: CRASHED: KeyError" in report.failed[0] and "teapot" in report.failed[0]
    assert TrialStore(tmp_path).finished_keys() == set()  # so the next run tries it again
    assert config_digest(config, printed.path) != "x"


def test_progress_without_tqdm_prints_elapsed_and_eta(monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm raises ImportError
    lines: list[str] = []
    bar = ProgressBar(4, lines.append)
    assert bar.bar is None
    bar.t0 -= 30.0  # as if the first trial took 30 s
    bar.step("first")
    bar.step("second")
    assert lines[0].startswith("[1/4] 0m30s elapsed, ETA 1m30s  first")
    assert lines[1].startswith("[2/4] 0m30s elapsed, ETA 0m30s  second")
