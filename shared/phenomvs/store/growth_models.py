"""Tables of the growth-and-climate part of the service, on the same ``Base`` as :mod:`phenomvs.store.models`.

- :class:`GrowthUpload`: one import (sensor readings, yield records or manual measurements), so a
  whole import can be listed and deleted at once (its rows go with it);
- :class:`EnvironmentReading`: one value of one variable at one sensor place and time, in the
  canonical unit of :mod:`phenomvs.growth.units` (°C, %, lx ...); the place is ``x``/``y`` metres on
  the floor plan, and ``row``/``column`` (fractional for a sensor between plants) when the
  project has a layout; ``by_layout`` says which of the two the upload gave (migration ``0006``);
- :class:`YieldRecord`: a harvest of one plant: fruit count and fruit weight (kg), dated or not;
- :class:`ManualMeasurement`: a trait measured by hand (SI unit of TRAITS.md), to validate against;
- :class:`ReferenceValidation`: a capture's plant cloud compared with a reference scan (LiDAR,
  structured light), the metrics cached per (reference, cloud) pair.

The greenhouse layout itself lives in ``Project.layout`` (validated by :mod:`phenomvs.growth.layout`).
Created by the migration ``0002_growth``.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import Boolean, Float, ForeignKey, Index, Integer, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from phenomvs.store.models import Base, utcnow

#: Kinds of :class:`GrowthUpload`.
UPLOAD_KINDS = ("readings", "yields", "manual")


class GrowthUpload(Base):
    """One import of a table; ``records`` the records it held, ``rows`` the rows it stored."""

    __tablename__ = "growth_uploads"

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(16))
    name: Mapped[str] = mapped_column(String(255))
    records: Mapped[int] = mapped_column(Integer)
    rows: Mapped[int] = mapped_column(Integer)
    summary: Mapped[dict | None]
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class EnvironmentReading(Base):
    """A sensor value: ``variable`` (``temperature``, ``light`` ...) in ``unit`` at ``measured_at`` (UTC)."""

    __tablename__ = "environment_readings"
    __table_args__ = (Index("ix_environment_readings_project_variable_time", "project_id", "variable",
                            "measured_at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    upload_id: Mapped[int] = mapped_column(ForeignKey("growth_uploads.id", ondelete="CASCADE"), index=True)
    sensor: Mapped[str] = mapped_column(String(120))
    x: Mapped[float] = mapped_column(Float)  # metres on the floor plan
    y: Mapped[float] = mapped_column(Float)
    row: Mapped[float | None] = mapped_column(Float)  # layout row (1-based, fractional between plants)
    column: Mapped[float | None] = mapped_column(Float)
    # True: located by row/column (or plant) in the upload, so x/y follow a later layout change
    # (recomputed when read); False or null (rows before 0006): x/y metres as given, row/column derived.
    by_layout: Mapped[bool | None] = mapped_column(Boolean)
    measured_at: Mapped[datetime]
    variable: Mapped[str] = mapped_column(String(64))
    value: Mapped[float] = mapped_column(Float)
    unit: Mapped[str] = mapped_column(String(32))


class YieldRecord(Base):
    """A harvest of one plant (``harvested_at`` null: a season total); ``fruit_weight`` in kg."""

    __tablename__ = "yield_records"

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    upload_id: Mapped[int] = mapped_column(ForeignKey("growth_uploads.id", ondelete="CASCADE"), index=True)
    plant_id: Mapped[int] = mapped_column(ForeignKey("plants.id", ondelete="CASCADE"), index=True)
    harvested_at: Mapped[datetime | None]
    fruit_count: Mapped[int | None] = mapped_column(Integer)
    fruit_weight: Mapped[float | None] = mapped_column(Float)


class ManualMeasurement(Base):
    """A trait measured by hand: ``value`` in the trait's SI ``unit`` (TRAITS.md), at ``measured_at``."""

    __tablename__ = "manual_measurements"
    __table_args__ = (Index("ix_manual_measurements_project_trait", "project_id", "trait"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    upload_id: Mapped[int] = mapped_column(ForeignKey("growth_uploads.id", ondelete="CASCADE"), index=True)
    plant_id: Mapped[int] = mapped_column(ForeignKey("plants.id", ondelete="CASCADE"), index=True)
    measured_at: Mapped[datetime]
    trait: Mapped[str] = mapped_column(String(64))
    value: Mapped[float] = mapped_column(Float)
    unit: Mapped[str] = mapped_column(String(16))


class ReferenceValidation(Base):
    """The comparison of a capture's plant cloud (``cloud_artifact_id``) with a reference scan.

    ``metrics`` is the dict of :func:`phenomvs.growth.validate.validate_cloud` (Hausdorff and
    Chamfer in metres, F-score at 5 and 10 mm, the registration); one row per pair, so a second
    request reads it instead of registering again.
    """

    __tablename__ = "reference_validations"
    __table_args__ = (UniqueConstraint("reference_artifact_id", "cloud_artifact_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    capture_id: Mapped[int] = mapped_column(ForeignKey("captures.id", ondelete="CASCADE"), index=True)
    reference_artifact_id: Mapped[int] = mapped_column(ForeignKey("artifacts.id", ondelete="CASCADE"))
    cloud_artifact_id: Mapped[int] = mapped_column(ForeignKey("artifacts.id", ondelete="CASCADE"))
    metrics: Mapped[dict]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
