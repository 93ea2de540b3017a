"""Running the paper's trials: in this process, in local worker processes, or on a Ray cluster.

Each trial is one physics episode (server.headless.run_physics_episode, the station loop the
console uses) and comes back as a plain, JSON-able record; the calling process stores it
(bench.paper_store) as soon as it arrives, so an interrupted run loses only the trials in flight.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from bench.paper_plan import Trial, catalog_file, code_version
from bench.paper_store import TrialStore
from core.catalog import Catalog, load_catalog
from core.config import DensepackConfig

REPO = Path(__file__).resolve().parents[1]


def single_threaded() -> None:
    """One BLAS/OpenMP/torch thread per worker: on a small machine parallel trials would
    otherwise fight over the cores and every episode gets many times slower."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


_CATALOGS: dict[tuple[str, str], Catalog] = {}


def _catalog(path: str, config: DensepackConfig) -> Catalog:
    """Each worker loads a catalog once (its clouds, grasps) and keeps it for the next trials."""
    key = (path, config.model_dump_json())
    if key not in _CATALOGS:
        _CATALOGS[key] = load_catalog(catalog_file(path), config)
    return _CATALOGS[key]


def run_trial(trial: Trial, config: DensepackConfig, code: str) -> dict[str, Any]:
    """One physics episode of `trial`; its record: the trial's fields, key, the summary, every
    placement, the final poses (object id -> T_ws_obj, 4 x 4), the wall seconds and `code`, the
    parent's `code_version()` (a worker's own would see the records the run has appended)."""
    from server.headless import run_physics_episode

    t0 = time.perf_counter()
    catalog = _catalog(trial.catalog_path, config)
    result = run_physics_episode(
        catalog,
        list(trial.order),
        config,
        planner=trial.planner,  # type: ignore[arg-type]
        ablation=trial.ablation,  # type: ignore[arg-type]
        seed=trial.seed,
    )
    doc = result.to_json()
    return {
        "key": trial.key,
        "run_id": uuid.uuid4().hex,
        **asdict(trial),
        "summary": doc["summary"],
        "placements": doc["placements"],
        "final_poses": {oid: T.tolist() for oid, T in result.final_poses.items()},
        "wall_seconds": time.perf_counter() - t0,
        "finished_at": time.time(),
        "code": code,
    }


def crashed(trial: Trial, error: str) -> dict[str, Any]:
    """The record of a trial that crashed: it is not stored, and runs again next time."""
    return {"key": trial.key, "configuration": trial.configuration, "seed": trial.seed, "error": error}


def run_trial_safely(trial: Trial, config: DensepackConfig, code: str) -> dict[str, Any]:
    """`run_trial`, with a crash reported as {"key", "error"} instead of ending the whole run."""
    single_threaded()
    try:
        return run_trial(trial, config, code)
    except Exception:
        return crashed(trial, traceback.format_exc())


def _in_process(trials: list[Trial], config: DensepackConfig, code: str) -> Iterator[dict[str, Any]]:
    for t in trials:
        yield run_trial_safely(t, config, code)


def _local_pool(trials: list[Trial], config: DensepackConfig, code: str, workers: int) -> Iterator[dict[str, Any]]:
    """A worker process that dies (a segfault, the OOM killer) breaks the whole pool: the trials
    then in flight run again, each alone in a fresh worker, so the one that kills its process
    is recorded as crashed and takes no other with it; the rest go on in a fresh pool."""
    queue = deque(trials)
    while queue:
        broken: list[Trial] = []
        yield from _pool_until_broken(queue, config, code, workers, broken)
        for trial in broken:
            again: list[Trial] = []
            yield from _pool_until_broken(deque([trial]), config, code, 1, again)
            if again:
                yield crashed(trial, "its worker process died (twice; the last time it ran alone)")


def _pool_until_broken(
    queue: deque[Trial], config: DensepackConfig, code: str, workers: int, broken: list[Trial]
) -> Iterator[dict[str, Any]]:
    """Run trials from `queue`, at most `workers` at a time; if the pool breaks, the trials in
    flight go to `broken` and the rest stay queued."""
    # spawn, not fork: the parent may already hold torch and open3d thread pools
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=single_threaded) as ex:
        running: dict[Future[dict[str, Any]], Trial] = {}
        while queue or running:
            while queue and len(running) < workers:
                trial = queue.popleft()
                running[ex.submit(run_trial_safely, trial, config, code)] = trial
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for f in done:
                trial = running.pop(f)
                try:
                    record = f.result()
                except BrokenProcessPool:
                    broken.append(trial)
                    continue
                yield record
            if broken:
                broken.extend(running.values())  # they die with the pool
                return


#: Ray's switch for an instance that talks on loopback only (its default on macOS and Windows)
RAY_LOOPBACK_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@contextmanager
def _ray_loopback_only() -> Iterator[None]:
    """A local Ray instance started inside binds to 127.0.0.1 alone. On Linux Ray otherwise binds
    its servers to every interface and registers the node under the machine's address, which it
    finds by a UDP connect towards 8.8.8.8 (a 127.0.0.1 node address is mapped back to it). Ray
    reads the switch when it is imported, so the constant it was read into is set too; the
    environment carries it to the node's processes. Both are restored on the way out."""
    from ray._private import ray_constants

    before = os.environ.get(RAY_LOOPBACK_SWITCH), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[RAY_LOOPBACK_SWITCH], ray_constants.ENABLE_RAY_CLUSTER = "0", False
    try:
        yield
    finally:
        if before[0] is None:
            os.environ.pop(RAY_LOOPBACK_SWITCH, None)
        else:
            os.environ[RAY_LOOPBACK_SWITCH] = before[0]
        ray_constants.ENABLE_RAY_CLUSTER = before[1]


