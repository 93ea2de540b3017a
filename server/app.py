"""The REST API under /api and the event WebSocket, over the runner, the store and the catalog.

Every response has a pydantic model (OpenAPI at /docs). An operator action the station's state
does not allow is answered 409 with the state named; an unknown id 404 naming it; an order with
unknown catalog ids 422 listing them. With a token configured (DENSEPACK_TOKEN), every route
but /api/health needs `Authorization: Bearer <token>` (the WebSocket: `?token=`).
"""

from __future__ import annotations

import asyncio
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import (
    APIRouter,
    Depends,
    FastAPI,
    Header,
    HTTPException,
    Query,
    Request,
    Response,
    WebSocket,
    status,
)
from fastapi import Path as PathParam
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, JsonValue, field_validator
from pydantic_core import to_json
from starlette.routing import Match

from core.catalog import Catalog
from core.sequencing import SEQUENCES, largest_first
from server.db import Order, OrderStatus
from server.runner import Runner
from server.station import Action, ActionRefused


class OrderIn(BaseModel):
    model_config = ConfigDict(extra="forbid")  # a misspelt field ("mdoe") is a 422, not a silent default

    items: list[str] = Field(min_length=1, description="catalog ids, in order")
    sequencing: Literal["given", "largest-first"] = "given"
    mode: Literal["auto", "supervised", "step"] = "auto"


def order_model(catalog: Catalog) -> type[OrderIn]:
    """OrderIn whose schema lists this catalog's ids and whose validation names unknown or repeated ones
    (a 422 in FastAPI's usual shape, like every other invalid body)."""
    ids = list(catalog.ids)

    class CatalogOrder(OrderIn):
        items: list[str] = Field(
            min_length=1,
            description="catalog ids, in order",
            # each id once: in the schema, while the validator names what is repeated (a length
            # limit ran first and said only "at most 7 items")
            json_schema_extra={"items": {"enum": list[JsonValue](ids)}, "uniqueItems": True, "maxItems": len(ids)},
        )

        @field_validator("items")
        @classmethod
        def _known(cls, items: list[str]) -> list[str]:
            problem = catalog.order_problem(items)
            if problem is not None:
                raise ValueError(problem)
            return items

    return CatalogOrder


#: order ids are SQLite integers: anything else is a 422, not a database error
OrderId = Annotated[int, PathParam(ge=1, le=2**63 - 1, description="the order's id")]
#: orders one GET /api/orders returns unless asked (`limit`), and the most it returns
DEFAULT_PAGE, MAX_PAGE = 100, 1000


class Problem(BaseModel):
    """Every error but a 422 validation error: what is wrong, in words."""

    detail: str


class OrderOut(BaseModel):
    id: int
    items: list[str]
    sequencing: str
    mode: str
    status: str
    detail: str
    summary: dict[str, Any] | None
    created_at: datetime = Field(description="when it was submitted (UTC)")
    updated_at: datetime = Field(description="when its status or detail last changed (UTC)")


class CatalogItem(BaseModel):
    id: str
    volume_cm3: float = Field(description="the mesh's volume, to 0.1 cm3")
    mass: float = Field(description="kg, as the catalog gives it")
    friction: float = Field(description="as the catalog gives it")
    extents_mm: list[float] = Field(description="axis-aligned size in the object's frame, to 0.1 mm")
    grasp_generated: bool


class StationOut(BaseModel):
    state: str
    mode: str | None
    order_id: int | None
    k: int | None
    phase: str | None
    held: bool
    fault: str | None
    last_plan: dict[str, Any] | None


class ActionOut(BaseModel):
    action: str
    was: str


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    station: str
    viewer_port: int | None = Field(default=None, description="port of the live 3D view (viser), if it runs")


#: /api/station's state while a claimed order's station is being built (the simulator loading)
STARTING = "starting"

#: the browser console, served at /
WEB = Path(__file__).resolve().parents[1] / "web"


def _order_out(o: Order) -> OrderOut:
    return OrderOut(
        id=o.id,
        items=o.items,
        sequencing=o.sequencing,
        mode=o.mode,
        status=o.status,
        detail=o.detail,
        summary=o.summary,
        created_at=o.created_at.replace(tzinfo=UTC),  # stored naive, in UTC
        updated_at=o.updated_at.replace(tzinfo=UTC),
    )


