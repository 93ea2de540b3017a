"""`densepack serve`: uvicorn for the API and the console, the state machine's worker thread and
the 3D view in one process; each order's station (the simulated Panda, or the real one with
`server.station: real`) in a child process of its own."""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from functools import partial
from pathlib import Path
from types import FrameType
from typing import Any

import uvicorn
from fastapi import FastAPI
from sqlalchemy.exc import SQLAlchemyError

from core.catalog import CatalogError, load_catalog
from core.config import DensepackConfig
from robot.episode import PhysicsEpisode
from robot.real.station import RealStation
from server.app import create_app
from server.db import ConsoleLock, Order, Store, StoreError, sqlite_file
from server.loop_process import LoopProcess
from server.runner import LoopFactory, OrderLoop, Runner
from server.viewer import StationView

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CATALOG = ROOT / "core" / "objects" / "printed" / "catalog.yaml"


def database_source(config: DensepackConfig) -> tuple[str, str]:
    """The order store's URL and where it came from: server.db_url, else DENSEPACK_DB_URL, else
    the default SQLite file under var/."""
    if config.server.db_url:
        return config.server.db_url, "server.db_url"
    if os.environ.get("DENSEPACK_DB_URL"):
        return os.environ["DENSEPACK_DB_URL"], "DENSEPACK_DB_URL"
    return f"sqlite:///{ROOT / 'var' / 'densepack.db'}", "the default"


def database_url(config: DensepackConfig) -> str:
    return database_source(config)[0]


def _store_at(url: str, source: str, *, migrate_it: bool = True) -> Store:
    """The order store at `url`; ServeError naming where the URL came from when it cannot be opened."""
    try:
        return Store(url, migrate_it=migrate_it)
    except (SQLAlchemyError, OSError, ImportError, StoreError) as err:
        raise ServeError(f"cannot open the database {url!r} ({source}): {err}") from None


def open_store(config: DensepackConfig) -> tuple[Store, ConsoleLock]:
    """The order store at `database_url`, held for this console (ConsoleLock); ServeError naming
    where the URL came from when it cannot be opened (no such URL form, a folder that cannot be
    made, a driver not installed, a file another version wrote or another console holds)."""
    url, source = database_source(config)
    lock = ConsoleLock(url)
    try:  # first: a second console must not migrate the file under the one running on it
        lock.acquire()
    except (OSError, StoreError) as err:
        raise ServeError(f"cannot open the database {url!r} ({source}): {err}") from None
    try:
        return _store_at(url, source), lock
    except BaseException:
        lock.release()
        raise


def prune_store(config: DensepackConfig, older_than_days: float, *, whole_orders: bool, vacuum: bool) -> str:
    """`densepack db prune`: drop the timelines and plans of orders finished more than
    `older_than_days` ago (Store.prune) and say what went; ServeError when there is no such
    database or it cannot be opened. A running console may keep its file open meanwhile: only
    finished orders are touched."""
    url, source = database_source(config)
    db = sqlite_file(url)
    if db is not None and not db.is_file():
        raise ServeError(f"there is no database at {db} ({source})")
    # a running console may hold the file (its lock is not taken): its schema is left as it is
    store = _store_at(url, source, migrate_it=False)
    before = datetime.now(UTC) - timedelta(days=older_than_days)
    try:
        removed = store.prune(before, whole_orders=whole_orders)
        if vacuum:
            store.vacuum()
    except SQLAlchemyError as err:
        raise ServeError(f"the database {url!r} ({source}) refused the prune: {err}") from None
    finally:
        store.engine.dispose()
    kept = "the orders and their placements went too" if whole_orders else "their orders, summaries and placements kept"

    def count(n: int, noun: str) -> str:
        return f"{n} {noun}{'' if n == 1 else 's'}"

    line = (
        f"{count(removed['pruned'], 'order')} finished before {before:%Y-%m-%d %H:%M} UTC: "
        f"{count(removed['events'], 'event')} and {count(removed['plans'], 'plan')} removed ({kept})"
    )
    if db is not None:
        size = db.stat().st_size
        line += f"; {db} is {size / 1e6:.1f} MB" if size >= 1e5 else f"; {db} is {size / 1e3:.0f} kB"
        line += "" if vacuum else " (--vacuum gives the freed pages back)"
    return line


def api_token(config: DensepackConfig) -> str | None:
    return config.server.token or os.environ.get("DENSEPACK_TOKEN") or None


