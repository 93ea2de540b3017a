import json
import re
import socket
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from core.sequencing import user_order


def test_pack_unknown_id_lists_the_known_ones(capsys):
    assert main(["pack", "--order", "support,teapot"]) == 2
    err = capsys.readouterr().err
    assert "teapot" in err and "support, vase_1, vase_2, duck_1" in err


def test_every_command_takes_config_after_its_name_as_well(tmp_path, capsys):
    # `pack --config my.yaml` was refused: "unrecognized arguments: --config"
    bad = tmp_path / "my.yaml"
    bad.write_text("cma:\n  popsize: 8\n")
    for argv in (
        ["pack", "--config", str(bad), "--order", "support"],
        ["catalog", "show", "--config", str(bad), "core/objects/ycb/catalog.yaml"],
        ["db", "prune", "--older-than", "1", "--config", str(bad)],
        ["bench", "planner", "--config", str(bad)],
    ):
        assert main(argv) == 2, argv
        assert "config key 'cma.popsize': unknown key; did you mean 'population'?" in capsys.readouterr().err, argv


def test_a_sequence_on_your_own_catalog_packs_all_of_it_in_its_own_order(tmp_path, capsys, ycb):
    # `pack --catalog mine.yaml --sequence optimized` asked the printed set's ids of it and failed
    out = tmp_path / "run.json"
    catalog = "core/objects/ycb/catalog.yaml"
    assert main(["pack", "--catalog", catalog, "--sequence", "random1", "--planner", "hm-low", "--json", str(out)]) == 0
    packed = [p["object_id"] for p in json.loads(out.read_text())["placements"]]
    assert packed == list(user_order(ycb, "random1")) and sorted(packed) == sorted(ycb.ids)
    capsys.readouterr()
    assert main(["pack", "--catalog", catalog, "--order", "mug,teapot"]) == 2
    assert f"{catalog}: unknown object id(s) teapot; known ids: mug" in capsys.readouterr().err


def test_pack_writes_json_and_png(tmp_path, capsys, printed, config):
    out_json, out_png = tmp_path / "run.json", tmp_path / "run.png"
    rc = main(["pack", "--order", "support,l_1", "--planner", "hm-low", "--json", str(out_json), "--png", str(out_png)])
    assert rc == 0
    doc = json.loads(out_json.read_text())
    s = doc["summary"]
    assert [(p["object_id"], p["feasible"], p["failure"]) for p in doc["placements"]] == [
        ("support", True, None),
        ("l_1", True, None),
    ]
    assert s["objects_total"] == 2 and s["objects_packed"] == 2 and len(s["planner_seconds"]) == 2
    assert s["utilization"] == pytest.approx(1.0)  # of the order's own volume: both are in
    volume = printed["support"].volume + printed["l_1"].volume
    W, D, _ = config.container.inner  # the planform up to the height limit objects must stay under
    assert s["fill_density"] == pytest.approx(volume / (W * D * config.container.height_limit), rel=1e-6)
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    # the printed table says what the JSON does
    assert f"utilization {100 * s['utilization']:.1f} %   fill density {100 * s['fill_density']:.1f} %" in text
    assert "objects packed 2/2" in text and str(out_png) in text
    # each row says where the part's box centre ended, inside the container (not its mesh origin)
    for p in doc["placements"]:
        T = np.asarray(p["T_ws_obj"])
        centre = T[:3, :3] @ printed[p["object_id"]].mesh.bounds.mean(axis=0) + T[:3, 3]
        row = next(line for line in text.splitlines() if line.startswith(p["object_id"] + " "))
        assert f"centre(mm) {[round(v * 1000) for v in centre]}" in row
        assert 0 < centre[0] < W and 0 < centre[1] < D


@pytest.mark.parametrize(
    ("option", "where", "message"),
    [
        ("--json", "file/run.json", r"--json .*file/run\.json: cannot make its folder"),
        ("--png", "run.pgn", r"--png .*run\.pgn: no picture format '\.pgn'; use one of .*png"),
        ("--json", ".", r"--json .*: is a directory"),
    ],
)
def test_an_output_that_cannot_be_written_is_refused_before_the_episode(tmp_path, capsys, option, where, message):
    (tmp_path / "file").write_text("a file where a folder would go")
    target = str(tmp_path / where)
    assert main(["pack", "--order", "support", "--planner", "hm-low", option, target]) == 2
    captured = capsys.readouterr()
    assert re.search(message, captured.err), captured.err
    assert "packing" not in captured.out  # nothing ran


