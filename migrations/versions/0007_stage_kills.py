"""Jobs count the workers their running stage has lost (``jobs.stage_kills``): a stage that kills every
worker it lands on (hard time limit, out-of-memory killer, a crash in native code) fails the job after
``PHENOMVS_MAX_STAGE_KILLS`` takeovers instead of being handed on for ever.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("jobs", sa.Column("stage_kills", sa.Integer(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("stage_kills")
