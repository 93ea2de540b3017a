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
from server.db import Order, Store
from server.station import TERMINAL, ActionRefused, Mode, PlacementLoop, State, Station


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
        # which order runs and its station, as the worker and a cancel from the API both see them
        self._lock = threading.Lock()
        self._abort_on_start = False  # the running order was cancelled before its station existed
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.store.requeue_interrupted()
        self._thread = threading.Thread(target=self._work, name="densepack-station", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Shut down: the running order stops at once but stays running in the store, so the
        next start resumes it (as after a crash) rather than ending it."""
        self._stop.set()
        self._wake.set()
        if self.station is not None:
            self.station.interrupt()
        if self._thread is not None:
            self._thread.join(timeout=30)

    def current(self) -> tuple[Station | None, int | None]:
        """The running order's station (None while it is built) and id (None: idle), read together:
        read one by one, a new order's id could come with the finished order's station."""
        with self._lock:
            return self.station, self.order_id

    def notify(self) -> None:
        """A new order is queued."""
        self._wake.set()

    def scene(self) -> SceneView | None:
        """The running order's station as the 3D view draws it (call from the station thread)."""
        station = self.station
        return station.loop.scene() if station is not None and self.order_id is not None else None

    def cancel(self, order_id: int) -> str:
        """Cancel a queued order, or abort the running one; the resulting status. ValueError
        when the order has already finished."""
        if self.store.order(order_id) is None:
            raise KeyError(order_id)
        with self._lock:
            if order_id != self.order_id:
                if self.store.cancel_queued(order_id):
                    return "cancelled"
                if self.store.abort_stranded(order_id):  # running, but not here: nothing else can end it
                    return "aborted"
                order = self.store.order(order_id)
                raise ValueError(f"order {order_id} is already {order.status if order else 'gone'}")
            station = self.station
            if station is None:  # its station is still being built: it is aborted as soon as it exists
                self._abort_on_start = True
                return "aborting"
        try:
            station.act("abort")
        except ActionRefused as err:  # it ended a moment ago
            raise ValueError(f"order {order_id} cannot be aborted: {err}") from None
        return "aborting"

    def _emit(self, order_id: int, loop: OrderLoop, event: dict[str, Any]) -> None:
        if event["type"] == "placement":  # the results table shows utilisation after each one
            try:
                event["placement"]["utilization"] = loop.summary()["utilization"]
            except Exception:
                # the station process died after the verify: the record is stored all the same,
                # and the next call to the loop faults the station. Raised here, the record was
                # lost and a resume placed the object a second time
                log.exception("order %s: no utilisation after placement %s", order_id, event["k"])
                event["placement"]["utilization"] = None
        summary = None
        if event["type"] == "state" and State(event["to"]) in TERMINAL:  # the order is done: with its summary
            try:
                summary = loop.summary()
            except Exception:
                log.exception("order %s: no summary at its end", order_id)
        if event["type"] not in STREAMED_ONLY:
            self.store.record_event(order_id, event, summary=summary)  # durable before anything else happens
        for listener in list(self.listeners):
            try:
                listener({"order_id": order_id, **event})
            except Exception:  # a viewer or client must never stop the station
                log.exception("event listener failed on %s", event["type"])

    def _work(self) -> None:
        while not self._stop.is_set():
            order: Order | None = None
            try:  # the queue must outlive any one order, and a database busy for a moment
                order = self.store.next_queued()
                if order is None:
                    self._wake.wait(0.5)
                    self._wake.clear()
                    continue
                self._run(order)
            except Exception:
                log.exception("order %s could not be run", order.id if order is not None else "(next)")
                self._stop.wait(0.5)

    def _run(self, order: Order) -> None:
        finished = self.store.placements(order.id)
        # it was waiting for the operator when the console went down: it waits again
        held = self.store.last_state(order.id) in (State.PAUSED, State.FAULTED)
        with self._lock:
            if not self.store.claim(order.id, detail=order.detail):
                return  # cancelled since it was read from the queue
            # no station until this order's exists: the previous one's state is not this order's
            self.station, self.order_id, self._abort_on_start = None, order.id, False
        loop: OrderLoop | None = None
        try:
            loop = self.loop_factory(order, finished)
            station = Station(
                loop,
                len(order.items),
                Mode(order.mode),
                seed=self.seed + order.id,
                finished=finished,
                on_event=lambda e: self._emit(order.id, loop, e),
                paused=held,
            )
            with self._lock:
                self.station = station
                abort = self._abort_on_start
            if abort:
                station.act("abort")
            elif self._stop.is_set():  # shut down while the station was being built
                station.interrupt()
            end = station.run()
            if end is None:  # interrupted by a shutdown: left running, to resume on the next start
                log.warning("order %s interrupted by the shutdown; it resumes when the console starts again", order.id)
                # on the timeline, an orderly stop reads apart from a crash (which leaves none)
                snap = station.snapshot()
                detail = "the console shut down; the order resumes when it starts again"
                self._emit(order.id, loop, {"type": "shutdown", "k": snap.k, "phase": snap.phase, "detail": detail})
                return
            status = {State.DONE: "done", State.FAILED: "failed", State.ABORTED: "aborted"}[end]
            summary, detail = loop.summary(), ""
            if order.detail.startswith("interrupted"):  # its row keeps saying so, not only its timeline
                detail = f"{status}; resumed after it was {order.detail.split(';', 1)[0]}"  # where it stood
            if station.fault:  # aborted while faulted: the order says why, not only its timeline
                summary["station_fault"] = station.fault
                detail = f"{status} at a station fault: {station.fault}"
            self.store.set_status(order.id, status, detail=detail, summary=summary)
        except Exception as err:  # a bug or a device fault the loop did not turn into StationFault
            what = err.args[0] if isinstance(err, KeyError) and err.args else err  # KeyError's repr quotes
            where = "station error" if loop is not None else "the station could not start"
            with self._lock:
                cancelled = loop is None and self._abort_on_start  # the operator's abort stands
            if cancelled:
                status, detail = "aborted", f"aborted while its station started; {where}: {what}"
            else:
                status, detail = "failed", f"{where}: {what}"
            try:
                self.store.set_status(order.id, status, detail=detail)
            except Exception:  # the database is still locked: the order reads running; a cancel ends it
                log.exception("order %s ended %s (%s), which could not be written", order.id, status, detail)
        finally:
            if loop is not None:
                loop.close()
            with self._lock:
                self.order_id = None
