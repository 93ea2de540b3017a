"""The order store and the runner over it: what a crash, a busy database, a second console and a
file an older densepack wrote leave behind (a real SQLite file, a scripted station loop)."""

from __future__ import annotations

import sqlite3
import threading
import time
from datetime import UTC, datetime, timedelta

import pytest

from robot.loop import StationFault
from server.db import Store
from server.runner import Runner
from server.serve import ServeError, build
from tests.server.scripted import ScriptedLoop, stored_status


def test_the_state_that_ends_an_order_sets_its_status_in_the_same_write(tmp_path):
    # written apart, a console that died between the aborted state and the status resumed the
    # aborted order after its restart and ran it to the end
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    aborted = store.add_order(["l_1", "duck_1"], "given", "auto")
    interrupted = store.add_order(["support"], "given", "auto")
    for order in (aborted, interrupted):
        assert store.claim(order.id)
    store.record_event(aborted.id, {"type": "state", "from": "executing", "to": "aborted"})
    store.record_event(interrupted.id, {"type": "state", "from": "planning", "to": "executing"})
    assert (store.order(aborted.id).status, store.order(interrupted.id).status) == ("aborted", "running")
    assert Store(url).requeue_interrupted() == [interrupted.id]  # the restart
    assert (store.order(aborted.id).status, store.order(interrupted.id).status) == ("aborted", "queued")


def test_a_file_that_left_an_ended_order_running_ends_it_on_the_restart(tmp_path):
    # as the code before wrote it: the station's last state 'done', the order still 'running'
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["l_1"], "given", "auto")
    assert store.claim(order.id)
    store.record_event(order.id, {"type": "placement", "k": 0, "placement": {"k": 0, "failure": None}})
    store.record_event(order.id, {"type": "state", "from": "verifying", "to": "done"})
    store.set_status(order.id, "running")
    loops: list[ScriptedLoop] = []
    runner = Runner(Store(url), lambda o, finished: loops.append(ScriptedLoop()) or loops[-1])
    runner.start()
    try:
        assert store.order(order.id).status == "done"
        time.sleep(0.7)  # a worker's poll of the queue: nothing there to run
    finally:
        runner.stop()
    assert loops == [] and [p["k"] for p in store.placements(order.id)] == [0]


def test_a_placement_is_stored_when_the_station_dies_before_its_utilisation(tmp_path):
    # the utilisation came first from the loop (a pipe to the station process): its failure
    # lost the verified record, and a resume placed the object again
    class DiesAfterTheFirstVerify(ScriptedLoop):
        life = "alive"  # then "dead" (summary and the next perceive fault), then "revived" (the resume)

        def summary(self):
            if self.life == "alive" and any(c[0] == "verify" for c in self.calls):
                self.life = "dead"
            if self.life == "dead":
                raise StationFault("the station process died (exit code -9)")
            return super().summary()

        def perceive(self, k):
            if self.life == "dead":
                self.life = "revived"
                raise StationFault("the station process died (exit code -9)")
            return super().perceive(k)

    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["l_1", "duck_1"], "given", "auto")
    loop = DiesAfterTheFirstVerify()
    runner = Runner(Store(url), lambda o, finished: loop)
    runner.start()
    try:
        deadline = time.monotonic() + 10
        while runner.station is None or runner.station.state != "faulted":
            assert time.monotonic() < deadline, "the station never faulted"
            time.sleep(0.01)
        assert [(p["k"], p["utilization"]) for p in store.placements(order.id)] == [(0, None)]
        runner.station.act("resume")
        assert stored_status(store, order.id, {"done", "failed"}) == "done"
    finally:
        runner.stop()
    assert [c[1] for c in loop.calls if c[0] == "verify"] == [0, 1]  # object 0 once
    assert [p["k"] for p in store.placements(order.id)] == [0, 1]


