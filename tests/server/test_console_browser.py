"""The operator console in a real browser (Playwright driving Debian's headless Chromium) against the
real server on loopback, packing the Optimized sequence on the simulated Panda."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Page, sync_playwright

from core.objective import TERMS
from core.sequencing import SEQUENCES
from robot.loop import PlanOutcome
from server.db import Store
from server.serve import Serving
from tests.server.scripted import ScriptedLoop

#: the headless shell (Debian's chromium-headless-shell): the full browser run headless keeps its
#: own UI's renderer spinning a core, which starves the station on a small machine. Where Debian's
#: is missing (Ubuntu has no such package) Playwright's own headless shell, which `make browser`
#: installs there
CHROMIUM = Path("/usr/lib/chromium/chromium-headless-shell")
ROOT = Path(__file__).resolve().parents[2]
SCREENSHOT = ROOT / "var" / "screenshots" / "console.png"
TOKEN = "operator-s3cret"
#: no GPU here: no GPU process, one renderer, no background services (each costs CPU the station needs)
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--renderer-process-limit=1",
    "--disable-extensions",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-default-apps",
]


@pytest.fixture
def console(tmp_path, sim_config):
    server = sim_config.server.model_copy(
        update={"port": 0, "viewer_port": 0, "token": TOKEN, "db_url": f"sqlite:///{tmp_path / 'console.db'}"}
    )
    with Serving(sim_config.model_copy(update={"server": server})) as serving:
        yield serving


@pytest.fixture
def page():
    with sync_playwright() as p:
        own = {"executable_path": str(CHROMIUM)} if CHROMIUM.exists() else {}
        try:
            browser = p.chromium.launch(args=CHROMIUM_ARGS, **own)
        except Exception as err:  # playwright's Error: no browser at all
            pytest.fail(
                f"the browser test needs a headless Chromium ({CHROMIUM}, or Playwright's): make browser ({err})"
            )
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        # what the page said, shown by pytest when the test fails: a spinning or erroring page
        # is otherwise invisible from the test's side
        said: list[str] = []
        page.on("console", lambda m: said.append(f"{time.strftime('%X')} console.{m.type}: {m.text}"))
        page.on("pageerror", lambda e: said.append(f"{time.strftime('%X')} page error: {e}"))
        page.on("requestfailed", lambda r: said.append(f"{time.strftime('%X')} request failed: {r.url}"))
        yield page
        print(f"the page's last {min(len(said), 40)} of {len(said)} messages:", *said[-40:], sep="\n  ")
        browser.close()


def _scripted(tmp_path, sim_config, loop_factory) -> Serving:
    """A console on loopback whose orders run `loop_factory`'s loops; no 3D view."""
    server = sim_config.server.model_copy(
        update={"port": 0, "viewer_port": None, "token": TOKEN, "db_url": f"sqlite:///{tmp_path / 'console.db'}"}
    )
    return Serving(sim_config.model_copy(update={"server": server}), loop_factory=loop_factory)


def _sign_in(page: Page, url: str) -> None:
    """Open the console, give it the token, and wait until its event stream is live."""
    page.goto(url + "/")
    page.fill("#token", TOKEN)
    page.click("#token-save")
    page.wait_for_selector("#connection.on")


