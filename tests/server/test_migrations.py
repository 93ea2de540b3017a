"""The order store's schema migrations (Alembic): a file densepack wrote before it had any is
taken as the baseline and keeps its orders, the models and the migrations agree, and a file a
newer densepack wrote is refused rather than half read."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from server.db import BASELINE, Base, ConsoleLock, Store, StoreError
from server.serve import ServeError, open_store

HEAD = "0002"
#: a file densepack wrote before it had migrations, as its tables were (sqlite3's .schema)
BEFORE_MIGRATIONS = [
    statement
    for statement in Path(__file__).with_name("before_migrations.sql").read_text().split(";")
    if "CREATE" in statement
]


def test_a_file_from_before_migrations_is_taken_as_the_baseline_and_keeps_its_orders(tmp_path):
    url = f"sqlite:///{tmp_path / 'densepack.db'}"
    engine = create_engine(url)
    with engine.begin() as c:
        for statement in BEFORE_MIGRATIONS:
            c.exec_driver_sql(statement)
        c.exec_driver_sql(
            "INSERT INTO orders (items, sequencing, mode, status, detail, created_at, updated_at) "
            "VALUES ('[\"l_1\"]', 'given', 'auto', 'done', '', '2026-12-01 10:00:00', '2026-12-01 10:05:00')"
        )
    engine.dispose()
    store = Store(url)
    assert [(o.items, o.status) for o in store.orders()] == [(["l_1"], "done")]
    with store.engine.connect() as c:
        assert MigrationContext.configure(c).get_current_revision() == HEAD != BASELINE  # stamped, then upgraded
        assert "ix_orders_status" in {i["name"] for i in inspect(c).get_indexes("orders")}  # 0002's
    store.add_order(["duck_1"], "given", "auto")
    assert len(Store(url).orders()) == 2  # opened again: nothing to migrate, nothing lost


def test_the_migrations_make_exactly_the_models_tables(tmp_path):
    # a model changed without its migration fails here (alembic.ini says how to write one)
    store = Store(f"sqlite:///{tmp_path / 'densepack.db'}")
    with store.engine.connect() as c:
        assert compare_metadata(MigrationContext.configure(c), Base.metadata) == []


def test_a_file_a_newer_densepack_wrote_is_refused_naming_its_revision(tmp_path):
    db = tmp_path / "densepack.db"
    Store(f"sqlite:///{db}").engine.dispose()
    with sqlite3.connect(db) as c:
        c.execute("UPDATE alembic_version SET version_num = '0042'")
    with pytest.raises(
        StoreError, match=r"a newer densepack wrote it \(schema revision 0042; this one knows 0001, 0002"
    ):
        Store(f"sqlite:///{db}")


def test_a_file_without_a_revision_that_lacks_part_of_the_baseline_is_refused(tmp_path):
    db = tmp_path / "densepack.db"
    with sqlite3.connect(db) as c:
        for statement in BEFORE_MIGRATIONS:
            c.execute(statement)
        c.execute("ALTER TABLE events DROP COLUMN created_at")
    with pytest.raises(StoreError, match=r"another densepack version: it lacks events\.created_at; move it aside"):
        Store(f"sqlite:///{db}")
    with sqlite3.connect(db) as c:  # refused before anything was written
        assert c.execute("SELECT name FROM sqlite_master WHERE name = 'alembic_version'").fetchall() == []


def test_a_console_refused_a_file_another_console_holds_leaves_its_schema_alone(tmp_path, config):
    # it migrated the file first and found the lock after: a newer densepack started beside an
    # older console changed the schema under the orders that one was running
    db = tmp_path / "densepack.db"
    with sqlite3.connect(db) as c:
        for statement in BEFORE_MIGRATIONS:
            c.execute(statement)
    url = f"sqlite:///{db}"
    older = ConsoleLock(url)
    older.acquire()
    try:
        server = config.server.model_copy(update={"port": 0, "viewer_port": None, "db_url": url})
        with pytest.raises(ServeError, match=r"another densepack console \(pid \d+\) is using it"):
            open_store(config.model_copy(update={"server": server}))
        with sqlite3.connect(db) as c:
            assert c.execute("SELECT name FROM sqlite_master WHERE name = 'alembic_version'").fetchall() == []
    finally:
        older.release()
    store, lock = open_store(config.model_copy(update={"server": server}))
    lock.release()
    with store.engine.connect() as c:
        assert MigrationContext.configure(c).get_current_revision() == HEAD
