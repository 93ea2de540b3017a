"""Persistence with SQLAlchemy 2: orders, plans, placements and events (SQLite under var/ by
default, any SQLAlchemy URL by config). Each write commits before the station moves on, so an
acknowledged order and every finished placement survive a killed server."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar, Literal, cast, get_args

from sqlalchemy import JSON, ForeignKey, String, create_engine, delete, event, func, inspect, select, update
from sqlalchemy.engine import CursorResult, Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

#: order statuses; queued and running orders come back after a restart
OrderStatus = Literal["queued", "running", "done", "failed", "aborted", "cancelled"]
ORDER_STATUSES: tuple[str, ...] = get_args(OrderStatus)
QUEUED, RUNNING = ORDER_STATUSES[:2]
FINISHED = ORDER_STATUSES[2:]
#: the station states that end an order, each the status it ends with (all but a cancel, which
#: ends an order no station ran)
ENDING_STATES = tuple(status for status in FINISHED if status != "cancelled")


class StoreError(RuntimeError):
    """The database cannot be used as it is (written by another version, another console's)."""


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
    status: Mapped[str] = mapped_column(String(20), default=QUEUED, index=True)  # the queue polls by it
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


#: seconds a write waits for another connection's lock before 'database is locked'
BUSY_TIMEOUT = 60.0


def make_engine(url: str, *, migrate_it: bool = True) -> Engine:
    db = sqlite_file(url)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
    # a writer waits this long for another's lock (pysqlite's default is 5 s): `db prune --vacuum`
    # beside a console holds the file for as long as the copy takes (1.8 s for 190 MB here), and
    # an event the station could not write failed its order mid-motion
    engine = create_engine(url, connect_args={"timeout": BUSY_TIMEOUT} if url.startswith("sqlite") else {})
    if engine.dialect.name == "sqlite":

        @event.listens_for(engine, "connect")
        def _pragmas(conn: Any, _: Any) -> None:  # durable and concurrent enough for one station
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")

    try:
        (migrate if migrate_it else require_head)(engine)
    except BaseException:
        engine.dispose()
        raise
    return engine


#: the schema's migrations (Alembic); revision BASELINE is what densepack made before it had any
MIGRATIONS = Path(__file__).with_name("migrations")
BASELINE = "0001"


def migrate(engine: Engine) -> None:
    """Bring the database to the newest schema revision, in one transaction. A file from before
    migrations (the baseline's tables, no alembic_version) is taken as the baseline; one a newer
    densepack wrote, or one lacking part of the baseline, is refused (StoreError)."""
    from alembic import command
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    with engine.begin() as connection:
        config = _alembic_config(connection)
        known = {r.revision for r in ScriptDirectory.from_config(config).walk_revisions()}
        current = MigrationContext.configure(connection).get_current_revision()
        if current is None and (have := _columns(connection)):
            # create_all made it: it added missing tables, never missing columns, so a file an
            # older densepack wrote opened fine, then failed mid-order at its first query of one
            lacks = _lacks(have, _baseline_columns())
            if lacks:
                raise StoreError(
                    f"it was written by another densepack version: it lacks {', '.join(lacks)}; move it "
                    "aside (its orders stay readable with sqlite3) or point server.db_url at a new file"
                )
            command.stamp(config, BASELINE)
        elif current is not None and current not in known:
            raise StoreError(
                f"a newer densepack wrote it (schema revision {current}; this one knows "
                f"{', '.join(sorted(known))}): use that version, or point server.db_url at a new file"
            )
        command.upgrade(config, "head")


def require_head(engine: Engine) -> None:
    """StoreError unless the database is at this densepack's newest schema revision: for a tool
    that works beside a running console (`densepack db prune`), which must not migrate the file
    under it."""
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    with engine.connect() as connection:
        head = ScriptDirectory.from_config(_alembic_config(connection)).get_current_head()
        current = MigrationContext.configure(connection).get_current_revision()
    if current != head:
        raise StoreError(
            f"its schema is at revision {current or 'none (from before migrations)'} and this densepack's "
            f"at {head}: use the densepack version that wrote it, or let this one's `densepack serve` "
            "migrate it first"
        )


def _alembic_config(connection: Any) -> Any:
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.attributes["connection"] = connection
    return config


def _columns(connection: Any) -> dict[str, set[str]]:
    """Each of the store's tables in the database, with its column names."""
    tables = set(inspect(connection).get_table_names()) & set(Base.metadata.tables)
    return {t: {c["name"] for c in inspect(connection).get_columns(t)} for t in tables}


def _baseline_columns() -> dict[str, set[str]]:
    """The baseline revision's tables and columns, as its migration makes them (in memory)."""
    from alembic import command

    scratch = create_engine("sqlite://")
    try:
        with scratch.begin() as connection:
            command.upgrade(_alembic_config(connection), BASELINE)
            return _columns(connection)
    finally:
        scratch.dispose()


def _lacks(have: dict[str, set[str]], wanted: dict[str, set[str]]) -> list[str]:
    """Tables and table.columns of `wanted` that `have` lacks."""
    out = [t for t in sorted(wanted) if t not in have]
    return out + [f"{t}.{c}" for t in sorted(wanted) if t in have for c in sorted(wanted[t] - have[t])]


def sqlite_file(url: str) -> Path | None:
    """The file of a SQLite URL; None for another database or an in-memory one."""
    if not url.startswith("sqlite:///") or url.startswith("sqlite:///:memory:"):
        return None
    return Path(url.removeprefix("sqlite:///").split("?", 1)[0])


class ConsoleLock:
    """One console per database file. A second `densepack serve` on the same file took the first
    one's running order back into its queue and ran it too: on a real station, two processes
    driving one arm. The lock is the kernel's (flock), so a killed console leaves none behind;
    another database (a server's) is not locked."""

    def __init__(self, url: str) -> None:
        db = sqlite_file(url)
        self.path = db.with_name(db.name + ".lock") if db is not None else None
        self._fd: int | None = None

    def acquire(self) -> None:
        if self.path is None or self._fd is not None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "pid unknown"
            os.close(fd)
            raise StoreError(f"another densepack console ({holder}) is using it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def _where(state: dict[str, Any], items: int) -> str:
    """Where an order stood at its last state event: "while executing (push) at object 2 of 5"."""
    if not state:
        return "before it started"
    phase = f" ({state['phase']})" if state.get("phase") else ""
    at = f" at object {state['k'] + 1} of {items}" if state.get("k") is not None else ""
    return f"while {state.get('to')}{phase}{at}"


def _last_state_event(s: Session, order_id: int) -> dict[str, Any] | None:
    rows = select(EventRow).where(EventRow.order_id == order_id, EventRow.type == "state")
    row = s.scalars(rows.order_by(EventRow.id.desc()).limit(1)).first()
    return row.payload if row is not None else None


class Store:
    """The station's records; every method is one committed transaction."""

    def __init__(self, url: str, *, migrate_it: bool = True) -> None:
        """`migrate_it` False: refuse a database not at the newest revision instead (require_head)."""
        self.engine = make_engine(url, migrate_it=migrate_it)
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

    def orders(
        self, *, statuses: Sequence[str] = (), before: int | None = None, limit: int | None = None
    ) -> list[Order]:
        """Orders oldest first: the newest `limit` of those with one of `statuses` (any when
        empty) and an id below `before`."""
        query = select(Order)
        if statuses:
            query = query.where(Order.status.in_(statuses))
        if before is not None:
            query = query.where(Order.id < before)
        with self.session() as s:
            newest = list(s.scalars(query.order_by(Order.id.desc()).limit(limit)))
        return newest[::-1]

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

    def abort_stranded(self, order_id: int) -> bool:
        """Running -> aborted, for an order the console's runner is not running (its end could not
        be written, the database locked); False when it is not running."""
        detail = "aborted by the operator: no station was running it (the end of its run could not be written)"
        return self._move(order_id, RUNNING, "aborted", detail)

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
        re-perceiving, their finished placements kept). One whose station had already ended it
        (a file from before record_event set the status) ends as its station did."""
        requeued = []
        with self.session() as s, s.begin():
            for order in list(s.scalars(select(Order).where(Order.status == RUNNING))):
                last = _last_state_event(s, order.id) or {}
                if last.get("to") in ENDING_STATES:
                    order.status = last["to"]
                    continue
                order.status, order.detail = QUEUED, f"interrupted {_where(last, len(order.items))}"
                if last.get("to") == "faulted":  # it comes back held: the operator must know what to check
                    order.detail += f"; held until resumed: {last.get('fault') or 'no message'}"
                elif last.get("to") == "paused":
                    order.detail += "; held until resumed"
                else:
                    order.detail += "; resumes by re-perceiving"
                s.add(
                    EventRow(
                        order_id=order.id, type="interrupted", payload={"type": "interrupted", "detail": order.detail}
                    )
                )
                requeued.append(order.id)
        return requeued

    def last_state(self, order_id: int) -> str | None:
        """The state the order's station last went to, as its timeline recorded it (None: never started)."""
        with self.session() as s:
            event = _last_state_event(s, order_id)
        return str(event["to"]) if event is not None else None

    # --- retention -----------------------------------------------------------------------------
    def prune(self, finished_before: datetime, *, whole_orders: bool = False) -> dict[str, int]:
        """Drop the timelines (events) and plan rows of the orders that finished before
        `finished_before`; their order rows, summaries and placements stay, so what each order
        packed stays readable. `whole_orders` removes those orders and their placements too.
        Queued and running orders are never touched. Returns the rows removed per table, and
        "pruned": how many orders it concerned."""
        cutoff = finished_before.astimezone(UTC).replace(tzinfo=None)  # stored naive, in UTC
        old = select(Order.id).where(Order.status.in_(FINISHED), Order.updated_at < cutoff)
        tables: list[type[EventRow | PlanRow | PlacementRow]] = [EventRow, PlanRow]
        if whole_orders:
            tables.append(PlacementRow)
        with self.session() as s, s.begin():
            removed = {"pruned": s.scalar(select(func.count()).select_from(old.subquery())) or 0}
            for table in tables:
                gone = s.execute(delete(table).where(table.order_id.in_(old)))
                removed[table.__tablename__] = cast(CursorResult[Any], gone).rowcount
            if whole_orders:
                gone = s.execute(delete(Order).where(Order.id.in_(old)))
                removed[Order.__tablename__] = cast(CursorResult[Any], gone).rowcount
        return removed

    def vacuum(self) -> None:
        """Give the pages freed by deletes back to the file system (SQLite keeps them otherwise)."""
        if self.engine.dialect.name in ("sqlite", "postgresql"):
            with self.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as c:
                c.exec_driver_sql("VACUUM")
                if self.engine.dialect.name == "sqlite":  # in WAL mode the file shrinks at a checkpoint
                    c.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")

    # --- what the station produces ---------------------------------------------------------------
    def record_event(self, order_id: int | None, event: dict[str, Any], *, summary: dict | None = None) -> None:
        """Write an event, and the plan or placement it carries, in one transaction. The state
        that ends an order sets its status (and `summary`) in the same one: written apart, a
        console that died between the two resumed an aborted order after its restart and ran it
        to the end."""
        with self.session() as s, s.begin():
            s.add(EventRow(order_id=order_id, type=str(event.get("type")), payload=event))
            if order_id is not None and event.get("type") == "state" and event.get("to") in ENDING_STATES:
                ended = {"status": event["to"], **({"summary": summary} if summary is not None else {})}
                s.execute(update(Order).where(Order.id == order_id, Order.status == RUNNING).values(**ended))
            if order_id is not None and event.get("type") == "plan":
                s.add(PlanRow(order_id=order_id, k=event["k"], feasible=event["feasible"], plan=event["plan"]))
            if order_id is not None and event.get("type") == "placement":
                s.add(PlacementRow(order_id=order_id, k=event["k"], record=event["placement"]))

    def placements(self, order_id: int) -> list[dict[str, Any]]:
        with self.session() as s:
            rows = s.scalars(select(PlacementRow).where(PlacementRow.order_id == order_id).order_by(PlacementRow.k))
            return [r.record for r in rows]

    def events(self, order_id: int, limit: int = 1000, *, timed: bool = False) -> list[dict[str, Any]]:
        """The order's newest `limit` events, oldest first (the oldest went when it had more: the
        newest, where the order now stands, did before); `timed`: each with `at`, when it was
        recorded (UTC, ISO 8601), so an outage and its length can be read off the timeline."""
        with self.session() as s:
            newest = select(EventRow).where(EventRow.order_id == order_id).order_by(EventRow.id.desc()).limit(limit)
            rows = reversed(list(s.scalars(newest)))
            if not timed:
                return [r.payload for r in rows]
            return [{**r.payload, "at": r.created_at.replace(tzinfo=UTC).isoformat()} for r in rows]
