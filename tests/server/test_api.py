"""The REST API and event WebSocket over a real SQLite store and a scripted station loop."""

from __future__ import annotations

import json
import threading
import time
from datetime import UTC, datetime, timedelta

import httpx
import pytest
from fastapi.testclient import TestClient
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from server.app import create_app
from server.db import Store
from server.runner import Runner
from server.serve import Serving
from tests.server.scripted import ScriptedLoop, stored_status


@pytest.fixture
def served(tmp_path, printed):
    store = Store(f"sqlite:///{tmp_path / 'var' / 'densepack.db'}")
    loops: list[ScriptedLoop] = []

    def factory(order, finished):
        loops.append(ScriptedLoop())
        loops[-1].finished = finished
        return loops[-1]

    runner = Runner(store, factory)
    runner.start()
    with TestClient(create_app(runner, printed, token="s3cret")) as client:
        client.headers["Authorization"] = "Bearer s3cret"
        yield client, store, runner, loops
    runner.stop()


def _wait_status(client, order_id, wanted, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        order = client.get(f"/api/orders/{order_id}").json()
        if order["status"] in wanted:
            return order
        time.sleep(0.01)
    raise AssertionError(f"order {order_id} stayed {order['status']}")


def test_an_order_runs_to_done_with_its_placements_and_summary(served):
    client, store, _, _ = served
    r = client.post("/api/orders", json={"items": ["support", "duck_1", "l_1"], "sequencing": "largest-first"})
    assert r.status_code == 201
    order = r.json()
    assert order["status"] == "queued" and order["items"][0] == "support"
    done = _wait_status(client, order["id"], {"done"})
    assert done["summary"] == {"objects_packed": 3, "utilization": 0.75}
    run = client.get(f"/api/runs/{order['id']}").json()
    assert [p["k"] for p in run] == [0, 1, 2] and all(p["failure"] is None for p in run)
    assert [o["id"] for o in client.get("/api/orders").json()] == [order["id"]]
    kinds = {e["type"] for e in store.events(order["id"])}
    # per-generation progress is streamed only; the plan row keeps its history
    assert {"state", "plan", "phase", "placement"} <= kinds and "progress" not in kinds
    timeline = client.get(f"/api/orders/{order['id']}/events").json()
    # each event says when it was recorded (UTC): an outage and its length read off the timeline
    times = [datetime.fromisoformat(e.pop("at")) for e in timeline]
    assert timeline == store.events(order["id"])
    assert times == sorted(times) and all(t.utcoffset() == timedelta(0) for t in times)
    assert timedelta(0) <= datetime.now(UTC) - times[-1] < timedelta(minutes=1)
    assert [p["utilization"] for p in run] == [0.25, 0.5, 0.75]  # each placement's, as it was then


def test_the_order_list_pages_newest_first_by_link_and_filters_by_status(tmp_path, printed):
    store = Store(f"sqlite:///{tmp_path / 'densepack.db'}")
    ids = [store.add_order(["l_1"], "given", "auto").id for _ in range(7)]
    for i in ids[1:5]:
        store.set_status(i, "done")
    store.set_status(ids[5], "failed", detail="station error")
    # a runner not started: the queued ones stay queued
    with TestClient(create_app(Runner(store, lambda order, finished: ScriptedLoop()), printed)) as client:

        def page(url):
            r = client.get(url)
            assert r.status_code == 200, r.text
            return [o["id"] for o in r.json()], r.links.get("next", {}).get("url")

        assert page("/api/orders") == (ids, None)  # seven: one page
        # when each was submitted and last changed, in UTC: a client can page by time
        listed = client.get("/api/orders").json()
        created = [datetime.fromisoformat(o["created_at"]) for o in listed]
        changed = [datetime.fromisoformat(o["updated_at"]) for o in listed]
        assert all(t.utcoffset() == timedelta(0) for t in created + changed)
        assert created == sorted(created) and all(c <= u for c, u in zip(created, changed, strict=True))
        assert abs(datetime.now(UTC) - created[0]) < timedelta(minutes=1)
        got, url = page("/api/orders?limit=3")
        assert got == ids[4:] and url is not None
        got, url = page(url)
        assert got == ids[1:4] and "limit=3" in url
        assert page(url) == (ids[:1], None)
        assert page("/api/orders?status=queued") == ([ids[0], ids[6]], None)
        got, url = page("/api/orders?status=done&status=failed&limit=2")
        assert got == ids[4:6]
        got, url = page(url)
        assert got == ids[2:4] and "status=done" in url and "status=failed" in url
        assert page(url) == (ids[1:2], None)
        assert page(f"/api/orders?before={ids[2]}") == (ids[:2], None)
        r = client.get("/api/orders?status=finished")
        assert r.status_code == 422 and "'cancelled'" in r.json()["detail"][0]["msg"]  # the statuses named
        for bad in ("limit=0", "limit=1001", "before=0", "before=x"):
            assert client.get(f"/api/orders?{bad}").status_code == 422, bad


def test_bad_requests_are_answered_with_what_is_wrong(served):
    client, *_ = served
    r = client.post("/api/orders", json={"items": ["support", "teapot"]})
    (error,) = r.json()["detail"]  # FastAPI's validation shape, naming the field and the ids
    assert r.status_code == 422 and error["loc"] == ["body", "items"]
    assert "unknown object id(s) teapot; known ids: support" in error["msg"]
    assert client.post("/api/orders", json={"items": []}).status_code == 422
    r = client.post("/api/orders", json={"items": ["l_1", "duck_1", "l_1"]})
    assert r.status_code == 422 and "object id(s) l_1 repeated in the order" in r.json()["detail"][0]["msg"]
    assert client.post("/api/orders", json={"items": ["l_1"], "mode": "fast"}).status_code == 422
    r = client.post("/api/orders", json={"items": ["l_1"], "mdoe": "step"})  # not an auto order by default
    (error,) = r.json()["detail"]
    assert (
        r.status_code == 422 and error["loc"] == ["body", "mdoe"] and error["msg"] == "Extra inputs are not permitted"
    )
    r = client.post("/api/orders", json={"items": ["l_1"] * 500})
    assert r.status_code == 422 and "object id(s) l_1 repeated in the order" in r.json()["detail"][0]["msg"]
    # longer than the catalog by a repeat: the repeat is named (a length limit said "at most 7 items")
    whole = ["support", "duck_1", "duck_2", "l_1", "l_2", "vase_1", "vase_2", "support"]
    r = client.post("/api/orders", json={"items": whole})
    assert r.status_code == 422 and "object id(s) support repeated in the order" in r.json()["detail"][0]["msg"]
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    assert any(p.get("properties", {}).get("items", {}).get("maxItems") == 7 for p in schema.values())
    assert client.get("/api/orders").json() == []  # none of them was queued
    r = client.get("/api/orders/999")
    assert r.status_code == 404 and r.json()["detail"] == "no order 999"
    assert client.get("/api/catalog/teapot").status_code == 404
    r = client.post("/api/station/approve")
    assert r.status_code == 409 and "cannot approve while idle" in r.json()["detail"]
    assert client.post("/api/station/dance").status_code == 422


def test_a_method_a_route_does_not_take_is_a_405_naming_the_ones_it_does(served):
    # a GET on an action fell through to the console's static files and read "Not Found"
    client, *_ = served
    r = client.get("/api/orders/1/cancel")
    assert r.status_code == 405 and r.headers["allow"] == "POST"
    assert r.json()["detail"] == "GET is not allowed on /api/orders/1/cancel: use POST"
    r = client.delete("/api/orders")
    assert r.status_code == 405 and r.headers["allow"] == "GET, POST"
    assert client.get("/api/station/abort").status_code == 405
    r = client.get("/api/ordrs")
    assert r.status_code == 404 and r.json()["detail"] == "no API route /api/ordrs"
    assert TestClient(client.app).get("/api/orders/1/cancel").status_code == 401  # the token first
    assert client.get("/api/orders").status_code == 200 and client.get("/").status_code == 200


def test_the_token_guards_everything_but_health(served):
    client, *_ = served
    bare = TestClient(client.app)
    assert bare.get("/api/health").json() == {"status": "ok", "station": "idle", "viewer_port": None}
    assert bare.get("/api/orders").status_code == 401
    # the scheme is case-insensitive (RFC 9110); the token is not, nor is another scheme taken
    assert bare.get("/api/orders", headers={"Authorization": "bearer s3cret"}).status_code == 200
    for wrong in ("Bearer S3CRET", "Basic s3cret", "s3cret", "Bearer"):
        assert bare.get("/api/orders", headers={"Authorization": wrong}).status_code == 401, wrong
    support = client.get("/api/catalog").json()[0]
    assert support["id"] == "support" and support["friction"] == 0.6  # as printed/catalog.yaml gives it
    # rounded to 0.1 mm, as `catalog show` prints it (the float of metres x 1000 read 75.99999755...)
    assert (
        all(round(v, 1) == v for v in support["extents_mm"])
        and round(support["volume_cm3"], 1) == support["volume_cm3"]
    )
    # the console's static files are public; what they fetch is not
    page = bare.get("/")
    assert page.status_code == 200 and "<title>densepack console</title>" in page.text
    assert "connectEvents" in bare.get("/console.js").text
    assert client.get("/api/sequences").json()["optimized"][:2] == ["support", "duck_1"]
    assert "ycb" not in client.get("/api/sequences").json()  # its objects are not in this catalog


def test_a_supervised_order_waits_for_approval_and_refuses_other_actions(served):
    client, *_ = served
    order = client.post("/api/orders", json={"items": ["l_1"], "mode": "supervised"}).json()
    deadline = time.monotonic() + 10
    while client.get("/api/station").json()["state"] != "awaiting_approval":
        assert time.monotonic() < deadline
        time.sleep(0.01)
    station = client.get("/api/station").json()
    assert station["order_id"] == order["id"] and station["held"] and station["last_plan"]["terms"] == {"volume": 0.1}
    r = client.post("/api/station/resume")
    assert r.status_code == 409 and r.json()["detail"] == "cannot resume while awaiting_approval"
    assert client.post("/api/station/approve").json() == {"action": "approve", "was": "awaiting_approval"}
    _wait_status(client, order["id"], {"done"})


def _events_until_a_placement(tmp_path, config, loop_factory, items) -> list[str]:
    """The event stream's frames, as sent, of a console on loopback (uvicorn, not the TestClient,
    whose websocket close raced its cancel and failed 2 of 6 runs on a loaded machine) until the
    first placement."""
    server = config.server.model_copy(
        update={"port": 0, "viewer_port": None, "token": "s3cret", "db_url": f"sqlite:///{tmp_path / 'live.db'}"}
    )
    with Serving(config.model_copy(update={"server": server}), loop_factory=loop_factory) as serving:
        url = serving.url.replace("http://", "ws://") + "/api/events?token=s3cret"
        with connect(url, open_timeout=10) as ws:
            headers = {"Authorization": "Bearer s3cret"}
            assert httpx.post(serving.url + "/api/orders", json={"items": items}, headers=headers, timeout=5).is_success
            frames: list[str] = []
            while not frames or json.loads(frames[-1])["type"] != "placement":
                frames.append(str(ws.recv(timeout=10)))
    return frames


def test_the_event_stream_is_refused_without_the_token(tmp_path, config):
    # every websocket test passed the token or turned it off: the check could go unseen, and the
    # stream shows every order's events to whoever connects
    server = config.server.model_copy(
        update={"port": 0, "viewer_port": None, "token": "s3cret", "db_url": f"sqlite:///{tmp_path / 'guard.db'}"}
    )
    with Serving(config.model_copy(update={"server": server}), loop_factory=lambda o, f: ScriptedLoop()) as serving:
        base = serving.url.replace("http://", "ws://") + "/api/events"
        for url in (base, base + "?token=S3CRET", base + "?token="):
            with pytest.raises(InvalidStatus) as refused, connect(url, open_timeout=10):
                pass
            assert refused.value.response.status_code == 403  # closed before the handshake's accept
        with connect(base + "?token=s3cret", open_timeout=10) as ws:  # the right one is let in
            assert ws.protocol.state.name == "OPEN"


def test_the_websocket_streams_state_changes_and_placements(tmp_path, config):
    seen = [json.loads(f) for f in _events_until_a_placement(tmp_path, config, lambda o, f: ScriptedLoop(), ["l_1"])]
    states = [e["to"] for e in seen if e["type"] == "state"]
    assert states[:2] == ["perceiving", "planning"] and "executing" in states
    # CMA-ES progress per generation arrives between planning and the plan, with best and sigma
    kinds = [e["type"] for e in seen]
    progress = [e for e in seen if e["type"] == "progress"]
    assert progress == [{"order_id": 1, "type": "progress", "k": 0, "generation": 1, "best": 0.5, "sigma": 0.9}]
    assert kinds.index("progress") < kinds.index("plan") < kinds.index("phase") < kinds.index("placement")
    phases = [e["phase"] for e in seen if e["type"] == "phase"]
    assert phases == ["pick", "descend", "release", "push"]


def test_a_placement_perception_failed_on_streams_as_json_a_browser_parses(tmp_path, config):
    # an unplanned placement's score is inf: json.dumps sent `Infinity`, JSON.parse threw, and the
    # page never showed "no object found"
    class Unseen(ScriptedLoop):
        def verify(self, k, failure):
            return {**super().verify(k, failure), "score": float("inf"), "z_star": float("nan")}

    def strict(token):
        raise ValueError(f"{token} is not JSON")

    unseen = lambda o, f: Unseen(failures={("perceive", 0): "no object found"})  # noqa: E731
    last = json.loads(_events_until_a_placement(tmp_path, config, unseen, ["l_1"])[-1], parse_constant=strict)
    assert last["placement"]["failure"] == "no object found"
    assert last["placement"]["score"] is None and last["placement"]["z_star"] is None


def test_a_client_that_stops_reading_is_let_go_not_queued_for_ever():
    # each client's queue grew without bound: a browser tab asleep in the background held every
    # progress event of every order in the server's memory
    import asyncio

    from server.app import EventHub

    hub = EventHub()
    loop = asyncio.new_event_loop()
    try:
        asleep, awake = hub.subscribe(loop), hub.subscribe(loop)
        for i in range(EventHub.BACKLOG + 5):
            hub._fan_out(str(i))
            if awake.qsize() > 10:  # this one reads
                while not awake.empty():
                    awake.get_nowait()
        assert asleep not in hub.queues and awake in hub.queues
        held = [asleep.get_nowait() for _ in range(asleep.qsize())]
        assert len(held) == EventHub.BACKLOG + 1 and held[-1] is None  # the farewell ends its connection
        assert held[:2] == ["0", "1"]
    finally:
        loop.close()


def test_a_cancelled_queued_order_never_runs(served):
    client, _, runner, loops = served
    gate = threading.Event()
    runner.loop_factory = lambda order, finished: loops.append(ScriptedLoop(gate=gate)) or loops[-1]
    first = client.post("/api/orders", json={"items": ["l_1"]}).json()
    second = client.post("/api/orders", json={"items": ["duck_1"]}).json()
    assert client.post(f"/api/orders/{second['id']}/cancel").json()["status"] == "cancelled"
    gate.set()
    _wait_status(client, first["id"], {"done"})
    assert client.get(f"/api/orders/{second['id']}").json()["status"] == "cancelled" and len(loops) == 1
    assert client.post(f"/api/orders/{second['id']}/cancel").status_code == 409


def test_after_a_restart_an_interrupted_order_resumes_at_its_first_unfinished_object(tmp_path, printed):
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["support", "duck_1", "l_1"], "given", "auto")
    store.set_status(order.id, "running")
    store.record_event(order.id, {"type": "placement", "k": 0, "placement": {"k": 0, "failure": None}})
    loops = []
    runner = Runner(Store(url), lambda o, finished: loops.append((finished, ScriptedLoop())) or loops[-1][1])
    runner.start()
    try:
        stored_status(store, order.id, {"done"})
    finally:
        runner.stop()
    finished, loop = loops[0]
    assert finished == [{"k": 0, "failure": None}]
    assert [c for c in loop.calls if c[0] == "perceive"] == [("perceive", 1), ("perceive", 2)]
    assert [p["k"] for p in store.placements(order.id)] == [0, 1, 2]