def test_a_station_fault_still_writes_the_record_and_the_picture(tmp_path, capsys, monkeypatch, sim_config):
    # it returned before writing either: the placements made before the fault were lost
    from robot.episode import PhysicsEpisode
    from robot.loop import StationFault

    perceive = PhysicsEpisode.perceive

    def blind_after_the_first(self, k):
        if k == 1:
            raise StationFault("camera d415 returned no frame within 2.0 s")
        return perceive(self, k)

    monkeypatch.setattr(PhysicsEpisode, "perceive", blind_after_the_first)
    out_json, out_png = tmp_path / "run.json", tmp_path / "picture"
    cached = tmp_path / "cached.yaml"  # the session's simulator cache, not the user's ~/.cache
    cached.write_text(f"sim:\n  cache_dir: {json.dumps(sim_config.sim.cache_dir)}\n")
    argv = ["--config", str(cached), "pack", "--order", "l_1,duck_1", "--mode", "sim", "--perception", "oracle"]
    argv += ["--json", str(out_json)]
    assert main([*argv, "--png", str(out_png)]) == 1
    doc = json.loads(out_json.read_text())
    assert doc["summary"]["station_fault"] == "camera d415 returned no frame within 2.0 s"
    assert [p["object_id"] for p in doc["placements"]] == ["l_1"] and doc["placements"][0]["placed"]
    captured = capsys.readouterr()
    assert "station fault: camera d415" in captured.err
    assert "failures none before the station fault" in captured.out  # it read "failures none"
    # matplotlib added the suffix; the path printed is the file it wrote
    assert (tmp_path / "picture.png").read_bytes()[:4] == b"\x89PNG" and f"picture: {out_png}.png" in captured.out


def test_pack_refuses_an_order_naming_an_object_twice(capsys):
    assert main(["pack", "--order", "duck_1,l_1,duck_1", "--planner", "hm-low"]) == 2
    assert "object id(s) duck_1 repeated in the order" in capsys.readouterr().err


def test_pack_refuses_an_empty_order_and_sim_options_in_a_kinematic_episode(capsys):
    assert main(["pack", "--order", ",", "--planner", "hm-low"]) == 2
    assert "--order names no object" in capsys.readouterr().err
    # an empty item is a typo that would drop an id: refused, as the benches' lists are
    assert main(["pack", "--order", "support,,l_1"]) == 2
    assert "--order: 'support,,l_1' has an empty item: give each object id once, comma-separated" in (
        capsys.readouterr().err
    )
    assert main(["pack", "--order", "support", "--planner", "hm-low", "--perception", "oracle", "--gui"]) == 2
    assert "--perception and --gui only act(s) with --mode sim" in capsys.readouterr().err


def test_benchmarks_load_the_catalog_their_sequences_name(capsys, config):
    from argparse import Namespace

    from cli.main import _catalog

    assert "mug" in _catalog(Namespace(catalog=None), config, ["ycb"]).ids  # YCB's own set, as pack does
    assert main(["bench", "planner", "--sequences", "optimized,ycb", "--seeds", "0"]) == 2
    assert "sequences optimized, ycb need two catalogs" in capsys.readouterr().err


