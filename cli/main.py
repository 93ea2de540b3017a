"""The `densepack` command: thin wrappers over core and bench."""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from core.catalog import CatalogError, CatalogWarning, catalog_summary, load_catalog
from core.choices import ABLATIONS, PLANNERS
from core.config import ConfigError, DensepackConfig, load_config
from core.geometry import transform_points
from core.sequencing import SEQUENCES, sequence_order

OBJECTS = Path(__file__).resolve().parents[1] / "core" / "objects"
PRINTED = OBJECTS / "printed" / "catalog.yaml"
YCB = OBJECTS / "ycb" / "catalog.yaml"


# -- argument types: a bad value stops argparse with a message naming the option and the value ----


def _int_at_least(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below the least allowed, {minimum}")
        return value

    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"{text} is not positive")
    return value


def _days(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of days") from None
    if not 0 <= value < 1e6:  # also refuses nan and inf
        raise argparse.ArgumentTypeError(f"{text} days is not between 0 and a million")
    return value


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= value <= 1:  # also refuses nan
        raise argparse.ArgumentTypeError(f"{text} is not a fraction between 0 and 1")
    return value


def _port(text: str) -> int:
    value = _int_at_least(0)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a TCP port (0-65535)")
    return value


#: seeds are any non-negative integers (the planner folds its derived seeds into 32 bits)
_seed = _int_at_least(0)


def _list_items(text: str, what: str) -> list[str]:
    """The stripped items of a comma-separated option list; an empty item ("0,,1", a trailing
    comma) is refused, as a typo that would silently drop an item. All empty: no items."""
    items = [t.strip() for t in text.split(",")]
    if not any(items):
        return []
    if not all(items):
        raise argparse.ArgumentTypeError(f"{text!r} has an empty item: give each {what} once, comma-separated")
    return items


def _no_repeats(values: Iterable[Any], what: str) -> None:
    """Refuse a list naming one value twice: a repeated seed averages one deterministic episode
    as several, a repeated name runs and prints the same rows twice."""
    seen: set[Any] = set()
    repeated: list[str] = []
    for v in values:
        if v in seen and str(v) not in repeated:
            repeated.append(str(v))
        seen.add(v)
    if repeated:
        raise argparse.ArgumentTypeError(f"{what} {', '.join(repeated)} given more than once")


def _seed_list(text: str) -> tuple[int, ...]:
    items = _list_items(text, "seed")
    if not items:
        raise argparse.ArgumentTypeError("no seeds given")
    seeds = []
    for t in items:
        try:
            seeds.append(_seed(t))
        except argparse.ArgumentTypeError as err:
            raise argparse.ArgumentTypeError(f"seed {t!r}: {err}") from None
    _no_repeats(seeds, "seed(s)")
    return tuple(seeds)


def _names_from(allowed: Iterable[str], what: str) -> Callable[[str], tuple[str, ...]]:
    known = tuple(allowed)

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(_list_items(text, what))
        unknown = [n for n in names if n not in known]
        if unknown or not names:
            given = ", ".join(unknown) if unknown else "none"
            raise argparse.ArgumentTypeError(f"unknown {what} {given}; choose from {', '.join(known)}")
        _no_repeats(names, f"{what}(s)")
        return names

    return parse


class CatalogChoiceError(ValueError):
    """Sequences or an order the catalog cannot serve: the CLI says so and exits 2."""


class UsageError(ValueError):
    """Options that do not go together, or say nothing to do: the CLI says so and exits 2."""


def _catalog(args: argparse.Namespace, config, sequences: Iterable[str] = ()):
    """`--catalog`, or the shipped set the sequences name (YCB's, or the printed one's)."""
    sequences = tuple(sequences)
    if args.catalog:
        return load_catalog(args.catalog, config)
    sets = {YCB if seq == "ycb" else PRINTED for seq in sequences}
    if len(sets) > 1:
        raise CatalogChoiceError(
            f"sequences {', '.join(sequences)} need two catalogs (ycb the YCB set, the others the printed one): "
            "run them apart, or give one --catalog holding all their ids"
        )
    return load_catalog(sets.pop() if sets else PRINTED, config)


def _check_order(catalog, order: Iterable[str], where: str = "") -> None:
    """Refuse an order the catalog cannot serve (unknown or repeated ids) before any work."""
    problem = catalog.order_problem(list(order))
    if problem is not None:
        raise CatalogChoiceError(f"{where}{problem}")


def _with_perception(config: DensepackConfig, source: str | None) -> DensepackConfig:
    """`--perception cameras|oracle` overrides `perception.source` of the config."""
    if source is None:
        return config
    return config.model_copy(update={"perception": config.perception.model_copy(update={"source": source})})


def cmd_pack(args: argparse.Namespace) -> int:
    from bench.figures import render_packing
    from core.episode import run_episode

    config = _with_perception(load_config(args.config), args.perception)
    if args.seed is None:
        args.seed = config.cma.seed
    if args.gui:
        config = config.model_copy(update={"sim": config.sim.model_copy(update={"gui": True})})
    if args.mode != "sim" and (args.gui or args.perception):
        given = " and ".join(o for o, on in (("--perception", args.perception), ("--gui", args.gui)) if on)
        raise UsageError(f"{given} only act(s) with --mode sim (a kinematic episode has no cameras or window)")
    catalog = _catalog(args, config, [args.sequence] if args.sequence else [])
    try:  # an empty item ("support,,l_1") is refused as the other lists' are: a typo that drops an id
        # a sequence on your own catalog is its own order over all of it, as in `bench paper`
        order = list(sequence_order(catalog, args.sequence)) if args.sequence else _list_items(args.order, "object id")
    except argparse.ArgumentTypeError as err:
        raise UsageError(f"--order: {err}") from None
    if not order:
        raise UsageError("--order names no object (give catalog ids, e.g. --order support,l_1)")
    # which catalog was asked: pack reads --catalog, not server.catalog
    _check_order(catalog, order, f"{catalog.path}{'' if args.catalog else ' (the default; yours: --catalog)'}: ")

    def show(p) -> None:
        status = "placed" if p.placed else f"FAILED ({p.failure})"
        if p.stability_relaxed:  # no pose passed the stability rule: planned without it
            status += ", stability relaxed"
        pushes = ", ".join(f"{q['axis']}: {q['reason']} {q['distance'] * 1000:.0f} mm" for q in p.pushes)
        executed = f"  exec {p.execution_seconds:5.1f} s" if args.mode == "sim" else ""
        # where the part is, its bounding box's centre: its mesh frame's origin may lie off it
        # (a CAD export's), and read as outside the container when the part is inside
        centre = transform_points(np.asarray(p.T_ws_obj), catalog[p.object_id].mesh.bounds.mean(axis=0)[None])[0]
        print(
            f"{p.object_id:<16} {status:<30} centre(mm) {[round(v * 1000) for v in centre]!s:<16} "
            f"plan {p.planner_seconds:5.2f} s{executed}  gens {p.generations:3d}  {pushes}",
            flush=True,
        )
        if p.detail:
            print(f"{'':<16} {p.detail}", flush=True)

    print(
        f"packing {len(order)} objects, {args.mode} mode, planner {args.planner}, ablation {args.ablation}, "
        f"seed {args.seed}"
    )
    options = dict(planner=args.planner, ablation=args.ablation, seed=args.seed, on_placement=show)
    if args.mode == "sim":
        from server.headless import run_physics_episode

        result = run_physics_episode(catalog, order, config, **options)
    else:
        result = run_episode(catalog, order, config, **options)
    s = result.summary
    print(
        f"\nutilization {100 * s['utilization']:.1f} %   fill density {100 * s['fill_density']:.1f} %   "
        f"objects packed {s['objects_packed']}/{s['objects_total']}   "
        f"planner s/object median {s['planner_seconds_median']:.2f} max {s['planner_seconds_max']:.2f}"
    )
    if args.mode == "sim":
        # a station fault ends the episode: "failures none" read as if every object had been placed
        failures = s["failures"] or ("none before the station fault" if s.get("station_fault") else "none")
        print(
            f"end-to-end success {s['end_to_end_success']}   execution s/object median "
            f"{s['execution_seconds_median']:.1f}   simulated {s['sim_seconds_total']:.0f} s at "
            f"{s['real_time_factor']:.1f}x real time   failures {failures}\n"
            f"perception {s['perception']}: perceive s/object median {s['perception_seconds_median']:.2f}"
        )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result.to_json(), indent=2))
        print(f"json: {args.json}")
    if args.png:
        title = (
            f"{args.sequence or 'order'} / {args.planner} / {args.ablation}: utilization {100 * s['utilization']:.1f} %"
        )
        print(f"picture: {render_packing(catalog, result.final_poses, config, args.png, title)}")
    if s.get("station_fault"):  # after the record is written: a fault is when it matters most
        print(f"station fault: {s['station_fault']}", file=sys.stderr)
        return 1
    return 0


