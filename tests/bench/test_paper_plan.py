"""Which trials `bench paper` runs, their seeds and keys, and how they are stored and resumed."""

from __future__ import annotations

import dataclasses
import json

from bench.paper import paper_trials
from bench.paper_plan import PAPER
from bench.paper_store import PLACEMENTS, TRIALS, TrialStore
from core.catalog import load_catalog
from core.sequencing import SEQUENCES, sequencing_score, user_order


class TestPlan:
    def test_full_run_is_nine_configurations_of_five_distinct_seeds(self, config, printed, ycb):
        trials = paper_trials(config, {"printed": printed, "ycb": ycb}, trials=5)
        assert len(trials) == 45
        by: dict[str, list[int]] = {}
        for t in trials:
            by.setdefault(t.configuration, []).append(t.seed)
        assert all(seeds == [0, 1, 2, 3, 4] for seeds in by.values())
        assert set(by) == set(PAPER) - {"Overall"}
        assert len({t.key for t in trials}) == 45
        ycb_trial = next(t for t in trials if t.configuration == "YCB")
        assert ycb_trial.order == SEQUENCES["ycb"] and ycb_trial.catalog_path == "core/objects/ycb/catalog.yaml"
        a3 = next(t for t in trials if t.configuration == "A3 no gripper")
        assert (a3.order, a3.planner, a3.ablation) == (SEQUENCES["optimized"], "cma", "A3")

    def test_quick_is_one_trial_of_a0_a3_and_hm_high(self, config, printed, ycb):
        trials = paper_trials(config, {"printed": printed, "ycb": ycb}, quick=True)
        assert [(t.configuration, t.planner, t.ablation, t.seed) for t in trials] == [
            ("Optimized", "cma", "A0", 0),
            ("A3 no gripper", "cma", "A3", 0),
            ("HM_High", "hm-high", "A0", 0),
        ]

    def test_a_different_config_gives_different_keys(self, config, printed):
        base = paper_trials(config, {"printed": printed}, quick=True)
        other = config.model_copy(update={"cma": config.cma.model_copy(update={"restarts": 1})})
        changed = paper_trials(other, {"printed": printed}, quick=True)
        assert {t.key for t in base}.isdisjoint({t.key for t in changed})
        assert [t.key for t in base] == [t.key for t in paper_trials(config, {"printed": printed}, quick=True)]

    def test_a_regenerated_mesh_gives_other_keys(self, config, printed, tmp_path):
        import shutil

        copy = tmp_path / "set"
        shutil.copytree(printed.path.parent, copy)
        moved = load_catalog(copy / printed.path.name, config)
        before = {t.key for t in paper_trials(config, {"printed": moved}, quick=True)}
        mesh = moved["duck_1"].mesh_path
        mesh.write_bytes(mesh.read_bytes() + b"\n")  # the same catalog.yaml, another mesh file
        assert before.isdisjoint({t.key for t in paper_trials(config, {"printed": moved}, quick=True)})

    def test_a_users_catalog_takes_the_printed_sets_place(self, config, ycb):
        trials = paper_trials(config, {"printed": ycb}, trials=2)
        assert len(trials) == 16 and "YCB" not in {t.configuration for t in trials}
        optimized = next(t for t in trials if t.configuration == "Optimized")
        assert optimized.order == user_order(ycb, "optimized")
        assert optimized.catalog_path == "core/objects/ycb/catalog.yaml"

    def test_a_catalog_holding_the_shipped_ids_and_more_packs_all_of_them(self, config, printed):
        duck_3 = dataclasses.replace(printed["duck_1"], id="duck_3")
        bigger = dataclasses.replace(printed, objects=printed.objects | {"duck_3": duck_3})
        for t in paper_trials(config, {"printed": bigger}, trials=1):
            assert sorted(t.order) == sorted(bigger.ids), t.configuration  # duck_3 is not dropped
        shipped = paper_trials(config, {"printed": printed}, trials=1)
        assert {t.configuration: t.order for t in shipped}["Random 2"] == SEQUENCES["random2"]

    def test_a_users_catalog_packs_largest_first(self, ycb):
        order = user_order(ycb, "optimized")
        scores = [sequencing_score(ycb[i]) for i in order]
        assert sorted(order) == sorted(ycb.ids) and scores == sorted(scores, reverse=True)
        r1, r2 = user_order(ycb, "random1"), user_order(ycb, "random2")
        assert sorted(r1) == sorted(ycb.ids) and r1 != order and r1 != r2 and r1 == user_order(ycb, "random1")


def _record(key: str, run_id: str, n: int) -> dict:
    return {
        "key": key,
        "run_id": run_id,
        "configuration": "Optimized",
        "seed": 0,
        "summary": {"utilization": 0.5},
        "placements": [{"object_id": f"o{i}", "failure": None} for i in range(n)],
    }


class TestStore:
    def test_round_trip_one_line_per_placement(self, tmp_path):
        store = TrialStore(tmp_path)
        store.append(_record("k1", "r1", 3))
        store.append(_record("k2", "r2", 2))
        lines = (tmp_path / PLACEMENTS).read_text().splitlines()
        assert len(lines) == 5 and json.loads(lines[3]) == {
            "key": "k2",
            "run_id": "r2",
            "configuration": "Optimized",
            "seed": 0,
            "k": 0,
            "object_id": "o0",
            "failure": None,
        }
        loaded = {r["key"]: r for r in store.load()}
        assert [p["object_id"] for p in loaded["k1"]["placements"]] == ["o0", "o1", "o2"]
        assert store.finished_keys() == {"k1", "k2"}

    def test_an_interrupted_trial_is_not_finished_and_its_placements_are_dropped(self, tmp_path):
        store = TrialStore(tmp_path)
        with (tmp_path / PLACEMENTS).open("w") as f:  # a trial killed after two placements
            for k in range(2):
                f.write(json.dumps({"key": "k1", "run_id": "dead", "k": k, "object_id": "x", "failure": None}) + "\n")
        with (tmp_path / TRIALS).open("w") as f:
            f.write('{"key": "k9", "run_id": "cut sho')  # a line cut short
        assert store.finished_keys() == set() and store.load() == []
        store.append(_record("k1", "r1", 1))
        (only,) = store.load()
        assert only["run_id"] == "r1" and [p["object_id"] for p in only["placements"]] == ["o0"]
