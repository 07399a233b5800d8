"""Model versions keep their quality gate; jobs report their progress.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15 00:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """model_versions.gate (the quality gate's verdict), jobs.progress (stage, fraction)."""
    with op.batch_alter_table("model_versions") as batch:
        batch.add_column(sa.Column("gate", sa.JSON(), nullable=True))
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("progress", sa.JSON(), nullable=True))


def downgrade() -> None:
    """Drop both columns."""
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("progress")
    with op.batch_alter_table("model_versions") as batch:
        batch.drop_column("gate")