def cmd_catalog_show(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    catalog = load_catalog(args.path, config)
    # mass and friction too: they are what pybullet reads, and a catalog's author checks them here
    print(
        f"{'id':<18} {'extents (mm)':<22} {'volume cm3':>10} {'mass g':>7} {'friction':>8} {'grasp':>10} "
        f"{'tcp xyz (mm)':<24} {'jaw mm':>7} {'tilt deg':>8}"
    )
    rows = catalog_summary(catalog)
    for r in rows:
        ext = " x ".join(f"{e:.0f}" for e in r["extents_mm"])
        xyz = ", ".join(f"{v:.1f}" for v in r["grasp_xyz_mm"])
        print(
            f"{r['id']:<18} {ext:<22} {r['volume_cm3']:>10.1f} {1000 * r['mass_kg']:>7.0f} {r['friction']:>8.2f} "
            f"{r['grasp']:>10} {xyz:<24} {r['jaw_width_mm']:>7.1f} {r['grasp_tilt_deg']:>8.1f}"
        )
    W, D, H = config.container.inner
    total = sum(o.volume for o in catalog.objects.values())
    boxes = sum(float(o.extents.prod()) for o in catalog.objects.values())
    print(
        f"\n{len(rows)} objects; volume {total * 1e6:.0f} cm3; bounding boxes {boxes * 1e6:.0f} cm3 = "
        f"{100 * boxes / (W * D * H):.0f} % of the container's {W * D * H * 1e6:.0f} cm3"
    )
    return 0


def cmd_bench_planner(args: argparse.Namespace) -> int:
    from bench.planner_bench import CONFIGS, HEADER, OTHER_START, OTHER_Z, PAPER_CMA, run_planner_bench

    config = load_config(args.config)
    catalog = _catalog(args, config, args.sequences)
    extra = ((OTHER_Z, args.other_z), (OTHER_START, args.other_start), (PAPER_CMA, args.paper_cma))
    configs = (*CONFIGS, *(row for row, wanted in extra if wanted))
    print(HEADER)
    run_planner_bench(catalog, config, args.sequences, configs, seeds=args.seeds, json_path=args.json)
    return 0


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from bench.sim_bench import HEADER, run_sim_bench

    config = _with_perception(load_config(args.config), args.perception)
    catalog = _catalog(args, config, [args.sequence])
    print(HEADER)
    run_sim_bench(
        catalog,
        config,
        sequence=args.sequence,
        ablations=args.ablations,
        seeds=args.seeds,
        json_path=args.json,
    )
    return 0


def cmd_bench_console(args: argparse.Namespace) -> int:
    from bench.console_bench import run_console_bench

    result = run_console_bench(
        api_clients=args.api_clients,
        ws_clients=args.ws_clients,
        interval=args.interval,
        max_seconds=args.max_seconds,
        json_path=args.json,
    )
    return 0 if result["error_count"] == 0 else 1


def cmd_bench_perception(args: argparse.Namespace) -> int:
    from bench.perception_bench import run_perception_bench

    config = load_config(args.config)
    if args.flying_pixels is not None:
        cameras = [c.model_copy(update={"flying_pixel_rate": args.flying_pixels}) for c in config.sim.cameras]
        config = config.model_copy(update={"sim": config.sim.model_copy(update={"cameras": cameras})})
    catalogs = {name: load_catalog(path, config) for name, path in (("printed", PRINTED), ("ycb", YCB))}
    run_perception_bench(catalogs, config, trials=args.trials, seed=args.seed, json_path=args.json)
    return 0


def cmd_bench_paper(args: argparse.Namespace) -> int:
    import shlex

    from bench.paper import ReportError, build_report, paper_trials, run_paper
    from bench.paper_plan import code_version
    from bench.paper_store import INVOCATIONS, PLACEMENTS, TRIALS

    config = _with_perception(load_config(args.config), args.perception)
    out = Path(args.out)
    given = [
        flag
        for flag, value in (
            ("--trials", args.trials),
            ("--quick", args.quick or None),
            ("--catalog", args.catalog),
            ("--workers", args.workers),
            ("--ray", args.ray),
            ("--perception", args.perception),
        )
        if value is not None
    ]
    if args.report_only and given:
        raise UsageError(
            f"--report-only runs nothing, so {', '.join(given)} would be ignored: drop it or --report-only"
        )
    if args.quick and args.trials is not None:
        raise UsageError("--quick runs one trial of each of its three configurations: drop --trials or --quick")
    if args.report_only:
        if not out.is_dir():
            raise OutputError(f"--out {out}: no such folder; nothing to report")
        try:
            build_report(out, config)
        except ReportError as err:
            raise UsageError(str(err)) from None
        return 0
    # before any write: the run's own appends (to a tracked --out) would read as "+changes"
    code = code_version()
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"--out {out}: cannot make the folder ({err.strerror})") from None
    for name in (TRIALS, PLACEMENTS, INVOCATIONS):  # found now, not after the first trial's minute
        try:
            with (out / name).open("a"):
                pass
        except OSError as err:
            raise OutputError(f"--out {out}: cannot write {out / name} ({err.strerror or err})") from None
    # the user's set takes the printed-like set's place; the YCB table is left out
    paths = {"printed": Path(args.catalog)} if args.catalog else {"printed": PRINTED, "ycb": YCB}
    catalogs = {k: load_catalog(p, config) for k, p in paths.items()}
    trials = paper_trials(config, catalogs, trials=args.trials or 5, quick=args.quick)
    workers = args.workers or os.cpu_count() or 1
    command = "densepack " + shlex.join(sys.argv[1:] if args.argv is None else args.argv)
    report = run_paper(
        trials, config, out, workers=workers, ray_address=args.ray, command=command, quick=args.quick, code=code
    )
    build_report(out, config, keys={t.key for t in trials})
    return 1 if report.failed else 0


