"""Alembic environment: finds the database URL and runs the migrations in one transaction."""

from logging.config import fileConfig

from alembic import context
from sqlalchemy import text

from app.db import MIGRATION_LOCK_KEY, SQLITE_BEGIN_IMMEDIATE, Base, make_engine

config = context.config

# The command-line tool configures logging from alembic.ini; a programmatic run
# (app.db.upgrade, at service start) must not replace the application's logging.
if config.config_file_name is not None and not config.attributes.get("programmatic"):
    fileConfig(config.config_file_name)

target_metadata = Base.metadata


def database_url() -> str:
    """The URL to migrate: -x url=..., else sqlalchemy.url, else the service settings."""
    url = context.get_x_argument(as_dictionary=True).get("url")
    if url:
        return url
    url = config.get_main_option("sqlalchemy.url")
    if url:
        return url
    from app.config import get_settings

    return get_settings().database_url


def run_migrations_offline() -> None:
    """Emit the migration SQL for `alembic upgrade --sql` without connecting."""
    url = database_url()
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=url.startswith("sqlite"),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    """Migrate a live database, one migrator at a time."""
    engine = make_engine(database_url())
    try:
        # BEGIN IMMEDIATE on SQLite, an advisory lock on PostgreSQL: replicas that start
        # together migrate one after the other, and the later ones find nothing to do.
        with engine.connect().execution_options(**{SQLITE_BEGIN_IMMEDIATE: True}) as conn:
            is_sqlite = conn.dialect.name == "sqlite"
            if is_sqlite:
                # Batch migrations rebuild a table (copy, drop, rename): with foreign keys
                # on, dropping a parent would cascade-delete its children. SQLite ignores
                # this pragma inside a transaction, so it is set before BEGIN and the keys
                # are checked before COMMIT instead.
                conn.connection.dbapi_connection.execute("PRAGMA foreign_keys=OFF")
            context.configure(
                connection=conn,
                target_metadata=target_metadata,
                render_as_batch=is_sqlite,
                # make_engine gives SQLite real transactions, so DDL rolls back there too.
                transactional_ddl=True,
                compare_type=True,
            )
            with context.begin_transaction():
                if conn.dialect.name == "postgresql":
                    conn.execute(
                        text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK_KEY}
                    )
                context.run_migrations()
                if is_sqlite:
                    broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise RuntimeError(f"migration broke foreign keys: {broken[:5]}")
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
