"""Retention and quotas: per-project policy and quota, and when retention deleted what; an index for a
project's series of one trait; artifact sizes in 64 bits (a file of 2 GiB or more did not fit).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

_PROJECT_COLUMNS = (("quota_bytes", sa.BigInteger()), ("photo_retention_days", sa.Integer()),
                    ("intermediate_retention_days", sa.Integer()))


def upgrade() -> None:
    for name, kind in _PROJECT_COLUMNS:
        op.add_column("projects", sa.Column(name, kind, nullable=True))
    op.add_column("captures", sa.Column("photos_deleted_at", sa.DateTime(timezone=True), nullable=True))
    op.add_column("jobs", sa.Column("intermediates_deleted_at", sa.DateTime(timezone=True), nullable=True))
    op.create_index("ix_observations_project_trait_series", "observations",
                    ["project_id", "trait", "plant_id", "element", "captured_at"])
    with op.batch_alter_table("artifacts") as batch:
        batch.alter_column("size", type_=sa.BigInteger(), existing_type=sa.Integer(), existing_nullable=False)


def downgrade() -> None:
    with op.batch_alter_table("artifacts") as batch:
        batch.alter_column("size", type_=sa.Integer(), existing_type=sa.BigInteger(), existing_nullable=False)
    op.drop_index("ix_observations_project_trait_series", table_name="observations")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("intermediates_deleted_at")
    with op.batch_alter_table("captures") as batch:
        batch.drop_column("photos_deleted_at")
    with op.batch_alter_table("projects") as batch:
        for name, _ in reversed(_PROJECT_COLUMNS):
            batch.drop_column(name)
