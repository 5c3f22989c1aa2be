"""Resumable chunked uploads of photo sets (phenomvs.store.upload_models).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def _when(name: str, nullable: bool = False) -> sa.Column:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def upgrade() -> None:
    op.create_table(
        "chunked_uploads",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("project_id", sa.Integer(), nullable=False),
        sa.Column("capture_id", sa.Integer(), nullable=False),
        sa.Column("created_by", sa.Integer(), nullable=True),
        sa.Column("state", sa.Enum("open", "committing", "committed", "aborted", name="uploadstate",
                                   native_enum=False, length=16), nullable=False),
        sa.Column("part_size", sa.BigInteger(), nullable=False),
        sa.Column("manifest_sha256", sa.String(64), nullable=False),
        sa.Column("staging_key", sa.String(1024), nullable=False),
        sa.Column("result", sa.JSON(), nullable=True),
        _when("created_at"),
        _when("updated_at"),
        _when("committed_at", nullable=True),
        sa.ForeignKeyConstraint(["project_id"], ["projects.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["capture_id"], ["captures.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["created_by"], ["users.id"], ondelete="SET NULL"),
    )
    op.create_index(op.f("ix_chunked_uploads_project_id"), "chunked_uploads", ["project_id"])
    op.create_index(op.f("ix_chunked_uploads_capture_id"), "chunked_uploads", ["capture_id"])
    op.create_index(op.f("ix_chunked_uploads_manifest_sha256"), "chunked_uploads", ["manifest_sha256"])
    op.create_table(
        "chunked_upload_files",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("upload_id", sa.Integer(), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(255), nullable=False),
        sa.Column("size", sa.BigInteger(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("parts", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(["upload_id"], ["chunked_uploads.id"], ondelete="CASCADE"),
        sa.UniqueConstraint("upload_id", "index"),
    )
    op.create_table(
        "chunked_upload_parts",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("upload_id", sa.Integer(), nullable=False),
        sa.Column("file_index", sa.Integer(), nullable=False),
        sa.Column("part_number", sa.Integer(), nullable=False),
        sa.Column("size", sa.BigInteger(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        _when("received_at"),
        sa.ForeignKeyConstraint(["upload_id"], ["chunked_uploads.id"], ondelete="CASCADE"),
        sa.UniqueConstraint("upload_id", "file_index", "part_number"),
    )


def downgrade() -> None:
    op.drop_table("chunked_upload_parts")
    op.drop_table("chunked_upload_files")
    for column in ("manifest_sha256", "capture_id", "project_id"):
        op.drop_index(op.f(f"ix_chunked_uploads_{column}"), table_name="chunked_uploads")
    op.drop_table("chunked_uploads")
