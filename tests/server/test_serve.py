"""`densepack serve` as a real process: an acknowledged order survives SIGKILL and resumes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from server.db import Store

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(config: Path, port: int, log: Path) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in ("DENSEPACK_TOKEN", "DENSEPACK_DB_URL")}
    with log.open("ab") as out:  # the child keeps its own copy of the descriptor
        server = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cli.main",
                "--config",
                str(config),
                "serve",
                "--port",
                str(port),
                "--viewer-port",
                "0",
            ],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1).status_code == 200:
                return server
        except httpx.TransportError:
            time.sleep(0.2)
        assert server.poll() is None, log.read_text()
    server.kill()
    raise AssertionError("the server did not come up: " + log.read_text())


def _poll(url: str, ready, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = httpx.get(url, timeout=2).json()
        if ready(body):
            return body
        time.sleep(0.25)
    raise AssertionError(f"{url} never became ready: {body}")


def _serve_files(tmp_path: Path, sim_config) -> tuple[Path, Path, int, Path, str]:
    """(database, config file, port, log, API url) of a `densepack serve` on loopback."""
    db = tmp_path / "var" / "densepack.db"
    config = tmp_path / "serve.yaml"
    config.write_text(f"server:\n  db_url: sqlite:///{db}\nsim:\n  cache_dir: {sim_config.sim.cache_dir}\n")
    port = _free_port()
    return db, config, port, tmp_path / "serve.log", f"http://127.0.0.1:{port}/api"


@pytest.mark.slow
def test_an_acknowledged_order_survives_sigkill_and_resumes_by_re_perceiving(tmp_path, sim_config):
    db, config, port, log, api = _serve_files(tmp_path, sim_config)
    server = _start(config, port, log)
    try:
        r = httpx.post(f"{api}/orders", json={"items": ["support", "duck_1", "l_1"]}, timeout=5)
        assert r.status_code == 201
        order_id = r.json()["id"]
        first = _poll(f"{api}/runs/{order_id}", lambda runs: len(runs) >= 1, 180)[0]
        server.send_signal(signal.SIGKILL)
        server.wait(10)
    finally:
        if server.poll() is None:
            server.kill()
    # what the killed server had acknowledged and finished is in the database
    store = Store(f"sqlite:///{db}")
    order = store.order(order_id)
    kept = store.placements(order_id)
    store.engine.dispose()
    assert order is not None and order.status == "running" and order.items == ["support", "duck_1", "l_1"]
    assert kept[0] == first and 1 <= len(kept) < 3
    server = _start(config, port, log)
    try:
        done = _poll(f"{api}/orders/{order_id}", lambda o: o["status"] in ("done", "failed"), 300)
        runs = httpx.get(f"{api}/runs/{order_id}", timeout=5).json()
        assert [p["object_id"] for p in runs] == ["support", "duck_1", "l_1"]
        assert runs[: len(kept)] == kept  # finished placements kept, the rest re-perceived and packed
        assert done["summary"]["objects_total"] == 3 and done["summary"]["mode"] == "sim"
    finally:
        server.terminate()
        server.wait(20)


def _events(db: Path, order_id: int) -> tuple[str, list[dict]]:
    store = Store(f"sqlite:///{db}")
    order = store.order(order_id)
    events = store.events(order_id)
    store.engine.dispose()
    assert order is not None
    return order.status, events


@pytest.mark.slow
def test_ctrl_c_and_sigterm_stop_the_console_and_leave_the_running_order_to_resume(tmp_path, sim_config):
    db, config, port, log, api = _serve_files(tmp_path, sim_config)
    moving = {"perceiving", "planning", "executing", "verifying"}
    order_id = None
    for how in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C; docker stop and systemd
        server = _start(config, port, log)  # the second start resumes the order the first left
        try:
            if order_id is None:
                order_id = httpx.post(f"{api}/orders", json={"items": ["support", "duck_1"]}, timeout=5).json()["id"]
            _poll(f"{api}/station", lambda s, i=order_id: s["order_id"] == i and s["state"] in moving, 120)
            server.send_signal(how)
            assert server.wait(60) == 0, log.read_text()  # a clean exit, not killed by the signal
        finally:
            if server.poll() is None:
                server.kill()
        status, events = _events(db, order_id)
        assert status == "running", (how, status)  # not aborted: left to resume
        assert "aborted" not in [e["to"] for e in events if e["type"] == "state"]
        assert f"order {order_id} interrupted by the shutdown; it resumes" in log.read_text()
    # the second start said in the timeline that it resumed an interrupted order
    assert [e["type"] for e in events].count("interrupted") == 1