class EventHub:
    """Fans the station's events out to the WebSocket clients: each event is serialised once and
    handed to the event loop once, however many clients listen (CMA-ES progress comes at the
    rate of the planner's generations)."""

    #: events a client may fall behind by: a client that stops reading is then let go (its queue
    #: grew without bound); the console reconnects and reads the station again
    BACKLOG = 1000

    def __init__(self) -> None:
        self.queues: set[asyncio.Queue[str | None]] = set()
        self.loop: asyncio.AbstractEventLoop | None = None

    def subscribe(self, loop: asyncio.AbstractEventLoop) -> asyncio.Queue[str | None]:
        self.loop = loop
        queue: asyncio.Queue[str | None] = asyncio.Queue(maxsize=self.BACKLOG + 1)  # + the farewell
        self.queues.add(queue)
        return queue

    def unsubscribe(self, queue: asyncio.Queue[str | None]) -> None:
        self.queues.discard(queue)

    def publish(self, event: dict[str, Any]) -> None:
        """Called from the station's thread."""
        if self.queues and self.loop is not None and not self.loop.is_closed():
            # inf and nan as null, as the REST responses have them: json.dumps writes `Infinity`
            # (an unplanned placement's score), which the browser's JSON.parse rejects, frame and all
            self.loop.call_soon_threadsafe(self._fan_out, to_json(event, inf_nan_mode="null").decode())

    def _fan_out(self, text: str) -> None:
        for queue in list(self.queues):
            if queue.qsize() >= self.BACKLOG:
                self.queues.discard(queue)
                queue.put_nowait(None)  # into the slot kept for it: its connection ends there
            else:
                queue.put_nowait(text)


