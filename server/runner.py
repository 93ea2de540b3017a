"""Runs queued orders one at a time through the station state machine, persisting as it goes.

`loop_factory(order, finished)` builds the placement loop for an order (the pybullet station
by default; `finished` holds the placements an interrupted run already made, which the loop
restores before it re-perceives). Every event is written to the store before the station moves
on and then handed to the listeners (the WebSocket)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol

from robot.loop import SceneView
from server.db import FINISHED, RUNNING, Order, Store
from server.station import Mode, PlacementLoop, State, Station


class OrderLoop(PlacementLoop, Protocol):
    def summary(self) -> dict[str, Any]:
        """The same summary as `densepack pack --json`, for what has been packed so far."""
        ...

    def close(self) -> None: ...


log = logging.getLogger(__name__)
#: per-generation CMA-ES progress is streamed, not stored (the plan keeps its convergence history)
STREAMED_ONLY = {"progress"}

LoopFactory = Callable[[Order, list[dict[str, Any]]], OrderLoop]


class Runner:
    def __init__(self, store: Store, loop_factory: LoopFactory, seed: int = 0) -> None:
        self.store, self.loop_factory, self.seed = store, loop_factory, seed
        self.listeners: list[Callable[[dict[str, Any]], None]] = []
        self.station: Station | None = None
        self.order_id: int | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.store.requeue_interrupted()
        self._thread = threading.Thread(target=self._work, name="densepack-station", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self.station is not None and self.station.state not in (State.DONE, State.FAILED, State.ABORTED):
            self.station.act("abort")
        if self._thread is not None:
            self._thread.join(timeout=30)

    def notify(self) -> None:
        """A new order is queued."""
        self._wake.set()

    def scene(self) -> SceneView | None:
        """The running order's station as the 3D view draws it (call from the station thread)."""
        station = self.station
        return station.loop.scene() if station is not None and self.order_id is not None else None

    def cancel(self, order_id: int) -> str:
        """Cancel a queued order, or abort the running one; the resulting status."""
        order = self.store.order(order_id)
        if order is None:
            raise KeyError(order_id)
        if order.status in FINISHED:
            raise ValueError(f"order {order_id} is already {order.status}")
        if order_id == self.order_id and self.station is not None:
            self.station.act("abort")
            return "aborting"
        self.store.set_status(order_id, "cancelled")
        return "cancelled"

    def _emit(self, order_id: int, loop: OrderLoop, event: dict[str, Any]) -> None:
        if event["type"] == "placement":  # the results table shows utilisation after each one
            event["placement"]["utilization"] = loop.summary()["utilization"]
        if event["type"] not in STREAMED_ONLY:
            self.store.record_event(order_id, event)  # durable before anything else happens
        for listener in list(self.listeners):
            try:
                listener({"order_id": order_id, **event})
            except Exception:  # a viewer or client must never stop the station
                log.exception("event listener failed on %s", event["type"])

    def _work(self) -> None:
        while not self._stop.is_set():
            order = self.store.next_queued()
            if order is None:
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            self._run(order)

    def _run(self, order: Order) -> None:
        finished = self.store.placements(order.id)
        self.store.set_status(order.id, RUNNING, detail=order.detail)
        self.order_id = order.id
        loop = self.loop_factory(order, finished)
        try:
            self.station = Station(
                loop,
                len(order.items),
                Mode(order.mode),
                seed=self.seed + order.id,
                start=len(finished),
                on_event=lambda e: self._emit(order.id, loop, e),
            )
            end = self.station.run()
            status = {State.DONE: "done", State.FAILED: "failed", State.ABORTED: "aborted"}[end]
            self.store.set_status(order.id, status, summary=loop.summary())
        except Exception as err:  # a bug or a device fault the loop did not turn into StationFault
            self.store.set_status(order.id, "failed", detail=f"station error: {err}")
        finally:
            loop.close()
            self.order_id = None
