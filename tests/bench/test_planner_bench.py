from bench.planner_bench import OTHER_START, OTHER_Z, format_row, row_config, run_planner_bench, summary_lines


def test_bench_rows_carry_the_reported_figures(printed, config):
    lines = []
    rows = run_planner_bench(
        printed, config, ("optimized",), (("HM_Low", "hm-low", "A0"), ("HM_High", "hm-high", "A0")), log=lines.append
    )
    assert [r["config"] for r in rows] == ["HM_Low", "HM_High"]
    for r in rows:
        assert 0 < r["utilization"] <= 1
        assert 0 < r["planner_s_median"] <= r["planner_s_max"]
        assert r["objects_total"] == 7 and 0 < r["objects_packed"] <= 7
        assert r["peak_mb"] > 100
    assert format_row(rows[0]).startswith("optimized  HM_Low")
    text = summary_lines(rows)
    assert "peak memory" in text


def test_the_comparison_rows_run_under_the_other_setting_and_say_which(config):
    cfg, label = row_config(OTHER_START[0], config)
    assert (config.cma.start, cfg.cma.start, label) == ("scan", "random", "CMA random start")
    assert cfg.heightmap == config.heightmap and cfg.cma.population == config.cma.population
    cfg, label = row_config(OTHER_Z[0], config)
    assert (cfg.heightmap.grounding, label) == ("per_cell", "CMA per_cell z*") and cfg.cma == config.cma
    assert row_config("HM_High", config) == (config, "HM_High")