def create_app(
    runner: Runner, catalog: Catalog, token: str | None = None, *, viewer_port: int | None = None
) -> FastAPI:
    store = runner.store

    def authorised(authorization: str | None = Header(default=None)) -> None:
        scheme, _, given = (authorization or "").partition(" ")
        if token and (scheme.lower() != "bearer" or given.strip() != token):  # the scheme is case-insensitive
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing or wrong bearer token")

    no_token: dict[int | str, dict[str, Any]] = {401: {"model": Problem, "description": "no or a wrong bearer token"}}
    api = APIRouter(prefix="/api", dependencies=[Depends(authorised)], responses=no_token)
    missing: dict[int | str, dict[str, Any]] = {404: {"model": Problem, "description": "no such order or object"}}
    refused: dict[int | str, dict[str, Any]] = {
        409: {"model": Problem, "description": "not allowed in the current state"}
    }

    def get_order(order_id: OrderId) -> Order:
        order = store.order(order_id)
        if order is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no order {order_id}")
        return order

    def create_order(body: OrderIn) -> OrderOut:
        items = body.items
        if body.sequencing == "largest-first":
            items = [o.id for o in largest_first([catalog[i] for i in items])]
        order = store.add_order(items, body.sequencing, body.mode)
        runner.notify()
        return _order_out(order)

    create_order.__annotations__["body"] = order_model(catalog)  # the catalog's ids in the schema
    api.post("/orders", status_code=status.HTTP_201_CREATED, response_model=OrderOut)(create_order)

    @api.get("/orders", response_model=list[OrderOut])
    def list_orders(
        request: Request,
        response: Response,
        statuses: Annotated[list[OrderStatus], Query(alias="status")] = [],  # noqa: B006
        before: Annotated[int | None, Query(ge=1, le=2**63 - 1, description="only orders with a lower id")] = None,
        limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = DEFAULT_PAGE,
    ) -> list[OrderOut]:
        """The newest `limit` orders (with one of the given statuses, below `before`), oldest
        first; where older ones remain, a `Link: <...>; rel="next"` header reads the page before."""
        rows = store.orders(statuses=statuses, before=before, limit=limit + 1)
        if len(rows) > limit:  # the one extra row says an older page exists
            rows = rows[1:]
            older = request.url.include_query_params(before=rows[0].id, limit=limit)
            response.headers["Link"] = f'<{older}>; rel="next"'
        return [_order_out(o) for o in rows]

    @api.get("/orders/{order_id}", response_model=OrderOut, responses=missing)
    def read_order(order_id: OrderId) -> OrderOut:
        return _order_out(get_order(order_id))

    @api.post("/orders/{order_id}/cancel", response_model=OrderOut, responses=missing | refused)
    def cancel_order(order_id: OrderId) -> OrderOut:
        """Cancel a queued order, or abort the running one: it then reads running with detail
        'aborting' until the station stops at its next phase boundary."""
        get_order(order_id)
        try:
            outcome = runner.cancel(order_id)
        except ValueError as err:
            raise HTTPException(status.HTTP_409_CONFLICT, str(err)) from None
        out = _order_out(get_order(order_id))
        if outcome == "aborting" and out.status == "running":
            out.detail = "aborting: the station stops at its next phase boundary"
        return out

    @api.get("/runs/{order_id}", response_model=list[dict[str, Any]], responses=missing)
    def read_run(order_id: OrderId) -> list[dict[str, Any]]:
        get_order(order_id)
        return store.placements(order_id)

    @api.get("/orders/{order_id}/events", response_model=list[dict[str, Any]], responses=missing)
    def read_events(order_id: OrderId) -> list[dict[str, Any]]:
        """The order's timeline: state changes, plans, phases, placements (oldest first), each
        with `at`, when it was recorded (UTC)."""
        get_order(order_id)
        return store.events(order_id, timed=True)

    @api.get("/sequences", response_model=dict[str, list[str]])
    def list_sequences() -> dict[str, list[str]]:
        """The paper's named sequences whose objects are all in this catalog."""
        return {name: list(ids) for name, ids in SEQUENCES.items() if all(i in catalog.objects for i in ids)}

    @api.get("/catalog", response_model=list[CatalogItem])
    def list_catalog() -> list[CatalogItem]:
        return [_catalog_item(catalog, i) for i in catalog.ids]

    @api.get("/catalog/{object_id}", response_model=CatalogItem, responses=missing)
    def read_catalog_item(object_id: str) -> CatalogItem:
        if object_id not in catalog.objects:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"unknown object id {object_id!r}")
        return _catalog_item(catalog, object_id)

    @api.get("/station", response_model=StationOut)
    def read_station() -> StationOut:
        """The station's state; `starting` while a claimed order's station is being built."""
        station, order_id = runner.current()
        if order_id is None:
            return StationOut(
                state="idle", mode=None, order_id=None, k=None, phase=None, held=False, fault=None, last_plan=None
            )
        if station is None:
            order = store.order(order_id)
            return StationOut(
                state=STARTING,
                mode=order.mode if order else None,
                order_id=order_id,
                k=None,
                phase=None,
                held=False,
                fault=None,
                last_plan=None,
            )
        snap = station.snapshot()
        return StationOut(
            state=snap.state.value,
            mode=snap.mode.value,
            order_id=order_id,
            k=snap.k,
            phase=snap.phase,
            held=snap.held,
            fault=snap.fault,
            last_plan=snap.last_plan,
        )

    @api.post("/station/{action}", response_model=ActionOut, responses=refused)
    def station_action(action: Action) -> ActionOut:
        station, order_id = runner.current()
        if order_id is None:
            raise HTTPException(status.HTTP_409_CONFLICT, f"cannot {action.value} while idle: no order is running")
        if station is None:
            if action is Action.ABORT:  # taken now: the station aborts as soon as it exists
                try:
                    runner.cancel(order_id)
                except (KeyError, ValueError) as err:
                    raise HTTPException(status.HTTP_409_CONFLICT, f"cannot abort: {err}") from None
                return ActionOut(action=action.value, was=STARTING)
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                f"cannot {action.value} while starting: order {order_id}'s station is being built; "
                "try again in a moment",
            )
        try:
            was = station.act(action)
        except ActionRefused as err:
            raise HTTPException(status.HTTP_409_CONFLICT, str(err)) from None
        return ActionOut(action=action.value, was=was.value)

    app = FastAPI(title="densepack", description="Operator console API of the densepack packing station")

    @app.get("/api/health", response_model=Health)
    def health() -> Health:
        return Health(station="running" if runner.order_id is not None else "idle", viewer_port=viewer_port)

    app.include_router(api)

    hub = EventHub()
    runner.listeners.append(hub.publish)

    @app.websocket("/api/events")
    async def events(ws: WebSocket) -> None:
        if token and ws.query_params.get("token") != token:
            await ws.close(code=4401)
            return
        await ws.accept()
        queue = hub.subscribe(asyncio.get_running_loop())

        async def forward() -> None:
            while (text := await queue.get()) is not None:
                await ws.send_text(text)
            await ws.close(code=1013, reason="fell too far behind the event stream; reconnect")

        async def until_closed() -> None:
            # the close comes in as a message: a handler that only sends would never see the
            # client leave or the server shut down, and would hold the shutdown up for ever
            while (await ws.receive())["type"] != "websocket.disconnect":
                pass

        tasks = [asyncio.create_task(forward()), asyncio.create_task(until_closed())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)  # a send to a closed socket ends here
            hub.unsubscribe(queue)

    @app.api_route(
        "/api/{rest:path}",
        methods=["GET", "POST", "PUT", "PATCH", "DELETE"],
        include_in_schema=False,
        dependencies=[Depends(authorised)],
    )
    def no_such_route(request: Request) -> None:
        """An /api path no route takes with this method: 405 naming the methods it takes, else
        404. Without it, a GET on an action fell through to the console's files: "Not Found"."""
        scope = {"type": "http", "path": request.url.path, "method": ""}
        allowed = sorted(
            {
                method
                for route in [*api.routes, *app.routes]  # the router's routes sit in app.routes unlisted
                if isinstance(route, APIRoute)
                and route.endpoint is not no_such_route
                and route.matches(scope)[0] != Match.NONE
                for method in route.methods or ()
            }
        )
        if allowed:
            raise HTTPException(
                status.HTTP_405_METHOD_NOT_ALLOWED,
                f"{request.method} is not allowed on {request.url.path}: use {', '.join(allowed)}",
                headers={"Allow": ", ".join(allowed)},
            )
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no API route {request.url.path}")

    app.mount("/", StaticFiles(directory=WEB, html=True), name="console")
    return app


def _catalog_item(catalog: Catalog, object_id: str) -> CatalogItem:
    o = catalog[object_id]
    lo, hi = o.bounds
    return CatalogItem(
        id=o.id,
        volume_cm3=round(o.volume * 1e6, 1),
        mass=o.mass,
        friction=o.friction,
        extents_mm=[round(float(v) * 1000, 1) for v in hi - lo],
        grasp_generated=o.grasp.generated,
    )
