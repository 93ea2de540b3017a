"""The paper report's figures and bar verdicts, from given trial records."""

from __future__ import annotations

import math

import pytest

from bench.paper import ReportError, build_report, made_by
from bench.paper_report import all_stats, bar_checks, config_stats, markdown_tables
from bench.paper_store import TrialStore


def record(name: str, seed: int, util: float, packed: int, *, failures: tuple[str | None, ...] = (), secs=(3.0, 4.0)):
    placements = [{"failure": f} for f in failures] or [{"failure": None}] * 7
    return {
        "configuration": name,
        "seed": seed,
        "catalog_path": "core/objects/printed/catalog.yaml",
        "wall_seconds": 60.0 + seed,
        "final_poses": {},
        "placements": placements,
        "summary": {
            "utilization": util,
            "fill_density": util / 4,
            "objects_packed": packed,
            "objects_total": 7,
            "end_to_end_success": all(p["failure"] is None for p in placements) and packed == 7,
            "planner_seconds": list(secs),
        },
    }


class TestConfigStats:
    def test_means_and_sample_std(self):
        rs = [record("Optimized", s, u, p) for s, (u, p) in enumerate([(1.0, 7), (0.9, 6), (0.8, 6)])]
        s = config_stats("Optimized", rs)
        assert s.utilization.mean == pytest.approx(90.0)
        assert s.utilization.std == pytest.approx(10.0)  # sample std of 100, 90, 80
        assert s.fill_density.mean == pytest.approx(22.5)
        assert s.objects_packed.mean == pytest.approx(19 / 3)
        assert s.end_to_end == 1 and s.trials == 3 and s.seeds == [0, 1, 2]
        assert s.placements_ok == 21 and s.placements_total == 21
        assert s.planner_seconds.mean == pytest.approx(3.5) and s.planner_seconds.std == 0.0
        assert s.planner_seconds_max == 4.0
        assert s.episode_seconds == pytest.approx(61.0)

    def test_failures_and_collisions_are_counted_per_placement_and_trial(self):
        rs = [
            record("A3 no gripper", 0, 0.2, 1, failures=("approach collision", None, "insertion abort")),
            record("A3 no gripper", 1, 0.3, 2, failures=("approach collision", "approach collision", None)),
            record("A3 no gripper", 2, 1.0, 7),
        ]
        s = config_stats("A3 no gripper", rs)
        assert s.failures == {"approach collision": 3, "insertion abort": 1}
        assert s.placements_ok == 9 and s.placements_total == 13
        assert s.collided_trials == 2 and s.failed_or_collided == 2 and s.end_to_end == 1

    def test_a_part_that_fell_over_is_placed_and_counted_apart(self):
        fell = record("Optimized", 0, 1.0, 7)
        fell["placements"] = [{"failure": None}] * 6 + [{"failure": None, "fell_over": True}]
        fell["summary"].update(end_to_end_upright=False, fell_over=1)
        clean = record("Optimized", 1, 1.0, 7)
        clean["summary"].update(end_to_end_upright=True, fell_over=0)
        old = record("Optimized", 2, 1.0, 7)  # before a fall was kept apart: no upright figure
        s = config_stats("Optimized", [fell, clean, old])
        assert s.end_to_end == 3 and s.end_to_end_upright == 2 and s.fell_over == 1
        assert s.placements_ok == 21 and s.failures == {}
        table = markdown_tables({"Optimized": s})
        assert "| End-to-end success | 3/3 (paper 5/5) |" in table
        assert "| End to end, all upright | 2/3 (1 fell over) |" in table

    def test_a_trial_a_station_fault_cut_short_is_shown_in_its_line_and_the_failures_cell(self):
        # it was stored as a normal trial, and neither its line nor the report said why fewer
        # placements were attempted
        from bench.paper_report import cell
        from bench.paper_run import trial_line

        cut = record("Optimized", 0, 0.4, 3, failures=(None, None, None))
        cut["summary"].update(station_fault="camera 'd455' returned no depth (0% of its pixels)", failures={})
        s = config_stats("Optimized", [cut, record("Optimized", 1, 1.0, 7)])
        assert s.station_faults == 1 and s.placements_total == 10
        assert cell(s, "failures") == "trials ended by a station fault 1"
        fault = "STATION FAULT after 3 placements: camera 'd455' returned no depth (0% of its pixels)"
        assert trial_line(cut).endswith(fault)

    def test_one_trial_has_zero_std(self):
        s = config_stats("HM_High", [record("HM_High", 0, 0.8, 6)])
        assert s.utilization.std == 0.0 and s.utilization.mean == pytest.approx(80.0)