def test_an_order_whose_station_cannot_start_fails_and_the_queue_goes_on(served):
    client, _, runner, loops = served

    def factory(order, finished):
        if order.items == ["teapot"]:  # e.g. queued under another catalog before a restart
            raise KeyError("unknown object id(s) teapot; known ids: duck_1, ...")
        loops.append(ScriptedLoop())
        return loops[-1]

    runner.loop_factory = factory
    first = client.post("/api/orders", json={"items": ["l_1"]}).json()
    # the API checks items against the catalog: the bad order is written as a restart would find it
    bad = runner.store.add_order(["teapot"], "given", "auto")
    after = client.post("/api/orders", json={"items": ["duck_1"]}).json()
    failed = _wait_status(client, bad.id, {"failed", "done"})
    assert failed["status"] == "failed"
    assert failed["detail"] == "the station could not start: unknown object id(s) teapot; known ids: duck_1, ..."
    assert _wait_status(client, after["id"], {"done", "failed"})["status"] == "done"
    assert client.get(f"/api/orders/{first['id']}").json()["status"] == "done"
    assert client.get("/api/health").json()["station"] == "idle"


def test_a_cancel_while_the_station_is_being_built_aborts_the_order(served):
    client, _, runner, loops = served
    first = client.post("/api/orders", json={"items": ["l_1"]}).json()
    _wait_status(client, first["id"], {"done"})
    building, release = threading.Event(), threading.Event()

    def slow_factory(order, finished):
        building.set()
        release.wait(5)  # a station process takes seconds to start
        loops.append(ScriptedLoop())
        return loops[-1]

    runner.loop_factory = slow_factory
    second = client.post("/api/orders", json={"items": ["duck_1"]}).json()
    assert building.wait(5)
    # the finished order's station is not shown as this one's: this one is starting
    station = client.get("/api/station").json()
    assert (station["state"], station["order_id"], station["mode"], station["k"]) == (
        "starting",
        second["id"],
        "auto",
        None,
    )
    assert client.get("/api/health").json()["station"] == "running"
    r = client.post("/api/station/pause")
    assert r.status_code == 409
    assert (
        r.json()["detail"]
        == f"cannot pause while starting: order {second['id']}'s station is being built; try again in a moment"
    )
    r = client.post(f"/api/orders/{second['id']}/cancel")
    assert r.status_code == 200
    assert (r.json()["status"], r.json()["detail"]) == (
        "running",
        "aborting: the station stops at its next phase boundary",
    )
    release.set()
    assert _wait_status(client, second["id"], {"aborted", "done", "failed"})["status"] == "aborted"
    assert not any(c[0] == "perceive" for c in loops[-1].calls)
    assert client.post(f"/api/orders/{second['id']}/cancel").status_code == 409


