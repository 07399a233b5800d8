"""Alembic migrations of the driftcomp service (installed as data beside the `service` package)."""
