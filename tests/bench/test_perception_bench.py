"""The perception benchmark end to end on a few trials, and its bar verdicts."""

from __future__ import annotations

import json

import pytest

from bench.perception_bench import BARS, run_perception_bench, summarise, summary_lines


@pytest.mark.slow
def test_a_short_perception_bench_measures_every_figure_and_writes_json(printed, ycb, sim_config, tmp_path):
    lines: list[str] = []
    out = tmp_path / "perception.json"
    s = run_perception_bench({"printed": printed, "ycb": ycb}, sim_config, trials=4, json_path=out, log=lines.append)
    data = json.loads(out.read_text())
    assert data["summary"] == s and len(data["trials"]) == 4 and len(data["extrinsics"]) == 4
    assert {t["set"] for t in data["trials"]} == {"printed", "ycb"}
    assert s["identification_rate"] == 1.0
    assert s["extrinsics_mm"] <= BARS["extrinsics_mm"] and s["extrinsics_deg"] <= BARS["extrinsics_deg"]
    assert s["pose_error_mm"] <= BARS["pose_error_mm"] and s["pose_error_deg"] <= BARS["pose_error_deg"]
    assert 0.0 < s["container_chamfer_mm"] <= BARS["container_chamfer_mm"]
    assert 0.0 <= s["container_stray"] < 0.01  # cameras without flying pixels: next to none in mid-air
    assert s["perceive_seconds"] > 0.0
    assert any(line.startswith("identification  100.0% of 4") for line in lines)


def test_verdicts_follow_the_bars():
    extrinsics = [{"mm": 1.0, "deg": 0.2}, {"mm": 4.0, "deg": 0.6}, {"mm": 4.5, "deg": 0.7}]
    good = {"correct": True, "identified": "a", "pose_error_mm": 1.0, "pose_error_deg": 1.0}
    rows = [dict(good, container_chamfer_mm=1.0, container_stray=0.01 * k, perceive_seconds=2.0) for k in range(18)]
    rows += [{"identified": None, "correct": False, "error": "no object found"}] * 2
    s = summarise(extrinsics, rows)
    assert s["identification_rate"] == pytest.approx(0.9) and s["extrinsics_mm"] == 4.0
    text = "\n".join(summary_lines(s))
    assert "bar <= 3 mm, 0.5 deg: MISSED, MISSED" in text and "bar >= 95 %: MISSED" in text
    assert "C_k Chamfer     median 1.00 mm   bar <= 3 mm: met" in text
    assert "C_k stray       median 8.50% of its points over 5 mm from the truth (worst 17.00%)" in text
