"""Two short physics trials through a local Ray instance, stored, resumed and reported."""

from __future__ import annotations

import gc
import json

import pytest

from bench.paper import build_report
from bench.paper_plan import Trial, config_digest
from bench.paper_run import run_trials
from bench.paper_store import PLACEMENTS, TrialStore

ray = pytest.importorskip("ray")


@pytest.mark.slow
# ray.shutdown() ends its node processes without waiting on them; their Popen objects warn when collected
@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_two_trials_through_a_local_ray_instance(sim_config, printed, tmp_path):
    config = sim_config.model_copy(update={"perception": sim_config.perception.model_copy(update={"source": "oracle"})})
    digest = config_digest(config, printed.path)
    trials = [Trial("HM_Low", str(printed.path), ("support", "l_1"), "hm-low", "A0", seed, digest) for seed in (0, 1)]
    logged: list[str] = []
    report = run_trials(trials, config, tmp_path, workers=2, ray_address="local", log=logged.append)
    assert report.failed == [] and (report.ran, report.skipped) == (2, 0)
    # the local instance talks on loopback only, as every test must
    assert "Ray: 1 node(s) at 127.0.0.1, 2 CPUs" in logged
    assert not ray.is_initialized()  # the instance was shut down
    gc.collect()  # here, under this test's warning filter, not at the end of the session
    records = {r["seed"]: r for r in TrialStore(tmp_path).load()}
    assert set(records) == {0, 1} and {r["key"] for r in records.values()} == {t.key for t in trials}
    for r in records.values():
        s = r["summary"]
        assert s["objects_total"] == 2 and len(r["placements"]) == 2
        assert 0.0 <= s["utilization"] <= 1.0 and s["objects_packed"] <= len(r["final_poses"]) <= 2
        assert r["wall_seconds"] > 1.0 and all(p["planner"] == "hm-low" for p in r["placements"])
    # distinct seeds stage the objects differently, so the two episodes differ
    assert records[0]["placements"][0]["final_xyz"] != records[1]["placements"][0]["final_xyz"]
    assert len((tmp_path / PLACEMENTS).read_text().splitlines()) == 4

    again = run_trials(trials, config, tmp_path, workers=2, ray_address="local", log=logged.append)
    assert (again.ran, again.skipped) == (0, 2)
    assert "2 trials, 2 already in" in logged[-1]

    doc = build_report(tmp_path, config, log=logged.append)
    stats = doc["stats"]["HM_Low"]
    assert stats["seeds"] == [0, 1] and stats["placements_total"] == 4
    text = (tmp_path / "REPORT.md").read_text()
    assert "(paper 77.66 ± 8.33)" in text and "bar A0 > A1 on utilisation: not run" in text
    for png in ("config_bars.png", "packings.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "report.json").read_text())["stats"]["HM_Low"]["objects_total"] == 2