def station_factory(
    catalog_path: str | Path, config: DensepackConfig, seed: int = 0, *, own_process: bool = True
) -> LoopFactory:
    """Each order gets a fresh station, in its own process unless `own_process` is off: the
    pybullet Panda, or with `server.station: real` the devices under `hardware`. An interrupted
    order gets its finished placements back before it re-perceives."""
    open_station = RealStation.for_order if config.server.station == "real" else PhysicsEpisode.for_order

    def make(order: Order, finished: list[dict[str, Any]]) -> OrderLoop:
        items, seed_k = list(order.items), seed + order.id
        build = partial(open_station, str(catalog_path), config, seed_k, items, finished)
        return LoopProcess(build) if own_process else build()

    return make


@dataclass
class Console:
    """The parts of a running console: the API app, the station runner, the 3D view."""

    app: FastAPI
    runner: Runner
    view: StationView | None
    lock: ConsoleLock

    def start(self) -> None:
        self.runner.start()

    def stop(self) -> None:
        self.runner.stop()
        if self.view is not None:
            self.view.close()
        self.lock.release()


def build(
    config: DensepackConfig, catalog_path: str | Path | None = None, *, loop_factory: LoopFactory | None = None
) -> Console:
    """The console on the configured station (or `loop_factory`'s); the 3D view on
    `server.viewer_port` unless that is null."""
    path = catalog_path or config.server.catalog or DEFAULT_CATALOG
    try:
        catalog = load_catalog(path, config)
    except CatalogError as err:
        if catalog_path is None and config.server.catalog:  # the message says which setting named it
            raise CatalogError(f"server.catalog: {err}") from None
        raise
    store, lock = open_store(config)
    try:
        runner = Runner(store, loop_factory or station_factory(path, config), seed=config.cma.seed)
        view = None
        if config.server.viewer_port is not None:
            view = StationView(catalog, host=config.server.host, port=config.server.viewer_port)
            runner.listeners.append(view.listener(runner.scene))
        app = create_app(runner, catalog, token=api_token(config), viewer_port=view.port if view else None)
    except BaseException:
        lock.release()
        raise
    return Console(app, runner, view, lock)


class ServeError(RuntimeError):
    """The console cannot serve where the config says (the port is taken, the host is not ours)."""


def serve(config: DensepackConfig, *, on_ready: Callable[[Console, int], None] | None = None) -> None:
    """Serve until interrupted: the API and console on server.host:port, the 3D view beside.
    The socket is bound first, so a port in use fails before anything says the console is up;
    `on_ready` gets the port bound (the one picked, for port 0)."""
    host, port = config.server.host, config.server.port
    try:
        sock = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET)
    except OSError as err:
        raise ServeError(f"cannot serve on {host}:{port}: {err.strerror or err}") from None
    try:
        console = build(config)
    except BaseException:
        sock.close()
        raise
    console.start()
    # SIGTERM (docker stop, systemd) ends the console as Ctrl-C does: uvicorn re-raises the
    # signal it caught once it has shut down, and SIGTERM's default action would kill the
    # process before the arm is stopped and the running order left to resume
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if main else None
    try:
        if on_ready is not None:
            on_ready(console, sock.getsockname()[1])
        uvicorn.Server(uvicorn.Config(console.app, log_level="warning")).run(sockets=[sock])
    except KeyboardInterrupt:
        pass  # Ctrl-C or SIGTERM: how a console is meant to end
    finally:
        console.stop()
        sock.close()
        if main:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


class Serving:
    """A console served from a background thread on loopback (tests and the load benchmark):
    `with Serving(config) as s: httpx.get(s.url + "/api/health")`."""

    def __init__(self, config: DensepackConfig, *, loop_factory: LoopFactory | None = None) -> None:
        self.console = build(config, loop_factory=loop_factory)
        self.server = uvicorn.Server(
            uvicorn.Config(self.console.app, host=config.server.host, port=config.server.port, log_level="warning")
        )
        self._thread = threading.Thread(target=self.server.run, name="densepack-uvicorn", daemon=True)

    @property
    def url(self) -> str:
        host, port = self.server.servers[0].sockets[0].getsockname()[:2]
        return f"http://{host}:{port}"

    def __enter__(self) -> Serving:
        self.console.start()
        self._thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.console.stop()
                raise RuntimeError(f"the console did not start on {self.server.config.host}:{self.server.config.port}")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self._thread.join(timeout=10)
        self.console.stop()
