"""Alembic's environment for the order store: run on the connection `server.db.migrate` passes
(`config.attributes["connection"]`), or on `-x url=...` when a developer runs
`alembic revision --autogenerate` against a scratch file (alembic.ini says how)."""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine
from sqlalchemy.engine import Connection

from server.db import Base

connection = context.config.attributes.get("connection")


def _run(conn: Connection) -> None:
    # batch mode: SQLite alters a table by copying it, which plain ALTER cannot do for most changes
    context.configure(connection=conn, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


if connection is not None:
    _run(connection)
else:  # `alembic -c server/migrations/alembic.ini -x url=sqlite:///... revision --autogenerate`
    url = context.get_x_argument(as_dictionary=True).get("url") or context.config.get_main_option("sqlalchemy.url")
    with create_engine(url or "").connect() as conn:
        _run(conn)
