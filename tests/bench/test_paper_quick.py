"""`densepack bench paper --quick` end to end: two worker processes, three physics episodes, the
report and the bars; then a rerun that skips them all, and a report rebuilt from the JSON lines.

The suite runs it with a smaller CMA-ES budget (population 32, 60 generations, one restart) and
ground-truth perception so it fits the suite's time; the command is otherwise the one users run,
and `--quick` with the default config is timed in the README.
"""

from __future__ import annotations

import json

import pytest

from bench.paper_store import INVOCATIONS, PLACEMENTS, TRIALS
from cli.main import main


@pytest.mark.slow
def test_quick_runs_a0_a3_and_hm_high_and_resumes(tmp_path, sim_config, capsys):
    cfg = tmp_path / "cheap.yaml"
    cfg.write_text(
        f"cma: {{population: 32, max_generations: 60, restarts: 1}}\nsim: {{cache_dir: {sim_config.sim.cache_dir}}}\n"
    )
    out = tmp_path / "paper"
    argv = ["--config", str(cfg), "bench", "paper", "--quick", "--workers", "2", "--perception", "oracle"]
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr()
    trials = [json.loads(line) for line in (out / TRIALS).read_text().splitlines()]
    assert sorted(t["configuration"] for t in trials) == ["A3 no gripper", "HM_High", "Optimized"]
    assert {t["seed"] for t in trials} == {0}
    placements = (out / PLACEMENTS).read_text().splitlines()
    assert len(placements) == 21  # seven objects in each of three episodes
    hm = next(t for t in trials if t["configuration"] == "HM_High")
    assert hm["planner"] == "hm-high" and hm["summary"]["objects_total"] == 7
    assert all(0.0 <= t["summary"]["utilization"] <= 1.0 for t in trials)
    assert "3 trials, 0 already in" in text.out
    assert "bar --quick in <= 5 min:" in text.out
    assert "bar A3 fails end to end or collides on most trials:" in text.out
    assert "bar A0 > HM_High >= HM_Low on utilisation: not run" in text.out
    report = (out / "REPORT.md").read_text()
    assert "| Metric | Optimized | A1 prism | A2 no push | A3 no gripper |" not in report  # only what ran
    assert "| Metric | Optimized | A3 no gripper |" in report and "(paper 82.35 ± 6.06)" in report
    assert "Made by `densepack --config" in report and "--quick" in report

    assert main([*argv, "--out", str(out)]) == 0  # everything is there: nothing runs
    assert "3 trials, 3 already in" in capsys.readouterr().out
    assert len((out / PLACEMENTS).read_text().splitlines()) == 21
    (out / "REPORT.md").unlink()
    assert main(["--config", str(cfg), "bench", "paper", "--report-only", "--out", str(out)]) == 0
    assert (out / "REPORT.md").read_text() == report
    assert len((out / INVOCATIONS).read_text().splitlines()) == 2