def test_an_order_cancelled_while_its_station_starts_is_aborted_though_the_start_then_fails(served):
    # the cancel answered "aborting", and the order then read "failed: the station could not start"
    client, _, runner, _ = served
    building, release = threading.Event(), threading.Event()

    def failing_factory(order, finished):
        building.set()
        release.wait(5)
        raise RuntimeError("camera 'd455' did not connect")

    runner.loop_factory = failing_factory
    order = client.post("/api/orders", json={"items": ["duck_1"]}).json()
    assert building.wait(5)
    assert client.post(f"/api/orders/{order['id']}/cancel").json()["detail"].startswith("aborting")
    release.set()
    ended = _wait_status(client, order["id"], {"aborted", "failed"})
    assert (ended["status"], ended["detail"]) == (
        "aborted",
        "aborted while its station started; the station could not start: camera 'd455' did not connect",
    )
    assert client.get("/api/health").json()["station"] == "idle"


def test_a_resumed_order_that_failed_an_object_before_the_restart_ends_failed(tmp_path):
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["support", "duck_1"], "given", "auto")
    store.set_status(order.id, "running")
    failed = {"k": 0, "failure": "optimizer-infeasible"}
    store.record_event(order.id, {"type": "placement", "k": 0, "placement": failed})
    runner = Runner(Store(url), lambda o, finished: ScriptedLoop())
    runner.start()
    try:
        stored_status(store, order.id, {"done", "failed"})
    finally:
        runner.stop()
    assert store.order(order.id).status == "failed"
    assert [p["k"] for p in store.placements(order.id)] == [0, 1]