def cmd_serve(args: argparse.Namespace) -> int:
    from server.serve import Console, ServeError, database_url, serve

    config = load_config(args.config)
    catalog = str(Path(args.catalog).resolve()) if args.catalog else None
    given = (("host", args.host), ("port", args.port), ("viewer_port", args.viewer_port), ("catalog", catalog))
    updates = {k: v for k, v in given if v is not None}
    config = config.model_copy(update={"server": config.server.model_copy(update=updates)})
    s = config.server
    host = "127.0.0.1" if s.host in ("0.0.0.0", "::") else s.host

    def ready(console: Console, port: int) -> None:
        view = f"http://{host}:{console.view.port}" if console.view else "off"
        print(
            f"densepack console: http://{host}:{port}/   (3D view {view}, API docs http://{host}:{port}/docs, "
            f"database {database_url(config)})",
            flush=True,
        )

    try:
        serve(config, on_ready=ready)
    except ServeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def cmd_db_prune(args: argparse.Namespace) -> int:
    from server.serve import ServeError, prune_store

    config = load_config(args.config)
    try:
        print(prune_store(config, args.older_than, whole_orders=args.orders, vacuum=args.vacuum))
    except ServeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def cmd_check_hardware(args: argparse.Namespace) -> int:
    from robot.real.check import check_hardware

    config = load_config(args.config)
    checks = check_hardware(config)
    for c in checks:
        print(f"{c.device:<14} {'ok' if c.ok else 'UNREACHABLE':<12} {c.seconds:4.1f} s  {c.detail}", flush=True)
    failed = [c.device for c in checks if not c.ok]
    print(
        f"{len(checks) - len(failed)} of {len(checks)} devices answer"
        + (f"; check {', '.join(failed)}" if failed else "")
    )
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="densepack", description="Gripper-aware dense packing of irregular objects")
    p.add_argument("--config", help="YAML config laid over config/default.yaml (it sets only what differs)")
    sub = p.add_subparsers(dest="command", required=True)

    pack = sub.add_parser("pack", help="run a packing episode (kinematic, or in physics with --mode sim)")
    pack.add_argument(
        "--catalog", help="catalog.yaml (default: the printed-like set; the YCB-like set for --sequence ycb)"
    )
    which = pack.add_mutually_exclusive_group(required=True)
    which.add_argument("--sequence", choices=sorted(SEQUENCES))
    which.add_argument("--order", help="comma-separated catalog ids")
    pack.add_argument("--planner", choices=PLANNERS, default="cma")
    pack.add_argument("--ablation", choices=ABLATIONS, default="A0")
    pack.add_argument("--seed", type=_seed, help="the episode's seed (default: the config's cma.seed)")
    pack.add_argument(
        "--mode",
        choices=["kinematic", "sim"],
        default="kinematic",
        help="kinematic: objects go exactly where planned; sim: the pybullet Panda executes each plan",
    )
    pack.add_argument(
        "--perception",
        choices=["cameras", "oracle"],
        help="sim mode: C_k and the staged object from the two RGB-D cameras (the config's default) or ground truth",
    )
    pack.add_argument("--gui", action="store_true", help="sim mode: show the pybullet window")
    pack.add_argument("--json", help="write placements and summary here")
    pack.add_argument("--png", help="write a picture of the final packing here")
    pack.set_defaults(func=cmd_pack)

    cat = sub.add_parser("catalog", help="inspect catalogs")
    cat_sub = cat.add_subparsers(dest="catalog_command", required=True)
    show = cat_sub.add_parser("show", help="print each object's extents, volume and grasp")
    show.add_argument("path")
    show.set_defaults(func=cmd_catalog_show)

    srv = sub.add_parser("serve", help="the station with its REST API (and the console), sim driver by default")
    srv.add_argument("--host", help="bind address (default 127.0.0.1)")
    srv.add_argument("--port", type=_port, help="API port (default 8000)")
    srv.add_argument("--viewer-port", type=_port, help="3D view port (default 8080; 0: any free port)")
    srv.add_argument(
        "--catalog", help="catalog.yaml the orders pick from (default: server.catalog, else the printed-like set)"
    )
    srv.set_defaults(func=cmd_serve)

    db = sub.add_parser("db", help="the order database (server.db_url, DENSEPACK_DB_URL or var/densepack.db)")
    db_sub = db.add_subparsers(dest="db_command", required=True)
    prune = db_sub.add_parser(
        "prune", help="drop the timelines and plans of old finished orders (their summaries and placements stay)"
    )
    prune.add_argument(
        "--older-than", type=_days, required=True, metavar="DAYS", help="orders finished more than DAYS ago"
    )
    prune.add_argument("--orders", action="store_true", help="remove those orders and their placements as well")
    prune.add_argument("--vacuum", action="store_true", help="then give the freed space back to the file system")
    prune.set_defaults(func=cmd_db_prune)

    check = sub.add_parser(
        "check-hardware", help="try the real station's devices (--config config/panda.yaml) and report each"
    )
    check.set_defaults(func=cmd_check_hardware)

    bench = sub.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    planner = bench_sub.add_parser("planner", help="planners and ablations on the paper's sequences")
    planner.add_argument(
        "--catalog",
        help="catalog.yaml (default: the sequences' shipped set; yours is packed whole, in each sequence's own order)",
    )
    planner.add_argument(
        "--sequences",
        type=_names_from(SEQUENCES, "sequence"),
        default=("optimized", "random1", "random2"),
        help="comma-separated sequences",
    )
    planner.add_argument(
        "--seeds", type=_seed_list, default=(0, 1, 2), help="comma-separated seeds; rows are means over them"
    )
    planner.add_argument("--other-z", action="store_true", help="add CMA with the other z grounding rule")
    planner.add_argument(
        "--other-start", action="store_true", help="add CMA with the other restart start (scan or random)"
    )
    planner.add_argument(
        "--paper-cma",
        action="store_true",
        help="add CMA-ES with the paper's exact settings (random starts, patience only, no infeasible retries)",
    )
    planner.add_argument("--json", help="write the rows here")
    planner.set_defaults(func=cmd_bench_planner)
    sim = bench_sub.add_parser("sim", help="episodes in physics: A0 against A2 (no push), per-placement seconds")
    sim.add_argument(
        "--catalog",
        help="catalog.yaml (default: the sequence's shipped set; yours is packed whole, in the sequence's own order)",
    )
    sim.add_argument("--sequence", default="optimized", choices=sorted(SEQUENCES))
    sim.add_argument("--ablations", type=_names_from(ABLATIONS, "ablation"), default=("A0", "A2"))
    sim.add_argument("--seeds", type=_seed_list, default=(0, 1, 2, 3, 4))
    sim.add_argument("--json", help="write the runs and the summary here")
    sim.add_argument("--perception", choices=["cameras", "oracle"], help="override perception.source")
    sim.set_defaults(func=cmd_bench_sim)
    paper = bench_sub.add_parser(
        "paper",
        help="the paper's experiments in physics: sequences, YCB, ablations A0-A3, HM baselines -> tables, figures",
    )
    paper.add_argument("--trials", type=_int_at_least(1), help="trials (seeds 0..N-1) per configuration (default: 5)")
    paper.add_argument(
        "--catalog", help="your catalog.yaml in place of the printed-like set (its largest-first order; no YCB table)"
    )
    paper.add_argument(
        "--out",
        default="var/paper",
        help="JSON lines, REPORT.md and figures go here (default var/paper, untracked; the published run "
        "is reports/paper)",
    )
    paper.add_argument("--workers", type=_int_at_least(1), help="local worker processes (default: one per CPU)")
    paper.add_argument("--ray", metavar="ADDRESS", help="run the trials on this Ray cluster ('local': start one here)")
    paper.add_argument("--quick", action="store_true", help="one trial each of Optimized A0, A3 and HM_High")
    paper.add_argument(
        "--report-only", action="store_true", help="rebuild the report from the JSON lines under --out; run nothing"
    )
    paper.add_argument("--perception", choices=["cameras", "oracle"], help="override perception.source")
    paper.set_defaults(func=cmd_bench_paper)
    perception = bench_sub.add_parser(
        "perception", help="the camera pipeline against ground truth: calibration, identification, pose, C_k, seconds"
    )
    perception.add_argument(
        "--trials", type=_int_at_least(2), default=40, help="staged objects, split over both object sets"
    )
    perception.add_argument("--seed", type=_seed, default=0)
    perception.add_argument(
        "--flying-pixels",
        type=_fraction,
        metavar="RATE",
        help="this fraction of the pixels next to a depth step fly in both simulated cameras "
        "(sim.cameras[*].flying_pixel_rate; default as configured, 0)",
    )
    perception.add_argument("--json", help="write the medians, calibrations and trials here")
    perception.set_defaults(func=cmd_bench_perception)
    console = bench_sub.add_parser(
        "console", help="the console under load while the station packs: API latency, WebSocket clients, errors"
    )
    console.add_argument("--api-clients", type=_int_at_least(0), default=50)
    console.add_argument("--ws-clients", type=_int_at_least(0), default=20)
    console.add_argument("--interval", type=_positive_float, default=0.5, help="seconds between one client's requests")
    console.add_argument("--max-seconds", type=_positive_float, default=90.0, help="stop the load after this long")
    console.add_argument("--json", help="write the figures here")
    console.set_defaults(func=cmd_bench_console)
    _config_after_the_command(p)
    return p