def full_set(a0=0.95, a1=0.8, a2=0.85, hm_hi=0.82, hm_lo=0.78, r1=0.8, r2=0.75):
    utils = {
        "Optimized": a0,
        "Random 1": r1,
        "Random 2": r2,
        "A1 prism": a1,
        "A2 no push": a2,
        "HM_High": hm_hi,
        "HM_Low": hm_lo,
    }
    rs = [record(n, s, u + 0.01 * s, 7) for n, u in utils.items() for s in range(2)]
    rs += [record("A3 no gripper", s, 0.2, 1, failures=("approach collision",) + (None,) * 6) for s in range(2)]
    return rs


class TestBars:
    def test_all_met(self):
        lines = [b.line() for b in bar_checks(all_stats(full_set()))]
        assert lines == [
            "bar A0 > A1 on utilisation: met (A0 95.5 % vs A1 prism 80.5 %)",
            "bar A0 > A2 on utilisation: met (A0 95.5 % vs A2 no push 85.5 %)",
            "bar A3 fails end to end or collides on most trials: met (2/2 trials fail or collide: 2 not end to end, "
            "approach collisions in 2; utilisation 20.0 %)",
            "bar A0 > HM_High >= HM_Low on utilisation: met (A0 95.5 %, HM_High 82.5 %, HM_Low 78.5 %)",
            "bar Optimized > Random 1 and Random 2 on utilisation: met (Optimized 95.5 %, Random 1 80.5 %, "
            "Random 2 75.5 %)",
        ]

    def test_missed_when_the_order_breaks(self):
        bars = {b.claim: b for b in bar_checks(all_stats(full_set(a2=0.97, hm_lo=0.9)))}
        assert bars["A0 > A2 on utilisation"].met is False
        assert bars["A0 > A1 on utilisation"].met is True
        assert bars["A0 > HM_High >= HM_Low on utilisation"].met is False
        hm = bars["A0 > HM_High >= HM_Low on utilisation"].line()
        assert "MISSED (A0 95.5 %, HM_High 82.5 %, HM_Low 90.5 %)" in hm

    def test_a3_bar_missed_when_most_trials_succeed(self):
        rs = [record("A3 no gripper", s, 0.9, 7) for s in range(3)]
        rs.append(record("A3 no gripper", 3, 0.2, 1, failures=("approach collision",)))
        (a3,) = [b for b in bar_checks(all_stats(rs)) if b.claim.startswith("A3")]
        assert a3.met is False and "1/4 trials fail or collide" in a3.numbers

    def test_a_bar_without_its_configurations_is_not_run(self):
        bars = bar_checks(all_stats([record("Optimized", 0, 0.9, 7)]))
        assert all(b.met is None for b in bars)
        assert bars[0].line() == "bar A0 > A1 on utilisation: not run"


class TestTables:
    def test_overall_pools_the_three_sequences(self):
        stats = all_stats(full_set())
        overall = stats["Overall"]
        assert overall.trials == 6
        assert overall.utilization.mean == pytest.approx(100 * ((0.95 + 0.8 + 0.75) / 3 + 0.005))

    def test_markdown_puts_the_papers_numbers_beside_ours(self):
        text = markdown_tables(all_stats(full_set()))
        assert "| Metric | Optimized | Random 1 | Random 2 | Overall |" in text
        assert "| Space utilisation (%) | 95.50 ± 0.71 (paper 95.59 ± 6.06) |" in text
        assert "(paper 14/15)" in text and "(paper 0.42 ± 0.03)" in text  # Overall e2e, HM_Low seconds
        assert "approach collision 2" in text  # A3's failure categories
        hm = text[text.index("Table hm_compare") :]  # the paper's text gives both HM settings' records
        assert "| End-to-end success | 2/2 (paper 5/5) | 2/2 (paper 5/5) | 2/2 (paper 5/5) |\n" in hm
        assert "| Per-placement success | 14/14 (paper 35/35) | 14/14 (paper 35/35) | 14/14 (paper 35/35) |\n" in hm
        assert "### Table ycb: the YCB-like set\n\nnot run" in text
        assert not any(math.isnan(s.utilization.mean) for s in all_stats(full_set()).values())


