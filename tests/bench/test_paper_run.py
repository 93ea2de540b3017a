"""Running trials: a crashing trial is reported and left to the next run; the fallback progress line."""

from __future__ import annotations

import os
import sys

import numpy as np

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


class KillsItsWorker(str):
    """An object id whose unpickling ends the worker process at once (as a segfault would)."""

    def __reduce__(self):  # pickle, on its way to the worker
        return (os._exit, (3,))

    def __deepcopy__(self, memo):  # the parent's Trial.key (dataclasses.asdict) copies it whole
        return self


def test_a_worker_that_dies_costs_only_its_own_trial(config, tmp_path):
    # a dead worker broke the whole pool: BrokenProcessPool went up through run_trials, the
    # trials in flight were lost and no invocation was recorded
    def trial(seed, order):
        return Trial("Optimized", "core/objects/printed/catalog.yaml", order, "cma", "A0", seed, "x")

    trials = [trial(0, ("teapot",)), trial(1, (KillsItsWorker("mug"),)), trial(2, ("teapot",)), trial(3, ("teapot",))]
    report = run_trials(trials, config, tmp_path, workers=2, log=lambda line: None)
    assert (report.ran, len(report.failed)) == (0, 4)
    died = [line for line in report.failed if "its worker process died" in line]
    assert len(died) == 1 and "seed 1" in died[0]
    assert sum("KeyError" in line for line in report.failed) == 3  # the others ran, in a fresh worker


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


def test_every_record_names_the_code_the_parent_took_before_any_write(config, tmp_path, monkeypatch):
    # each worker ran `git diff --quiet HEAD` itself: with a tracked --out it saw the trials the
    # run had appended so far and stamped the later ones "+changes"
    import server.headless
    from bench import paper_run

    class Result:
        def __init__(self) -> None:
            self.final_poses = {"support": np.eye(4)}

        def to_json(self):
            summary = {"utilization": 1.0, "objects_packed": 1, "objects_total": 1, "end_to_end_success": True}
            return {"summary": {**summary, "failures": {}}, "placements": [{"object_id": "support", "failure": None}]}

    def git_in_the_worker():
        raise AssertionError("a worker worked out the code version itself")

    monkeypatch.setattr(server.headless, "run_physics_episode", lambda *args, **kwargs: Result())
    monkeypatch.setattr(paper_run, "code_version", git_in_the_worker)
    trials = [
        Trial("Optimized", "core/objects/printed/catalog.yaml", ("support",), "cma", "A0", s, "x") for s in (0, 1)
    ]
    report = run_trials(trials, config, tmp_path, workers=1, code="0123abcd", log=lambda line: None)
    assert (report.ran, report.failed) == (2, [])
    assert [r["code"] for r in TrialStore(tmp_path).load()] == ["0123abcd", "0123abcd"]
