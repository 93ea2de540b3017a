from bench.planner_bench import (
    OTHER_START,
    OTHER_Z,
    PAPER_CMA,
    bar_lines,
    format_row,
    row_config,
    run_planner_bench,
    summary_lines,
)


def test_bench_rows_carry_the_reported_figures(printed, config):
    lines = []
    rows = run_planner_bench(
        printed, config, ("optimized",), (("HM_Low", "hm-low", "A0"), ("HM_High", "hm-high", "A0")), log=lines.append
    )
    assert [r["config"] for r in rows] == ["HM_Low", "HM_High"]
    for r in rows:
        assert 0 < r["utilization"] <= 1
        assert 0 < r["planner_s_median"] <= r["planner_s_max"] and 0 < r["planner_s_mean"] <= r["planner_s_max"]
        assert r["objects_total"] == 7 and 0 < r["objects_packed"] <= 7
        assert r["peak_mb"] > 100
    assert format_row(rows[0]).startswith("optimized  HM_Low")
    text = summary_lines(rows)
    assert "peak memory" in text


def test_a_rows_figures_are_the_episodes_own(printed, config, monkeypatch):
    # range checks alone let a median computed as a mean, or any peak over 100 MB, pass
    from types import SimpleNamespace

    import bench.planner_bench as bench

    seconds = iter([[1.0, 2.0, 9.0], [3.0, 0.5, 0.5]])

    def episode(*args, seed, **kwargs):
        summary = {
            "planner_seconds": next(seconds),
            "failures": {"optimizer-infeasible": seed + 1},
            "utilization": 0.5 + 0.25 * seed,
            "objects_packed": 5 + seed,
            "objects_total": 7,
            "gripper_collisions": 0,
        }
        return SimpleNamespace(summary=summary, placements=[None] * 3)

    monkeypatch.setattr(bench, "run_episode", episode)
    monkeypatch.setattr(bench.resource, "getrusage", lambda who: SimpleNamespace(ru_maxrss=204800))
    (row,) = run_planner_bench(printed, config, ("optimized",), (("CMA (A0)", "cma", "A0"),), seeds=(0, 1), log=str)
    assert (row["planner_s_median"], row["planner_s_mean"], row["planner_s_max"]) == (1.5, 16.0 / 6, 9.0)
    assert (row["utilization"], row["objects_packed"], row["placements"]) == (0.625, 5.5, 6)
    assert row["utilization_runs"] == [0.5, 0.75] and row["failures"] == {"optimizer-infeasible": 3}
    assert row["peak_mb"] == 200.0


def test_the_comparison_rows_run_under_the_other_setting_and_say_which(config):
    cfg, label = row_config(OTHER_START[0], config)
    assert (config.cma.start, cfg.cma.start, label) == ("scan", "random", "CMA random start")
    assert cfg.heightmap == config.heightmap and cfg.cma.population == config.cma.population
    cfg, label = row_config(OTHER_Z[0], config)
    assert (cfg.heightmap.grounding, label) == ("per_cell", "CMA per_cell z*") and cfg.cma == config.cma
    assert row_config("HM_High", config) == (config, "HM_High")
    # the paper's CMA-ES: random means at sigma0 1.0, stopped by patience alone, no retry round
    cfg, label = row_config(PAPER_CMA[0], config)
    c = cfg.cma
    assert (c.start, c.sigma0, c.tol_fun, c.improvement_tol, c.infeasible_retries) == ("random", 1.0, 0.0, 0.0, 0)
    assert (c.population, c.max_generations, c.patience, c.restarts, label) == (128, 200, 50, 3, "CMA paper")
    assert cfg.lookahead.objects == 0 and config.lookahead.objects > 0  # the paper's greedy choice


def test_the_summary_names_the_papers_cma_beside_the_default_and_judges_the_default():
    row = {"sequence": "optimized", "utilization": 1.0, "placements": 7, "planner_s_max": 3.0}
    rows = [
        {**row, "config": "CMA (A0)", "planner_s_median": 0.7, "planner_s_mean": 1.0},
        {**row, "config": "CMA paper", "planner_s_median": 2.5, "planner_s_mean": 2.7},
    ]
    text = summary_lines(rows)
    assert "CMA with the paper's settings (random starts, patience only, no retries): median s/obj 2.500" in text
    assert "bar CMA-ES median <= 1.0 s/object: met (0.70 s)" in text


def test_the_bars_are_checked_on_the_rows_that_ran():
    def row(seq, config, util, seconds, mean=None):
        return {
            "sequence": seq,
            "config": config,
            "utilization": util,
            "planner_s_median": seconds,
            "planner_s_mean": seconds if mean is None else mean,
            "placements": 7,
        }

    rows = [
        row("optimized", "CMA (A0)", 0.98, 0.80, mean=1.6),  # a long tail of retries lifts the mean
        row("optimized", "HM_Low", 0.84, 0.02),
        row("optimized", "HM_High", 0.92, 0.05),
        row("random2", "CMA (A0)", 0.807, 0.78, mean=1.2),
        row("random2", "HM_High", 0.836, 0.05),
    ]
    assert bar_lines(rows, 951.0) == [
        "bar CMA-ES median <= 1.0 s/object: met (0.79 s)",
        "bar CMA / HM_High <= 1.5: MISSED (15.8 on medians; 28.0 on means)",
        "bar peak memory <= 1500 MB: met (951 MB)",
        "bar optimized: CMA >= HM_High + 5: met (+6.0 pts)",
        "bar optimized: HM_High >= HM_Low: met (+8.0 pts)",
        "bar random2: CMA >= HM_High: MISSED (-2.9 pts)",
    ]
    # 4 points over HM_High is short of Optimized's margin; a bar whose rows did not run is left out
    short = bar_lines([row("optimized", "CMA (A0)", 0.96, 1.2), row("optimized", "HM_High", 0.92, 1.0)], 1600.0)
    assert short == [
        "bar CMA-ES median <= 1.0 s/object: MISSED (1.20 s)",
        "bar CMA / HM_High <= 1.5: met (1.2 on medians; 1.2 on means)",
        "bar peak memory <= 1500 MB: MISSED (1600 MB)",
        "bar optimized: CMA >= HM_High + 5: MISSED (+4.0 pts)",
    ]


def test_the_summary_reads_the_rows_that_ran_without_hm_low():
    rows = [
        {"sequence": "random2", "config": "CMA (A0)", "utilization": 0.822, "planner_s_median": 0.79},
        {"sequence": "random2", "config": "HM_High", "utilization": 0.836, "planner_s_median": 0.05},
    ]
    lines = summary_lines(rows).splitlines()
    assert "CMA median s/obj 0.790; HM_High 0.050; CMA / HM_High = 15.80" in lines
    assert "random2: CMA 82.2 vs HM_High 83.6 (-1.4 pts)" in lines
    assert "bar random2: CMA >= HM_High: MISSED (-1.4 pts)" in lines