def test_a_part_that_ended_outside_after_a_clean_placement_is_counted_beside_the_failures():
    r = record("A1 prism", 0, 0.75, 6, failures=(None,) * 6 + ("post-release disturbance",))
    r["summary"]["ended_outside"] = [
        {"k": 0, "object_id": "support", "where": "0:support ended outside the container (z -2..28 mm)"},
        {"k": 6, "object_id": "l_2", "where": "6:l_2 ended outside the container (z 30..106 mm)"},  # its own failure
    ]
    s = config_stats("A1 prism", [r, record("A1 prism", 1, 1.0, 7)])
    assert s.ended_outside_later == 1
    cell = "post-release disturbance 1, ended outside after a clean placement 1"
    assert markdown_tables(all_stats([r])).count(cell) == 1


def test_a_report_names_every_invocation_that_ran_its_trials():
    def inv(command, ran, skipped, wall, failed=()):
        return {
            "command": command,
            "ran": ran,
            "skipped": skipped,
            "wall_seconds": wall,
            "workers": 2,
            "ray": None,
            "failed": list(failed),
        }

    full = inv("densepack bench paper --trials 5", 45, 0, 1578.0)
    assert made_by([full]) == [
        "Made by `densepack bench paper --trials 5`: 45 trials in 1578 s wall (26.3 min) on 2 worker(s)."
    ]
    nothing = inv("densepack bench paper --trials 5", 0, 45, 1.0)  # a rerun with all stored
    assert made_by([full, nothing]) == made_by([full])
    more = inv("densepack bench paper --trials 10", 45, 45, 1500.0, failed=["k1"])
    lines = made_by([full, nothing, more])
    assert lines[0] == "Made by 2 invocations, oldest first, each running the trials not yet stored:"
    assert lines[2].startswith("- `densepack bench paper --trials 5`: 45 trials in 1578 s")
    assert lines[3].endswith("on 2 worker(s), 45 already stored, 1 crashed")
    assert made_by([nothing]) == []


def test_a_report_never_pools_trials_of_two_configs(tmp_path, config):
    # an older run in the same --out (another config digest) was pooled with the new one: 11
    # Optimized trials for 10 seeds, two of seed 0, and the figures drew one of them
    store = TrialStore(tmp_path)
    for digest, util in (("aaaa", 0.5), ("bbbb", 0.9)):
        for seed in (0, 1):
            r = record("Optimized", seed, util, 7)
            store.append(r | {"key": f"{digest}{seed}", "run_id": f"{digest}-{seed}", "config_digest": digest})
    with pytest.raises(
        ReportError, match=r"Optimized come from 2 different configs .*\(2 of config aaaa, 2 of config bbbb\)"
    ):
        build_report(tmp_path, config, log=lambda line: None)
    logged: list[str] = []
    doc = build_report(tmp_path, config, keys={"bbbb0", "bbbb1"}, log=logged.append)
    optimized = doc["stats"]["Optimized"]
    assert optimized["seeds"] == [0, 1] and optimized["utilization"]["mean"] == pytest.approx(90.0)
    assert logged[0].startswith("2 stored trial(s) under") and "left out of the report" in logged[0]


def test_a_report_names_the_code_and_only_the_invocations_that_made_its_trials(tmp_path, config):
    # every invocation ever logged in the folder was credited, and nothing said which code ran
    from bench.paper import code_lines
    from bench.paper_plan import code_version

    store = TrialStore(tmp_path)
    for seed, (code, finished) in enumerate([("aaaa", 100.0), ("aaaa", 200.0)]):
        r = record("Optimized", seed, 0.9, 7)
        store.append(
            r | {"key": f"k{seed}", "run_id": f"r{seed}", "config_digest": "d", "code": code, "finished_at": finished}
        )
    for command, started in (("densepack bench paper --trials 2", 50.0), ("densepack bench paper --quick", 5000.0)):
        run = {"ran": 2, "skipped": 0, "failed": [], "wall_seconds": 400.0, "workers": 2, "ray": None}
        store.append_invocation({"command": command, "started": started, **run})
    build_report(tmp_path, config, keys={"k0", "k1"}, log=lambda line: None)
    text = (tmp_path / "REPORT.md").read_text()
    assert "Made by `densepack bench paper --trials 2`: 2 trials" in text and "--quick" not in text
    assert "Code: aaaa (2 trials)." in text and f"**Not this checkout's code ({code_version()})**" in text
    assert code_lines([{"code": "bbbb"}], "bbbb") == ["", "Code: bbbb (1 trial)."]