def test_the_planner_benchmark_packs_a_users_catalog_whole_in_the_sequences_order(tmp_path, capsys):
    # as `pack` and `bench paper` do: three boxes none of whose ids is the printed set's, which
    # were refused before ("sequence optimized: unknown object id(s) ...")
    from trimesh.creation import box

    (tmp_path / "meshes").mkdir()
    entries = []
    for name, size in (("crate", (0.09, 0.06, 0.05)), ("brick", (0.07, 0.05, 0.04)), ("cube", (0.05, 0.05, 0.05))):
        box(size).apply_translation((0, 0, size[2] / 2)).export(tmp_path / "meshes" / f"{name}.stl")
        entries.append(f"  - {{id: {name}, mesh: meshes/{name}.stl, mass: 0.1, friction: 0.5}}")
    (tmp_path / "catalog.yaml").write_text("objects:\n" + "\n".join(entries) + "\n")
    out = tmp_path / "bench.json"
    args = ["bench", "planner", "--catalog", str(tmp_path / "catalog.yaml"), "--sequences", "random1"]
    assert main([*args, "--seeds", "0", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert len(rows) >= 6 and all(r["objects_total"] == 3 and r["placements"] == 3 for r in rows)
    cma = next(r for r in rows if r["planner"] == "cma" and r["ablation"] == "A0")
    assert cma["utilization"] == pytest.approx(1.0)  # three small boxes fit the container


def test_bench_paper_refuses_an_out_it_cannot_use(tmp_path, capsys):
    assert main(["bench", "paper", "--report-only", "--out", str(tmp_path / "typo")]) == 2
    assert "no such folder; nothing to report" in capsys.readouterr().err
    assert not (tmp_path / "typo").exists()  # not made by asking for its report
    (tmp_path / "empty").mkdir()  # a folder with no trials wrote an empty report and exited 0
    assert main(["bench", "paper", "--report-only", "--out", str(tmp_path / "empty")]) == 2
    assert "no trials under" in capsys.readouterr().err and not (tmp_path / "empty" / "REPORT.md").exists()
    (tmp_path / "file").write_text("")
    assert main(["bench", "paper", "--quick", "--out", str(tmp_path / "file" / "x")]) == 2
    assert "cannot make the folder" in capsys.readouterr().err


def test_bench_paper_refuses_an_out_it_cannot_append_to_before_planning(tmp_path, capsys, monkeypatch):
    # it planned, ran the first trial (85 s) and then died of a raw PermissionError on the append
    import bench.paper

    def planned(*args, **kwargs):
        raise AssertionError("planned trials for an --out it cannot write")

    monkeypatch.setattr(bench.paper, "paper_trials", planned)
    out = tmp_path / "p"
    (out / "trials.jsonl").mkdir(parents=True)  # unwritable as a file, for root as well
    assert main(["bench", "paper", "--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --out {out}: cannot write {out / 'trials.jsonl'} (Is a directory)"), err


def test_bench_paper_writes_an_untracked_folder_by_default():
    # the default was the committed reports/paper: the README's command overwrote the published
    # report and appended to its tracked JSON lines
    import subprocess

    from cli.main import build_parser

    out = build_parser().parse_args(["bench", "paper"]).out
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    tracked = subprocess.run(["git", "-C", str(root), "ls-files", out], capture_output=True, text=True, check=True)
    assert tracked.stdout == ""
    ignored = subprocess.run(["git", "-C", str(root), "check-ignore", "-q", f"{out}/trials.jsonl"])
    assert ignored.returncode == 0


def test_bench_paper_refuses_flags_it_would_ignore(tmp_path, capsys):
    # --report-only took --quick, --catalog (even one that does not exist), --perception; --quick dropped --trials
    (tmp_path / "p").mkdir()
    argv = ["bench", "paper", "--report-only", "--quick", "--catalog", "/nonexistent.yaml"]
    assert main([*argv, "--out", str(tmp_path / "p")]) == 2
    assert "--report-only runs nothing, so --quick, --catalog would be ignored" in capsys.readouterr().err
    assert main(["bench", "paper", "--quick", "--trials", "3", "--out", str(tmp_path / "q")]) == 2
    assert "--quick runs one trial of each of its three configurations: drop --trials" in capsys.readouterr().err
    assert not (tmp_path / "q").exists()


def test_catalog_show(capsys):
    assert main(["catalog", "show", "core/objects/ycb/catalog.yaml"]) == 0
    out = capsys.readouterr().out
    assert "tomato_soup_can" in out and "generated" in out and "% of the container" in out
    # the mug's row: 118 g and friction 0.6, as its catalog entry gives them
    mug = next(line for line in out.splitlines() if line.startswith("mug "))
    assert mug.split()[7:9] == ["118", "0.60"], mug
    # the banana's grasp comes down as it rests on its arc, 12 deg off its mesh's z; the mug's straight
    banana = next(line for line in out.splitlines() if line.startswith("banana "))
    assert float(banana.split()[-1]) == pytest.approx(12.3, abs=1.0) and mug.split()[-1] == "0.0"


def test_pack_says_which_placements_were_planned_without_the_stability_rule(tmp_path, capsys):
    strict = tmp_path / "strict.yaml"
    strict.write_text("objective:\n  stability_margin: 0.5\n")  # a margin no pose meets
    out = tmp_path / "run.json"
    assert main(["--config", str(strict), "pack", "--order", "l_1", "--planner", "hm-low", "--json", str(out)]) == 0
    (line,) = [t for t in capsys.readouterr().out.splitlines() if t.startswith("l_1 ")]
    assert "placed, stability relaxed" in line
    assert json.loads(out.read_text())["placements"][0]["stability_relaxed"] is True
    assert main(["pack", "--order", "l_1", "--planner", "hm-low"]) == 0
    (line,) = [t for t in capsys.readouterr().out.splitlines() if t.startswith("l_1 ")]
    assert "placed" in line and "relaxed" not in line


def test_bad_config_is_reported_with_its_key(tmp_path, capsys):
    bad = tmp_path / "c.yaml"
    bad.write_text("cma:\n  population: 2\n")
    assert main(["--config", str(bad), "catalog", "show", "core/objects/ycb/catalog.yaml"]) == 2
    assert "cma.population" in capsys.readouterr().err


def test_pack_in_sim_mode_refuses_an_unknown_object_before_any_motion(capsys):
    from cli.main import main

    assert main(["pack", "--mode", "sim", "--order", "support,teapot"]) == 2
    err = capsys.readouterr().err
    assert "unknown object id(s) teapot; known ids: support" in err


def test_check_hardware_names_every_device_that_does_not_answer(tmp_path, capsys):
    import time

    config = tmp_path / "loopback.yaml"
    config.write_text(
        "hardware:\n"
        "  panda: {host: 127.0.0.1}\n"
        "  ft: {host: 127.0.0.1, timeout: 0.5}\n"
        "  cameras: [{name: d415, serial: '111111111111'}]\n"
    )
    t0 = time.monotonic()
    assert main(["--config", str(config), "check-hardware"]) == 1
    assert time.monotonic() - t0 < 10
    out = capsys.readouterr().out
    assert "panda          UNREACHABLE" in out and "Connection to FCI refused" in out
    assert "wrist F/T      UNREACHABLE" in out and "127.0.0.1:49152 is unreachable" in out
    assert "camera d415    UNREACHABLE" in out and "serial 111111111111 is not connected" in out
    assert "0 of 4 devices answer; check panda, gripper, wrist F/T, camera d415" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["pack", "--sequence", "optimized", "--seed", "-1"], "argument --seed: -1 is below the least allowed, 0"),
        (["pack", "--sequence", "optimized", "--seed", "1.5"], "argument --seed: '1.5' is not a whole number"),
        (["bench", "sim", "--seeds", "0,a"], "argument --seeds: seed 'a': 'a' is not a whole number"),
        (["bench", "planner", "--seeds", ","], "argument --seeds: no seeds given"),
        (
            ["bench", "sim", "--ablations", "A0,A9"],
            "argument --ablations: unknown ablation A9; choose from A0, A1, A2, A3",
        ),
        (["bench", "planner", "--sequences", "optimized,zigzag"], "unknown sequence zigzag; choose from optimized"),
        # an empty item or a repeat was dropped or counted twice (one deterministic episode as three)
        (["bench", "sim", "--seeds", "0,,1"], "argument --seeds: '0,,1' has an empty item"),
        (["bench", "planner", "--seeds", "0,1,"], "argument --seeds: '0,1,' has an empty item"),
        (["bench", "sim", "--seeds", "0,0,0"], "argument --seeds: seed(s) 0 given more than once"),
        (["bench", "planner", "--seeds", "1,2,01"], "argument --seeds: seed(s) 1 given more than once"),
        (["bench", "sim", "--ablations", "A0,A0"], "argument --ablations: ablation(s) A0 given more than once"),
        (["bench", "sim", "--ablations", "A0,,A2"], "argument --ablations: 'A0,,A2' has an empty item"),
        (
            ["bench", "planner", "--sequences", "optimized,random1,optimized"],
            "argument --sequences: sequence(s) optimized given more than once",
        ),
        (["bench", "paper", "--trials", "0"], "argument --trials: 0 is below the least allowed, 1"),
        (["bench", "paper", "--workers", "0"], "argument --workers: 0 is below the least allowed, 1"),
        (["bench", "perception", "--trials", "1"], "argument --trials: 1 is below the least allowed, 2"),
        (["bench", "perception", "--flying-pixels", "1.5"], "argument --flying-pixels: 1.5 is not a fraction between"),
        (["bench", "perception", "--flying-pixels", "nan"], "argument --flying-pixels: nan is not a fraction between"),
        (["bench", "perception", "--flying-pixels", "half"], "argument --flying-pixels: 'half' is not a number"),
        (["bench", "console", "--interval", "nan"], "argument --interval: nan is not positive"),
        (["serve", "--port", "70000"], "argument --port: 70000 is not a TCP port (0-65535)"),
    ],
)
def test_a_bad_argument_stops_the_command_before_it_starts_and_names_the_option(argv, message, capsys):
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    assert stopped.value.code == 2
    assert message in capsys.readouterr().err


