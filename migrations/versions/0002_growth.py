"""Growth and climate: imports (growth_uploads), environment readings, yield records, manual
measurements and reference-cloud validations (phenomvs.store.growth_models).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def _when(name: str, nullable: bool = False) -> sa.Column:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def _fk(column: str, target: str, ondelete: str = "CASCADE") -> sa.ForeignKeyConstraint:
    return sa.ForeignKeyConstraint([column], [target], ondelete=ondelete)


def upgrade() -> None:
    op.create_table(
        "growth_uploads",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("project_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("name", sa.String(255), nullable=False),
        sa.Column("records", sa.Integer(), nullable=False),
        sa.Column("rows", sa.Integer(), nullable=False),
        sa.Column("summary", sa.JSON(), nullable=True),
        sa.Column("created_by", sa.Integer(), nullable=True),
        _when("created_at"),
        _fk("project_id", "projects.id"),
        _fk("created_by", "users.id", ondelete="SET NULL"),
    )
    op.create_index("ix_growth_uploads_project_id", "growth_uploads", ["project_id"])
    op.create_table(
        "environment_readings",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("project_id", sa.Integer(), nullable=False),
        sa.Column("upload_id", sa.Integer(), nullable=False),
        sa.Column("sensor", sa.String(120), nullable=False),
        sa.Column("x", sa.Float(), nullable=False),
        sa.Column("y", sa.Float(), nullable=False),
        sa.Column("row", sa.Float(), nullable=True),
        sa.Column("column", sa.Float(), nullable=True),
        _when("measured_at"),
        sa.Column("variable", sa.String(64), nullable=False),
        sa.Column("value", sa.Float(), nullable=False),
        sa.Column("unit", sa.String(32), nullable=False),
        _fk("project_id", "projects.id"),
        _fk("upload_id", "growth_uploads.id"),
    )
    op.create_index("ix_environment_readings_upload_id", "environment_readings", ["upload_id"])
    op.create_index("ix_environment_readings_project_variable_time", "environment_readings",
                    ["project_id", "variable", "measured_at"])
    op.create_table(
        "yield_records",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("project_id", sa.Integer(), nullable=False),
        sa.Column("upload_id", sa.Integer(), nullable=False),
        sa.Column("plant_id", sa.Integer(), nullable=False),
        _when("harvested_at", nullable=True),
        sa.Column("fruit_count", sa.Integer(), nullable=True),
        sa.Column("fruit_weight", sa.Float(), nullable=True),
        _fk("project_id", "projects.id"),
        _fk("upload_id", "growth_uploads.id"),
        _fk("plant_id", "plants.id"),
    )
    for column in ("project_id", "upload_id", "plant_id"):
        op.create_index(f"ix_yield_records_{column}", "yield_records", [column])
    op.create_table(
        "manual_measurements",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("project_id", sa.Integer(), nullable=False),
        sa.Column("upload_id", sa.Integer(), nullable=False),
        sa.Column("plant_id", sa.Integer(), nullable=False),
        _when("measured_at"),
        sa.Column("trait", sa.String(64), nullable=False),
        sa.Column("value", sa.Float(), nullable=False),
        sa.Column("unit", sa.String(16), nullable=False),
        _fk("project_id", "projects.id"),
        _fk("upload_id", "growth_uploads.id"),
        _fk("plant_id", "plants.id"),
    )
    op.create_index("ix_manual_measurements_upload_id", "manual_measurements", ["upload_id"])
    op.create_index("ix_manual_measurements_plant_id", "manual_measurements", ["plant_id"])
    op.create_index("ix_manual_measurements_project_trait", "manual_measurements", ["project_id", "trait"])
    op.create_table(
        "reference_validations",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("project_id", sa.Integer(), nullable=False),
        sa.Column("capture_id", sa.Integer(), nullable=False),
        sa.Column("reference_artifact_id", sa.Integer(), nullable=False),
        sa.Column("cloud_artifact_id", sa.Integer(), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=False),
        _when("created_at"),
        _fk("project_id", "projects.id"),
        _fk("capture_id", "captures.id"),
        _fk("reference_artifact_id", "artifacts.id"),
        _fk("cloud_artifact_id", "artifacts.id"),
        sa.UniqueConstraint("reference_artifact_id", "cloud_artifact_id"),
    )
    op.create_index("ix_reference_validations_project_id", "reference_validations", ["project_id"])
    op.create_index("ix_reference_validations_capture_id", "reference_validations", ["capture_id"])


def downgrade() -> None:
    # Children before parents; dropping a table drops its indexes.
    for table in ("reference_validations", "manual_measurements", "yield_records", "environment_readings",
                  "growth_uploads"):
        op.drop_table(table)
