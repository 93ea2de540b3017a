"""The physics bench's summary: per-ablation figures and the bar verdicts, from given runs."""

from __future__ import annotations

import pytest

from bench.sim_bench import format_run, summarise_runs, summary_lines


def _run(ablation: str, seed: int, util: float, e2e: bool, fell: int = 0) -> dict:
    return {
        "ablation": ablation,
        "seed": seed,
        "utilization": util,
        "objects_packed": 7 if e2e else 6,
        "objects_total": 7,
        "end_to_end_success": e2e,
        "end_to_end_upright": e2e and not fell,
        "fell_over": fell,
        "failures": {} if e2e else {"optimizer-infeasible": 1},
        "planning_seconds": [1.0, 2.0, 3.0],
        "execution_seconds": [4.0, 6.0, 8.0],
        "sim_seconds": 90.0,
        "real_time_factor": 5.0,
    }


def test_summary_checks_each_bar():
    runs = [_run("A0", s, u, e) for s, (u, e) in enumerate([(1.0, True)] * 3 + [(0.9, False), (0.8, False)])]
    runs[0] = _run("A0", 0, 1.0, True, fell=2)  # end to end as the paper counts it, two fell over
    runs += [_run("A2", s, 0.85, False) for s in range(5)]
    summary = summarise_runs(runs)
    a0 = summary["A0"]
    assert a0["end_to_end"] == 3 and abs(a0["utilization_mean"] - 0.94) < 1e-9
    assert a0["end_to_end_upright"] == 2 and a0["fell_over"] == 2
    assert a0["planning_seconds_median"] == 2.0 and a0["execution_seconds_median"] == 6.0
    assert abs(a0["real_time_factor"] - 90.0 / 18.0) < 1e-9  # simulated over executed seconds
    lines = "\n".join(summary_lines(summary))
    assert (
        "A0: mean utilization 94.0 %, end-to-end 3/5 (upright 2/5, 2 fell over), per placement: planning 2.00 s, "
        "execution 6.00 s (medians), simulation 5.0x real time"
    ) in lines
    assert "bar A0 end-to-end >= 4 of 5 seeds (80 %): MISSED (60%)" in lines
    assert "bar A0 mean utilization >= 90 %: met" in lines
    assert "bar A2 utilization below A0: met" in lines
    assert "bar simulation >= 3x real time: met (5.0x)" in lines
    assert "optimizer-infeasible 1" in format_run(runs[3])


def test_the_end_to_end_bar_is_a_share_of_the_seeds_run():
    # four successes are the bar on five seeds, not on ten
    ten = [_run("A0", s, 1.0, s < 4) for s in range(10)]
    assert "end-to-end >= 4 of 5 seeds (80 %): MISSED (40%)" in "\n".join(summary_lines(summarise_runs(ten)))
    ten = [_run("A0", s, 1.0, s < 8) for s in range(10)]
    assert "end-to-end >= 4 of 5 seeds (80 %): met (80%)" in "\n".join(summary_lines(summarise_runs(ten)))


def test_a_run_that_a_station_fault_ended_before_any_placement_is_reported_not_a_crash():
    # median of no placements raised StatisticsError, and the sweep's earlier runs were lost
    faulted = {**_run("A0", 1, 0.0, False), "failures": {}, "planning_seconds": [], "execution_seconds": []}
    faulted["station_fault"] = "camera 'd455' returned no depth (0% of its pixels)"
    line = format_run(faulted)
    assert "nan" in line and line.endswith("station fault: camera 'd455' returned no depth (0% of its pixels)")
    summary = summarise_runs([_run("A0", 0, 1.0, True), faulted])
    assert summary["A0"]["planning_seconds_median"] == 2.0 and summary["A0"]["end_to_end"] == 1
    only = summarise_runs([faulted])["A0"]
    assert only["planning_seconds_median"] != only["planning_seconds_median"] and only["real_time_factor"] > 0  # NaN


def test_the_episodes_done_are_on_disk_when_a_later_one_is_interrupted(printed, sim_config, monkeypatch, tmp_path):
    # the JSON was written once, at the end: a Ctrl-C in episode 9 of 10 lost all eight before it
    import json

    import bench.sim_bench
    from core.catalog import Catalog

    oracle = sim_config.model_copy(update={"perception": sim_config.perception.model_copy(update={"source": "oracle"})})
    support = Catalog(printed.path, {"support": printed["support"]})  # a set of one: Optimized packs it alone
    episode = bench.sim_bench.run_physics_episode

    def interrupted_at_seed_1(catalog, order, config, *, ablation, seed):
        if seed == 1:
            raise KeyboardInterrupt
        return episode(catalog, order, config, ablation=ablation, seed=seed)

    monkeypatch.setattr(bench.sim_bench, "run_physics_episode", interrupted_at_seed_1)
    out = tmp_path / "sim.json"
    with pytest.raises(KeyboardInterrupt):
        bench.sim_bench.run_sim_bench(support, oracle, ablations=("A0",), seeds=(0, 1), json_path=out, log=print)
    doc = json.loads(out.read_text())
    assert doc["complete"] is False and [r["seed"] for r in doc["runs"]] == [0]
    assert doc["runs"][0]["objects_packed"] == 1 and doc["summary"]["A0"]["seeds"] == [0]
    assert not list(tmp_path.glob("*.tmp"))
