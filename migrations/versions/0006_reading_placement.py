"""Sensor readings remember how they were located: ``environment_readings.by_layout`` is true for a reading
given by row/column (or plant code), whose x/y are then recomputed from the current layout when read, so a
later change of the layout's spacing or origin moves it with the plants. Rows stored before keep null:
their x/y stay as stored (the behaviour they were stored under).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("environment_readings", sa.Column("by_layout", sa.Boolean(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("environment_readings") as batch:
        batch.drop_column("by_layout")