def test_an_abort_while_the_station_is_being_built_is_taken_from_the_station_route(served):
    client, _, runner, loops = served
    building, release = threading.Event(), threading.Event()

    def slow_factory(order, finished):
        building.set()
        release.wait(5)
        loops.append(ScriptedLoop())
        return loops[-1]

    runner.loop_factory = slow_factory
    order = client.post("/api/orders", json={"items": ["duck_1"]}).json()
    assert building.wait(5)
    assert client.post("/api/station/abort").json() == {"action": "abort", "was": "starting"}
    release.set()
    assert _wait_status(client, order["id"], {"aborted", "done", "failed"})["status"] == "aborted"
    assert not any(c[0] == "perceive" for c in loops[-1].calls)


def _until_state(store, order_id, state, timeout=10.0):
    deadline = time.monotonic() + timeout
    while store.last_state(order_id) != state:
        assert time.monotonic() < deadline, f"order {order_id} never went {state}: it is {store.last_state(order_id)}"
        time.sleep(0.01)


def test_a_shutdown_stops_the_arm_and_leaves_the_running_order_to_resume(tmp_path):
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    gate = threading.Event()
    first = ScriptedLoop(gate=gate)
    runner = Runner(Store(url), lambda o, finished: first)
    runner.start()
    order = store.add_order(["support", "duck_1"], "given", "auto")
    runner.notify()
    _until_state(store, order.id, "planning")
    runner.stop()  # what Ctrl-C and SIGTERM do to `densepack serve`
    gate.set()
    assert first.stopped == 1  # the arm is stopped at once, as an abort stops it
    assert store.order(order.id).status == "running"
    assert "aborted" not in [e["to"] for e in store.events(order.id) if e["type"] == "state"]
    # the next start resumes it by re-perceiving, and says so in its timeline
    loops = []
    runner = Runner(Store(url), lambda o, finished: loops.append(ScriptedLoop()) or loops[-1])
    runner.start()
    try:
        stored_status(store, order.id, {"done"})
    finally:
        runner.stop()
    assert [c for c in loops[0].calls if c[0] == "perceive"] == [("perceive", 0), ("perceive", 1)]
    where = "interrupted while planning at object 1 of 2"
    interrupted = [e for e in store.events(order.id) if e["type"] in ("shutdown", "interrupted")]
    assert interrupted == [  # an orderly stop says so on the timeline; a crash leaves only the second
        {
            "type": "shutdown",
            "k": 0,
            "phase": None,
            "detail": "the console shut down; the order resumes when it starts again",
        },
        {"type": "interrupted", "detail": f"{where}; resumes by re-perceiving"},
    ]
    # done, and its row still says it was interrupted, as its timeline does
    assert store.order(order.id).detail == f"done; resumed after it was {where}"