def test_a_seed_past_32_bits_plans_and_is_refused_nowhere(capsys):
    # cmaes' generator takes seeds below 2**32 and the planner derives seed * 1000 * 101 from it
    assert main(["pack", "--order", "support", "--seed", str(2**40)]) == 0
    out = capsys.readouterr().out
    assert "support          placed" in out and "objects packed 1/1" in out


def test_serve_on_a_port_in_use_says_so_before_announcing_a_console(capsys):
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        assert main(["serve", "--port", str(port)]) == 2
    captured = capsys.readouterr()
    assert f"error: cannot serve on 127.0.0.1:{port}: Address already in use" in captured.err
    assert "densepack console" not in captured.out


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("notaurl", "Could not parse SQLAlchemy URL"),
        ("postgresql://densepack@127.0.0.1:1/orders", "No module named"),  # its driver is not installed
    ],
)
def test_serve_on_a_database_it_cannot_open_names_the_key(tmp_path, capsys, url, message):
    # a traceback from SQLAlchemy before
    config = tmp_path / "c.yaml"
    config.write_text(f"server:\n  db_url: {url}\n  viewer_port: null\n")
    assert main(["--config", str(config), "serve", "--port", "0"]) == 2
    captured = capsys.readouterr()
    assert f"error: cannot open the database '{url}' (server.db_url): " in captured.err and message in captured.err
    assert "densepack console" not in captured.out