def test_the_queue_outlives_a_database_busy_for_a_moment(tmp_path):
    # next_queued sat outside the worker's try: one 'database is locked' ended the worker, and
    # orders were accepted and never run
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    busy = Store(url)
    real = busy.next_queued
    calls = {"n": 0}

    def locked_once():
        calls["n"] += 1
        if calls["n"] == 1:
            raise sqlite3.OperationalError("database is locked")
        return real()

    busy.next_queued = locked_once  # type: ignore[method-assign]
    runner = Runner(busy, lambda o, finished: ScriptedLoop())
    runner.start()
    try:
        order = store.add_order(["l_1"], "given", "auto")
        runner.notify()
        assert stored_status(store, order.id, {"done", "failed"}) == "done"
    finally:
        runner.stop()
    assert calls["n"] >= 2


def test_an_event_waits_out_a_lock_held_past_sqlite_s_five_seconds(tmp_path):
    # a VACUUM or a sqlite3 shell beside the console held the file 7 s: the event write failed
    # with 'database is locked' after 5 s, and the order failed mid-motion with its record lost
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["l_1"], "given", "auto")
    other = sqlite3.connect(tmp_path / "densepack.db", isolation_level=None, check_same_thread=False)
    other.execute("BEGIN IMMEDIATE")  # holds the write lock
    release = threading.Timer(6.0, lambda: other.execute("COMMIT"))
    release.start()
    t0 = time.monotonic()
    try:
        store.record_event(order.id, {"type": "placement", "k": 0, "placement": {"k": 0, "failure": None}})
    finally:
        release.join()
        other.close()
    assert time.monotonic() - t0 >= 5.5  # it did wait for the lock
    assert [p["k"] for p in store.placements(order.id)] == [0]


def test_an_order_left_running_when_its_end_could_not_be_written_can_be_cancelled(tmp_path):
    # the station's failure could not be written either (the database still locked): the order
    # read running with the runner idle, and cancel answered "order 1 is already running"
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["l_1"], "given", "auto")
    store.set_status(order.id, "running")
    runner = Runner(store, lambda o, finished: ScriptedLoop())  # not started: it runs nothing
    assert runner.cancel(order.id) == "aborted"
    ended = store.order(order.id)
    assert (ended.status, ended.detail) == (
        "aborted",
        "aborted by the operator: no station was running it (the end of its run could not be written)",
    )
    with pytest.raises(ValueError, match=f"order {order.id} is already aborted"):
        runner.cancel(order.id)


def _console_config(config, url: str):
    server = config.server.model_copy(update={"port": 0, "viewer_port": None, "db_url": url})
    return config.model_copy(update={"server": server})


def test_a_second_console_on_the_same_database_is_refused_until_the_first_stops(tmp_path, config):
    # it took the first console's running order back into its queue and ran it too: on a real
    # station, two processes driving one arm
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    first = build(_console_config(config, url), loop_factory=lambda o, f: ScriptedLoop())
    try:
        with pytest.raises(ServeError, match=r"densepack\.db.*another densepack console \(pid \d+\) is using it"):
            build(_console_config(config, url), loop_factory=lambda o, f: ScriptedLoop())
        other = build(
            _console_config(config, f"sqlite:///{tmp_path / 'other.db'}"), loop_factory=lambda o, f: ScriptedLoop()
        )
        other.stop()
    finally:
        first.stop()
    again = build(_console_config(config, url), loop_factory=lambda o, f: ScriptedLoop())
    again.stop()


def test_a_database_an_older_version_wrote_is_refused_by_its_missing_columns(tmp_path, config):
    # create_all adds tables, not columns: the file opened, and failed at the first query
    db = tmp_path / "old.db"
    with sqlite3.connect(db) as conn:
        conn.execute(
            "CREATE TABLE orders (id INTEGER PRIMARY KEY, items JSON, sequencing VARCHAR(20), mode VARCHAR(20), "
            "status VARCHAR(20), detail VARCHAR, created_at DATETIME, updated_at DATETIME)"
        )
    with pytest.raises(
        ServeError,
        match=r"old\.db.*another densepack version: it lacks events, placements, plans, orders\.summary; move it",
    ):
        build(_console_config(config, f"sqlite:///{db}"), loop_factory=lambda o, f: ScriptedLoop())