def test_a_report_on_a_users_catalog_leaves_the_papers_numbers_out(tmp_path, config):
    # "(paper 95.59 ± 6.06)" stood beside trials of a set that is not the paper's
    from bench.paper_plan import OBJECTS

    mine = tmp_path / "mine" / "catalog.yaml"
    mine.parent.mkdir()
    meshes = OBJECTS / "printed" / "meshes"
    mine.write_text(
        "objects:\n"
        + "".join(
            f"- {{id: {i}, mesh: {meshes / m}, mass: 0.2, friction: 0.6}}\n"
            for i, m in (("support", "support.stl"), ("duck_1", "duck.stl"))
        )
    )
    out = tmp_path / "out"
    store = TrialStore(out)
    for seed in (0, 1):
        r = record("Optimized", seed, 0.9, 2) | {"catalog_path": str(mine), "config_digest": "d", "run_id": f"r{seed}"}
        store.append(r | {"key": f"k{seed}"})
    build_report(out, config, log=lambda line: None)
    text = (out / "REPORT.md").read_text()
    assert "| Space utilisation (%) | 90.00 ± 0.00 |" in text and "(paper" not in text
    assert "the paper's real-robot number in brackets" not in text and "its numbers are left out" in text
    shipped = record("Optimized", 0, 0.9, 7) | {"config_digest": "d", "run_id": "s0", "key": "s0"}
    TrialStore(tmp_path / "shipped").append(shipped)
    build_report(tmp_path / "shipped", config, log=lambda line: None)
    assert "(paper 95.59 ± 6.06)" in (tmp_path / "shipped" / "REPORT.md").read_text()


def test_the_full_run_wall_time_bar_is_judged_only_on_the_trials_it_was_set_for():
    # `--trials 1` (9 trials) printed "bar full run in <= 60 min: met"
    from bench import paper
    from bench.paper_run import RunReport

    one_each = RunReport(planned=9, skipped=0, ran=9, failed=[], wall_seconds=600.0)
    line = paper.timing_line(one_each, quick=False)
    assert "met" not in line and line.endswith("not judged")
    assert f"set for {paper.FULL_RUN_TRIALS} trials, 5 of each configuration" in line
    full = RunReport(planned=45, skipped=0, ran=45, failed=[], wall_seconds=3000.0)
    assert (
        paper.timing_line(full, quick=False, full_run=True) == "bar full run in <= 60 min: met (3000 s for 45 trials)"
    )
    # ten of each (the published runs): under the limit it is met, over it says nothing
    ten_each = RunReport(planned=90, skipped=0, ran=90, failed=[], wall_seconds=2952.0)
    assert paper.timing_line(ten_each, quick=False, full_run=True).startswith("bar full run in <= 60 min: met")
    slow = RunReport(planned=90, skipped=0, ran=90, failed=[], wall_seconds=4000.0)
    assert paper.timing_line(slow, quick=False, full_run=True).endswith(
        "the 45 the full-run bar is set for: not judged"
    )
    quick = RunReport(planned=3, skipped=0, ran=3, failed=[], wall_seconds=100.0)
    assert paper.timing_line(quick, quick=True) == "bar --quick in <= 5 min: met (100 s for 3 trials)"


def test_five_or_more_trials_of_every_configuration_on_the_shipped_sets_is_the_full_run(config, printed):
    from bench.paper import is_full_run, paper_trials
    from bench.paper_plan import YCB
    from core.catalog import load_catalog

    catalogs = {"printed": printed, "ycb": load_catalog(YCB, config)}
    assert is_full_run(paper_trials(config, catalogs, trials=5))
    assert not is_full_run(paper_trials(config, catalogs, trials=1))
    assert is_full_run(paper_trials(config, catalogs, trials=10))
    assert not is_full_run(paper_trials(config, {"printed": printed}, trials=5))  # --catalog: no YCB