def test_db_prune_says_what_it_removed_and_refuses_a_database_that_is_not_there(tmp_path, capsys):
    from server.db import Store

    db = tmp_path / "orders.db"
    store = Store(f"sqlite:///{db}")
    order = store.add_order(["l_1"], "given", "auto")
    assert store.claim(order.id)
    store.record_event(order.id, {"type": "plan", "k": 0, "feasible": True, "plan": {"score": 0.5}})
    store.record_event(order.id, {"type": "state", "from": "verifying", "to": "done"}, summary={"n": 1})
    store.engine.dispose()
    config = tmp_path / "console.yaml"
    config.write_text(f"server:\n  db_url: sqlite:///{db}\n")
    assert main(["--config", str(config), "db", "prune", "--older-than", "1"]) == 0
    assert capsys.readouterr().out.startswith("0 orders finished before ")  # it ended just now
    assert main(["--config", str(config), "db", "prune", "--older-than", "0", "--vacuum"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("1 order finished before ") and "2 events and 1 plan removed" in out
    assert f"{db} is " in out and "--vacuum" not in out
    assert Store(f"sqlite:///{db}").order(order.id).summary == {"n": 1}
    config.write_text(f"server:\n  db_url: sqlite:///{tmp_path / 'typo.db'}\n")
    assert main(["--config", str(config), "db", "prune", "--older-than", "30"]) == 2
    assert f"there is no database at {tmp_path / 'typo.db'} (server.db_url)" in capsys.readouterr().err
    assert not (tmp_path / "typo.db").exists()  # none was made
    with pytest.raises(SystemExit):
        main(["db", "prune", "--older-than", "nan"])
    assert "nan days is not between 0 and a million" in capsys.readouterr().err
    # a file an older console holds (a revision behind) is refused, not migrated under it
    import sqlite3

    with sqlite3.connect(db) as c:
        c.execute("UPDATE alembic_version SET version_num = '0001'")
    config.write_text(f"server:\n  db_url: sqlite:///{db}\n")
    assert main(["--config", str(config), "db", "prune", "--older-than", "0"]) == 2
    assert "its schema is at revision 0001 and this densepack's at 0002" in capsys.readouterr().err
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT version_num FROM alembic_version").fetchall() == [("0001",)]


def test_serve_names_the_setting_of_a_catalog_it_cannot_find(tmp_path, capsys, monkeypatch):
    config = tmp_path / "console.yaml"
    config.write_text(f"server:\n  catalog: parts.yaml\n  db_url: sqlite:///{tmp_path / 'orders.db'}\n")
    monkeypatch.chdir("/")
    assert main(["--config", str(config), "serve", "--port", "0", "--viewer-port", "0"]) == 2
    assert f"error: server.catalog: catalog file not found: {tmp_path / 'parts.yaml'}" in capsys.readouterr().err


def test_a_catalog_warning_prints_as_one_line_without_pythons_source_line(tmp_path):
    import subprocess
    import sys

    from trimesh.creation import box

    (tmp_path / "meshes").mkdir()
    m = box((0.05, 0.05, 0.05))
    m.update_faces(np.arange(len(m.faces)) != 0)  # knock a triangle out: not watertight
    m.export(tmp_path / "meshes" / "open.stl")
    (tmp_path / "catalog.yaml").write_text(
        "objects:\n  - {id: open, mesh: meshes/open.stl, mass: 0.1, friction: 0.5}\n"
    )
    done = subprocess.run(
        [sys.executable, "-m", "cli.main", "catalog", "show", str(tmp_path / "catalog.yaml")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if "pybullet build time" not in line]
    assert len(lines) == 1 and lines[0].startswith("warning: ") and "open" in lines[0] and "not watertight" in lines[0]
