"""Persistence with SQLAlchemy 2: orders, plans, placements and events (SQLite under var/ by
default, any SQLAlchemy URL by config). Each write commits before the station moves on, so an
acknowledged order and every finished placement survive a killed server."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar, cast

from sqlalchemy import JSON, ForeignKey, String, create_engine, event, select, update
from sqlalchemy.engine import CursorResult, Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

#: order statuses; queued and running orders come back after a restart
QUEUED, RUNNING = "queued", "running"
FINISHED = ("done", "failed", "aborted", "cancelled")


def _now() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    type_annotation_map: ClassVar[dict[Any, Any]] = {dict[str, Any]: JSON, list[Any]: JSON}


class Order(Base):
    __tablename__ = "orders"
    id: Mapped[int] = mapped_column(primary_key=True)
    items: Mapped[list[Any]]
    sequencing: Mapped[str] = mapped_column(String(20))
    mode: Mapped[str] = mapped_column(String(20))
    status: Mapped[str] = mapped_column(String(20), default=QUEUED)
    detail: Mapped[str] = mapped_column(default="")
    summary: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    created_at: Mapped[datetime] = mapped_column(default=_now)
    updated_at: Mapped[datetime] = mapped_column(default=_now, onupdate=_now)


class PlanRow(Base):
    __tablename__ = "plans"
    id: Mapped[int] = mapped_column(primary_key=True)
    order_id: Mapped[int] = mapped_column(ForeignKey("orders.id"), index=True)
    k: Mapped[int]
    feasible: Mapped[bool]
    plan: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=_now)


class PlacementRow(Base):
    __tablename__ = "placements"
    id: Mapped[int] = mapped_column(primary_key=True)
    order_id: Mapped[int] = mapped_column(ForeignKey("orders.id"), index=True)
    k: Mapped[int]
    record: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=_now)


class EventRow(Base):
    __tablename__ = "events"
    id: Mapped[int] = mapped_column(primary_key=True)
    order_id: Mapped[int | None] = mapped_column(ForeignKey("orders.id"), index=True)
    type: Mapped[str] = mapped_column(String(20))
    payload: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=_now)


def make_engine(url: str) -> Engine:
    if url.startswith("sqlite:///") and not url.startswith("sqlite:///:memory:"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url)
    if engine.dialect.name == "sqlite":

        @event.listens_for(engine, "connect")
        def _pragmas(conn: Any, _: Any) -> None:  # durable and concurrent enough for one station
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")

    Base.metadata.create_all(engine)
    return engine


class Store:
    """The station's records; every method is one committed transaction."""

    def __init__(self, url: str) -> None:
        self.engine = make_engine(url)
        self._session = sessionmaker(self.engine, expire_on_commit=False)

    def session(self) -> Session:
        return self._session()

    # --- orders --------------------------------------------------------------------------------
    def add_order(self, items: list[str], sequencing: str, mode: str) -> Order:
        with self.session() as s, s.begin():
            order = Order(items=items, sequencing=sequencing, mode=mode, status=QUEUED)
            s.add(order)
        return order

    def order(self, order_id: int) -> Order | None:
        with self.session() as s:
            return s.get(Order, order_id)

    def orders(self) -> list[Order]:
        with self.session() as s:
            return list(s.scalars(select(Order).order_by(Order.id)))

    def set_status(self, order_id: int, status: str, *, detail: str = "", summary: dict | None = None) -> None:
        with self.session() as s, s.begin():
            order = s.get(Order, order_id)
            if order is None:
                raise KeyError(order_id)
            order.status, order.detail = status, detail
            if summary is not None:
                order.summary = summary

    def claim(self, order_id: int, *, detail: str = "") -> bool:
        """Queued -> running in one statement; False when the order is no longer queued."""
        return self._move(order_id, QUEUED, RUNNING, detail)

    def cancel_queued(self, order_id: int) -> bool:
        """Queued -> cancelled in one statement; False when the order is no longer queued."""
        return self._move(order_id, QUEUED, "cancelled", "")

    def _move(self, order_id: int, old: str, new: str, detail: str) -> bool:
        with self.session() as s, s.begin():
            moved = s.execute(
                update(Order).where(Order.id == order_id, Order.status == old).values(status=new, detail=detail)
            )
            return bool(cast(CursorResult[Any], moved).rowcount)

    def next_queued(self) -> Order | None:
        with self.session() as s:
            return s.scalars(select(Order).where(Order.status == QUEUED).order_by(Order.id).limit(1)).first()

    def requeue_interrupted(self) -> list[int]:
        """After a restart: orders that were running go back to the queue (they resume by
        re-perceiving, their finished placements kept)."""
        with self.session() as s, s.begin():
            running = list(s.scalars(select(Order).where(Order.status == RUNNING)))
            for order in running:
                order.status, order.detail = QUEUED, "interrupted; resumes by re-perceiving"
                s.add(
                    EventRow(
                        order_id=order.id, type="interrupted", payload={"type": "interrupted", "detail": order.detail}
                    )
                )
            return [o.id for o in running]

    def last_state(self, order_id: int) -> str | None:
        """The state the order's station last went to, as its timeline recorded it (None: never started)."""
        with self.session() as s:
            rows = select(EventRow).where(EventRow.order_id == order_id, EventRow.type == "state")
            row = s.scalars(rows.order_by(EventRow.id.desc()).limit(1)).first()
            return str(row.payload["to"]) if row is not None else None

    # --- what the station produces ---------------------------------------------------------------
    def record_event(self, order_id: int | None, event: dict[str, Any]) -> None:
        """Write an event, and the plan or placement it carries, in one transaction."""
        with self.session() as s, s.begin():
            s.add(EventRow(order_id=order_id, type=str(event.get("type")), payload=event))
            if order_id is not None and event.get("type") == "plan":
                s.add(PlanRow(order_id=order_id, k=event["k"], feasible=event["feasible"], plan=event["plan"]))
            if order_id is not None and event.get("type") == "placement":
                s.add(PlacementRow(order_id=order_id, k=event["k"], record=event["placement"]))

    def placements(self, order_id: int) -> list[dict[str, Any]]:
        with self.session() as s:
            rows = s.scalars(select(PlacementRow).where(PlacementRow.order_id == order_id).order_by(PlacementRow.k))
            return [r.record for r in rows]

    def events(self, order_id: int, limit: int = 1000) -> list[dict[str, Any]]:
        with self.session() as s:
            rows = s.scalars(select(EventRow).where(EventRow.order_id == order_id).order_by(EventRow.id).limit(limit))
            return [r.payload for r in rows]