@pytest.mark.parametrize("waiting", ["paused", "faulted"])
def test_an_order_waiting_for_the_operator_when_the_console_went_down_comes_back_paused(tmp_path, waiting):
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    store = Store(url)
    order = store.add_order(["support", "duck_1"], "given", "auto")
    # as a crash leaves it: running, object 0 down, the station last waiting for the operator
    store.set_status(order.id, "running")
    store.record_event(order.id, {"type": "placement", "k": 0, "placement": {"k": 0, "failure": None}})
    store.record_event(order.id, {"type": "state", "from": "executing", "to": waiting, "k": 1, "phase": "descend"})
    loops = []
    runner = Runner(Store(url), lambda o, finished: loops.append(ScriptedLoop()) or loops[-1])
    runner.start()
    try:
        _until_state(store, order.id, "paused")
        time.sleep(0.1)
        assert loops[0].calls == [] and runner.station.snapshot().k == 1  # nothing moved
        runner.station.act("resume")
        stored_status(store, order.id, {"done"})
    finally:
        runner.stop()
    assert [c for c in loops[0].calls if c[0] == "perceive"] == [("perceive", 1)]


def test_a_console_with_a_websocket_client_connected_shuts_down(tmp_path, config):
    server = config.server.model_copy(
        update={"port": 0, "viewer_port": None, "token": None, "db_url": f"sqlite:///{tmp_path / 'ws.db'}"}
    )
    serving = Serving(config.model_copy(update={"server": server}), loop_factory=lambda o, f: ScriptedLoop())
    with serving:
        ws = connect(serving.url.replace("http://", "ws://") + "/api/events", open_timeout=10)
        httpx.post(serving.url + "/api/orders", json={"items": ["l_1"]}, timeout=5)
        assert json.loads(ws.recv(timeout=10))["type"] == "state"  # the stream is live
    assert not serving._thread.is_alive()  # the server did not wait on the client for ever
    # the client is told the server went away, after the events already sent
    with pytest.raises(ConnectionClosed) as closed:
        while True:
            ws.recv(timeout=5)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1012  # service restart


def test_an_order_aborted_at_a_fault_says_why_in_its_detail_and_summary(tmp_path):
    # it read aborted with an empty detail and station_fault null: the fault lived only in its timeline
    store = Store(f"sqlite:///{tmp_path / 'densepack.db'}")
    order = store.add_order(["support", "duck_1"], "given", "auto")
    runner = Runner(store, lambda o, finished: ScriptedLoop(faults={("descend", 1): True}))
    runner.start()
    try:
        _until_state(store, order.id, "faulted")
        runner.station.act("abort")
        stored_status(store, order.id, {"aborted"})
    finally:
        runner.stop()  # after the order's end is written
    ended = store.order(order.id)
    fault = "camera 'd455' returned no depth during descend"
    assert ended.detail == f"aborted at a station fault: {fault}"
    assert ended.summary["station_fault"] == fault and ended.summary["objects_packed"] == 1
