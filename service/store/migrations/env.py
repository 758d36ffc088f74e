"""Alembic environment of the store, run in-process by ``Store.migrate`` (no alembic.ini).

``Store.migrate`` opens the transaction (and takes the migration lock) itself and hands the
connection over in ``config.attributes["connection"]``; offline (``--sql``) mode is not used.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy.engine import Connection

from service.store.tables import is_store_object, metadata

config = context.config


def run_migrations_online() -> None:
    """Migrate on the connection given by ``Store.migrate``."""
    connection: Connection | None = config.attributes.get("connection")
    if connection is None:
        raise RuntimeError(
            "the store's migrations run from Store.migrate(), which passes a connection; "
            "use `Store(url).migrate()` rather than the alembic command line"
        )
    context.configure(
        connection=connection,
        target_metadata=metadata,
        # SQLite cannot ALTER most things: later migrations use batch mode (copy and move).
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
        include_name=is_store_object,  # procrastinate's tables live beside ours
    )
    with context.begin_transaction():
        context.run_migrations()


run_migrations_online()