def _config_after_the_command(parser: argparse.ArgumentParser) -> None:
    """Every command takes `--config` after its name as well as before (`pack --config my.yaml`
    was refused as an unrecognised argument); given nowhere, the top level's default stands."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command in dict.fromkeys(action.choices.values()):  # an alias would repeat one
                has_subcommands = any(isinstance(a, argparse._SubParsersAction) for a in command._actions)
                if not has_subcommands:
                    command.add_argument(
                        "--config", default=argparse.SUPPRESS, help="YAML config (also accepted before the command)"
                    )
                _config_after_the_command(command)


class OutputError(ValueError):
    """An output path that cannot be written, found before the work that would fill it."""


def check_output(path: str | None, option: str) -> None:
    """Refuse an output path now rather than after an episode or a benchmark has run: its folder
    must be makeable and writable, and a picture's suffix a format matplotlib writes."""
    if path is None:
        return
    p = Path(path)
    if option == "--png" and p.suffix:
        from matplotlib.backend_bases import FigureCanvasBase

        formats = FigureCanvasBase.get_supported_filetypes()
        if p.suffix[1:].lower() not in formats:
            raise OutputError(f"{option} {path}: no picture format {p.suffix!r}; use one of {', '.join(formats)}")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{option} {path}: cannot make its folder {p.parent} ({err.strerror or err})") from None
    if p.is_dir():
        raise OutputError(f"{option} {path}: is a directory")
    if not os.access(p.parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise OutputError(f"{option} {path}: not writable")


def _format_warning(message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any) -> str:
    """A catalog's warning as one line a user reads (not Python's file:line and source line)."""
    if issubclass(category, CatalogWarning):
        return f"warning: {message}\n"
    return _python_format_warning(message, category, *args, **kwargs)


_python_format_warning = warnings.formatwarning


def main(argv: list[str] | None = None) -> int:
    warnings.formatwarning = _format_warning
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        for option in ("json", "png"):
            check_output(getattr(args, option, None), f"--{option}")
        return int(args.func(args))
    except (ConfigError, CatalogError, CatalogChoiceError, UsageError, OutputError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