def _decide(page: Page, action: str, timeout: float) -> str:
    """Wait until the station holds for approval (then press `action`) or the order ends."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if page.locator("#summary").get_attribute("data-status") in ("done", "failed", "aborted"):
            return "ended"
        if page.is_enabled("#approve"):
            page.click(f"#{action}")
            page.wait_for_function("() => document.getElementById('approve').disabled")
            return action
        page.wait_for_timeout(250)
    raise AssertionError(f"no plan to approve within {timeout} s; station {page.inner_text('#state')}")


@pytest.mark.slow
@pytest.mark.timeout(480)  # ~2 min here alone; once (stop 32) the browser spun two cores for 12 min instead
def test_a_supervised_optimized_order_completes_from_the_browser(console, page):
    # the embedded 3D view renders continuously, in software here (no GPU): kept out of the page
    # while the order runs, so the browser does not starve the station; shown for the screenshot
    viewer = f"http://127.0.0.1:{console.console.view.port}/"
    # (a stand-in page, not an aborted load: Chromium keeps retrying a failed frame's load)
    page.route(
        f"{viewer}**", lambda route: route.fulfill(body="<p>the 3D view is held back</p>", content_type="text/html")
    )
    page.goto(console.url + "/")
    page.wait_for_selector("#error:not([hidden])")  # no token yet: the API refuses, and says so
    assert "needs a token" in page.inner_text("#error")
    page.fill("#token", TOKEN)
    page.click("#token-save")
    page.wait_for_selector("#connection.on")  # the event stream is live
    page.select_option("#preset", label="optimized (7 objects)")
    page.select_option("#mode", "supervised")
    page.click("#submit")

    decisions = [_decide(page, "reject", 120)]  # the first plan is rejected: replanned with a new seed
    while decisions[-1] != "ended":
        decisions.append(_decide(page, "approve", 180))
    page.wait_for_function("() => document.querySelectorAll('#results tbody tr').length === 7")

    with httpx.Client(base_url=console.url, headers={"Authorization": f"Bearer {TOKEN}"}) as api:
        order = api.get("/api/orders").json()[-1]
        runs = api.get(f"/api/runs/{order['id']}").json()
        events = api.get(f"/api/orders/{order['id']}/events").json()
    assert decisions.count("reject") == 1 and decisions.count("approve") == 7
    assert order["status"] in ("done", "failed") and order["items"] == list(SEQUENCES["optimized"])
    assert len([e for e in events if e["type"] == "plan" and e["k"] == 0]) == 2  # the rejected plan and its replan
    # the results table is the run, row by row, with the utilisation after each placement
    rows = [[c.inner_text() for c in r.locator("td").all()] for r in page.locator("#results tbody tr").all()]
    assert [r[1] for r in rows] == [p["object_id"] for p in runs] == list(SEQUENCES["optimized"])
    assert [r[2] for r in rows] == [p["failure"] or ("placed, fell over" if p["fell_over"] else "placed") for p in runs]
    assert [r[6] for r in rows] == [f"{100 * p['utilization']:.1f} %" for p in runs]
    assert f"utilisation {100 * order['summary']['utilization']:.1f} %" in page.inner_text("#summary")
    assert order["summary"]["objects_packed"] >= 5
    # the plan table and the convergence chart came from the live stream
    assert page.locator("#terms tbody tr").count() == len(TERMS)  # the objective's terms, one row each
    assert page.inner_text("#chart-caption").startswith("generation ")
    assert page.locator("#timeline li").count() > 7 * len(("perceiving", "planning", "executing", "verifying"))
    # the 3D view runs beside the API and shows what was packed
    assert page.get_attribute("#viewer", "src") == viewer
    assert httpx.get(viewer, timeout=5).status_code == 200
    shown = console.console.view.shown
    assert "/heightmap" in shown and "/placed/0" in shown and "/container" in shown
    page.unroute(f"{viewer}**")
    page.evaluate("() => { const v = document.getElementById('viewer'); v.src = v.src; }")
    page.frame_locator("#viewer").locator("canvas").first.wait_for(timeout=30000)
    page.wait_for_timeout(3000)  # a few frames of the scene
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOT), full_page=True)


@pytest.mark.timeout(120)
def test_why_an_order_failed_is_shown_in_the_queue_and_the_results(tmp_path, sim_config, page):
    def no_station(order, finished):  # e.g. a device or the station process that does not start
        raise KeyError("the Panda at 127.0.0.1 is unreachable")

    with _scripted(tmp_path, sim_config, no_station) as serving:
        _sign_in(page, serving.url)
        page.fill("#items", "support, l_1")
        page.click("#submit")
        reason = "the station could not start: the Panda at 127.0.0.1 is unreachable"
        row = page.locator("#queue tbody tr.order-failed")
        row.wait_for(timeout=15000)  # the queue refreshes every 5 s
        assert row.get_attribute("title") == reason
        row.click()
        page.wait_for_function(
            "(r) => document.getElementById('summary').textContent === `failed: ${r}`", arg=reason, timeout=5000
        )
        assert page.inner_text("#results-order").endswith(f"(failed): {reason}")


class NamedPlans(ScriptedLoop):
    """Plans named as the station's are; `hold` keeps plan() waiting until the test lets it go
    (every plan's, or only object `held_at`'s)."""

    def __init__(self, hold: threading.Event | None = None, held_at: int | None = None) -> None:
        super().__init__()
        self.hold, self.held_at = hold, held_at

    def plan(self, k, seed, progress):
        if self.hold is not None and self.held_at in (None, k):
            self.hold.wait(30)
        progress({"generation": 1, "best": 0.5, "sigma": 0.9})
        summary = {"object_id": "support", "planner": "cma", "feasible": True, "terms": {"volume": 0.1}, "score": 0.25}
        return PlanOutcome(True, summary | {"history": [0.5, 0.25]}, None)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_new_order_does_not_show_the_last_orders_plan(tmp_path, sim_config, page):
    hold = threading.Event()
    loops = [NamedPlans(), NamedPlans(hold)]
    with _scripted(tmp_path, sim_config, lambda o, f: loops.pop(0)) as serving:
        try:
            _sign_in(page, serving.url)
            page.select_option("#mode", "auto")
            page.fill("#items", "support")
            page.click("#submit")
            page.locator("#queue tbody tr.order-done").wait_for(timeout=15000)  # the queue refreshes every 5 s
            assert page.inner_text("#plan-object") == "support (cma, feasible)"  # from the stream's plan event
            assert page.inner_text("#score") == "0.2500"
            page.fill("#items", "l_1")
            page.click("#submit")
            # the second order is planning its first object: no plan of its own yet
            page.wait_for_function(
                "() => document.getElementById('order-id').textContent === '2' && "
                "document.getElementById('state').dataset.state === 'planning'",
                timeout=15000,
            )
            page.wait_for_function("() => document.getElementById('plan-object').textContent === ''", timeout=3000)
            assert page.inner_text("#score") == "–"
            assert page.locator("#terms tbody tr").count() == 0
        finally:
            hold.set()
        page.wait_for_function("() => document.getElementById('plan-object').textContent !== ''", timeout=15000)


@pytest.mark.timeout(120)
def test_a_page_opened_mid_plan_charts_only_that_plan_and_a_refused_action_clears_once_the_station_moves_on(
    tmp_path, sim_config, page
):
    # opened while object 2 was planned, the chart took object 1's finished history as object 2's
    # and appended object 2's generations to it; a refused action's banner stayed up all order
    hold = threading.Event()
    with _scripted(tmp_path, sim_config, lambda o, f: NamedPlans(hold, held_at=1)) as serving:
        try:
            _sign_in(page, serving.url)
            page.select_option("#mode", "auto")
            page.fill("#items", "support, l_1")
            page.click("#submit")
            page.wait_for_function(
                "() => document.getElementById('k').textContent === '2' && "
                "document.getElementById('state').dataset.state === 'planning'",
                timeout=15000,
            )
            page.reload()  # the operator opens the page now
            page.wait_for_function("() => ui.progressKey === '1:1'", timeout=10000)
            assert page.evaluate("() => ui.progress.length") == 0  # object 1's two generations are not this plan's
            # nor is object 1's plan the current one (the station's last_plan): it read as object 2's
            assert page.inner_text("#plan-object") == "" and page.inner_text("#score") == "–"
            page.evaluate("() => act('approve')")  # nothing awaits approval in auto mode: refused
            page.wait_for_function("() => !document.getElementById('error').hidden", timeout=5000)
            assert "cannot approve while planning" in page.inner_text("#error")
        finally:
            hold.set()
        page.wait_for_function("() => document.getElementById('error').hidden", timeout=10000)  # it moved on
        # the chart ends as object 2's finished history, and its plan is shown
        page.wait_for_function("() => ui.progress.map((p) => p.best).join() === '0.5,0.25'", timeout=10000)
        page.wait_for_function("() => document.getElementById('plan-object').textContent !== ''", timeout=10000)


@pytest.mark.timeout(120)
def test_the_queue_keeps_a_running_order_that_sixty_newer_finished_ones_push_off_the_newest_page(
    tmp_path, sim_config, page
):
    hold = threading.Event()
    with _scripted(tmp_path, sim_config, lambda o, f: NamedPlans(hold)) as serving:
        try:
            _sign_in(page, serving.url)
            page.select_option("#mode", "auto")
            page.fill("#items", "support")
            page.click("#submit")
            page.locator("#queue tbody tr.order-running").wait_for(timeout=15000)
            # another client's orders, finished: the console's newest-50 page no longer holds order 1
            other = Store(f"sqlite:///{tmp_path / 'console.db'}")  # the console's file (_scripted)
            for _ in range(60):
                other.set_status(other.add_order(["l_1"], "given", "auto").id, "done")
            other.engine.dispose()
            page.wait_for_function(
                "() => document.querySelectorAll('#queue tbody tr').length === 51", timeout=15000
            )  # the queue refreshes every 5 s
            ids = [int(r.get_attribute("data-order")) for r in page.locator("#queue tbody tr").all()]
            assert ids == [*range(61, 11, -1), 1]  # newest first, the running order last
            assert page.locator('#queue tbody tr[data-order="1"]').get_attribute("class") == "order-running"
        finally:
            hold.set()