def _ray(
    trials: list[Trial],
    config: DensepackConfig,
    code: str,
    address: str,
    workers: int,
    log: Callable[[str], object],
) -> Iterator[dict[str, Any]]:
    """Trials as Ray tasks of one CPU each. `address` is an existing cluster ("auto", "ray://host:10001",
    "host:6379"), or "local" for a fresh instance on this machine, on loopback, with `workers` CPUs;
    the cluster's nodes need densepack installed (`pip install densepack[cluster]`)."""
    import ray

    env = {"env_vars": {"OMP_NUM_THREADS": "1"}}
    with ExitStack() as stack:
        if address == "local":
            stack.enter_context(_ray_loopback_only())
            env["env_vars"]["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
            ray.init(address="local", num_cpus=workers, include_dashboard=False, runtime_env=env, log_to_driver=False)
        else:
            ray.init(address=address, runtime_env=env, log_to_driver=False)
        stack.callback(ray.shutdown)
        nodes = sorted({n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]})
        log(f"Ray: {len(nodes)} node(s) at {', '.join(nodes)}, {int(ray.cluster_resources().get('CPU', 0))} CPUs")
        task = ray.remote(num_cpus=1)(run_trial_safely)
        refs = {task.remote(t, config, code): t for t in trials}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as err:  # its worker or node died, after Ray's own retries
                    yield crashed(refs[ref], f"{type(err).__name__}: {err}")


@dataclass
class RunReport:
    """What one invocation did."""

    planned: int  # trials asked for
    skipped: int  # already finished in the output folder
    ran: int  # finished now
    failed: list[str]  # "configuration seed: last line of the error" for trials that crashed
    wall_seconds: float


class ProgressBar:
    """tqdm's bar with its ETA when tqdm is installed, else one line per finished trial."""

    def __init__(self, total: int, log: Callable[[str], object]) -> None:
        self.total, self.done, self.log, self.t0 = total, 0, log, time.perf_counter()
        try:
            from tqdm import tqdm

            self.bar: Any = tqdm(total=total, unit="trial", file=sys.stderr, dynamic_ncols=True, smoothing=0.1)
        except ImportError:
            self.bar = None

    def step(self, line: str) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
            self.bar.update(1)
            return
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        self.log(f"[{self.done}/{self.total}] {_clock(elapsed)} elapsed, ETA {_clock(eta)}  {line}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    return f"{m}m{s:02d}s"


def trial_line(record: dict[str, Any]) -> str:
    """One finished trial in a line: configuration, seed, utilisation, packed, end to end, failures."""
    if "error" in record:
        return (
            f"{record['configuration']:<14} seed {record['seed']}: CRASHED: {record['error'].strip().splitlines()[-1]}"
        )
    s = record["summary"]
    failures = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "-"
    outside = "".join(f"; ended outside: {e['where']}" for e in s.get("ended_outside", []))
    fell = f"; fell over {s['fell_over']}" if s.get("fell_over") else ""
    fault = (
        f"; STATION FAULT after {len(record['placements'])} placements: {s['station_fault']}"
        if s.get("station_fault")
        else ""
    )
    return (
        f"{record['configuration']:<14} seed {record['seed']}: utilization {100 * s['utilization']:5.1f} %  "
        f"packed {s['objects_packed']}/{s['objects_total']}  e2e {'yes' if s['end_to_end_success'] else 'no ':<3}  "
        f"{record['wall_seconds']:4.0f} s  failures: {failures}{outside}{fell}{fault}"
    )


def run_trials(
    trials: Iterable[Trial],
    config: DensepackConfig,
    out: str | Path,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    code: str | None = None,
    log: Callable[[str], object] = print,
) -> RunReport:
    """Run the trials not yet finished under `out`, storing each as it arrives. `code`: what each
    record names as the code that ran it (default: `code_version()`, taken here, before any write)."""
    t0 = time.perf_counter()
    code = code_version() if code is None else code
    store = TrialStore(out)
    trials = list(trials)
    finished = store.finished_keys()
    todo = [t for t in trials if t.key not in finished]
    log(
        f"{len(trials)} trials, {len(trials) - len(todo)} already in {out}, {len(todo)} to run "
        + (f"on Ray at {ray_address}" if ray_address else f"on {workers} worker process(es)")
    )
    failed: list[str] = []
    if todo:
        os.environ["OMP_NUM_THREADS"] = "1"  # inherited by spawned workers before they import torch
        if ray_address:
            records = _ray(todo, config, code, ray_address, workers, log)
        elif workers <= 1:
            records = _in_process(todo, config, code)
        else:
            records = _local_pool(todo, config, code, min(workers, len(todo)))
        bar = ProgressBar(len(todo), log)
        try:
            for record in records:
                if "error" in record:
                    failed.append(trial_line(record))
                else:
                    store.append(record)
                bar.step(trial_line(record))
        finally:
            bar.close()
    ran = len(todo) - len(failed)
    return RunReport(len(trials), len(trials) - len(todo), ran, failed, time.perf_counter() - t0)