def test_an_order_faulted_at_the_restart_comes_back_held_saying_why(tmp_path):
    # it came back paused, and the fault that had stopped it was gone from what the console showed
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["l_1"], "given", "auto")
    assert store.claim(order.id)
    fault = "camera 'd415' returned no frame within 2.0 s; check the device, clear the cell"
    store.record_event(order.id, {"type": "state", "from": "perceiving", "to": "faulted", "fault": fault})
    assert store.requeue_interrupted() == [order.id]
    assert store.order(order.id).detail == f"interrupted while faulted; held until resumed: {fault}"
    # one paused says it is held too, and where it stood
    paused = store.add_order(["l_1", "duck_1", "vase_1"], "given", "auto")
    assert store.claim(paused.id)
    store.record_event(paused.id, {"type": "state", "from": "executing", "to": "paused", "k": 1, "phase": "push"})
    assert store.requeue_interrupted() == [paused.id]
    assert store.order(paused.id).detail == "interrupted while paused (push) at object 2 of 3; held until resumed"


def test_the_timeline_keeps_the_newest_events_when_it_is_cut(tmp_path):
    # it returned the oldest 1000 and dropped the newest: where the order stands now
    store = Store(f"sqlite:///{tmp_path / 'densepack.db'}")
    order = store.add_order(["l_1"], "given", "auto")
    for i in range(6):
        store.record_event(order.id, {"type": "phase", "k": i})
    assert [e["k"] for e in store.events(order.id, limit=4)] == [2, 3, 4, 5]
    assert [e["k"] for e in store.events(order.id)] == [0, 1, 2, 3, 4, 5]


def _ran(store: Store, items: list[str], status: str, days_ago: float) -> int:
    """An order run to `status` (a plan, a placement, its states), ended `days_ago` days ago."""
    order = store.add_order(items, "given", "auto")
    if status != "queued":
        assert store.claim(order.id)
        store.record_event(order.id, {"type": "plan", "k": 0, "feasible": True, "plan": {"score": 0.5}})
        store.record_event(order.id, {"type": "placement", "k": 0, "placement": {"k": 0, "failure": None}})
        if status != "running":
            store.record_event(order.id, {"type": "state", "from": "verifying", "to": status}, summary={"n": 1})
    with sqlite3.connect(store.engine.url.database) as db:  # the clock moved on
        db.execute("UPDATE orders SET updated_at = datetime('now', ?) WHERE id = ?", (f"-{days_ago} days", order.id))
    return order.id


def test_a_prune_drops_old_finished_orders_timelines_and_keeps_what_they_packed(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'densepack.db'}")
    old_done, old_failed = _ran(store, ["l_1"], "done", 40), _ran(store, ["l_1"], "failed", 31)
    recent, running, queued = (
        _ran(store, ["l_1"], "done", 29),
        _ran(store, ["l_1"], "running", 90),
        _ran(store, ["l_1"], "queued", 90),
    )
    before = {i: (store.events(i), store.placements(i)) for i in (recent, running, queued)}
    removed = store.prune(datetime.now(UTC) - timedelta(days=30))
    assert removed == {"pruned": 2, "events": 6, "plans": 2}  # plan, placement, state of each old one
    for i in (old_done, old_failed):
        assert store.events(i) == [] and store.placements(i) == [{"k": 0, "failure": None}]
        assert store.order(i).summary == {"n": 1}
    assert store.order(old_failed).status == "failed"
    assert {i: (store.events(i), store.placements(i)) for i in (recent, running, queued)} == before
    with sqlite3.connect(store.engine.url.database) as db:
        assert db.execute("SELECT order_id FROM plans ORDER BY order_id").fetchall() == [(recent,), (running,)]
    removed = store.prune(datetime.now(UTC) - timedelta(days=30), whole_orders=True)
    assert removed == {"pruned": 2, "events": 0, "plans": 0, "placements": 2, "orders": 2}
    assert [o.id for o in store.orders()] == [recent, running, queued]
