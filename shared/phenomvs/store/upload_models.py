"""Tables of resumable chunked uploads of a photo set, on the same ``Base`` as :mod:`phenomvs.store.models`.

- :class:`ChunkedUpload`: one photo set on its way into one capture: ``open`` while parts arrive,
  ``committing`` while it is assembled and checked, ``committed`` once its photos are artifacts of the
  capture (``result`` keeps the answer of the commit, replayed to a client that retries it);
- :class:`ChunkedUploadFile`: a file the client declared at init: name (``upper/img_001.jpg``), size
  (bytes), SHA-256 and the number of parts it is cut into (``ceil(size / part_size)``);
- :class:`ChunkedUploadPart`: a part received and stored under the upload's staging prefix.

Parts are files under the storage root, rows in the database: restarting the API loses nothing
already received. Created by the migration ``0003_uploads``.
"""

from __future__ import annotations

import enum
from datetime import datetime

from sqlalchemy import BigInteger, ForeignKey, Integer, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from phenomvs.store.models import Base, _enum, utcnow


class UploadState(str, enum.Enum):
    open = "open"
    committing = "committing"
    committed = "committed"
    aborted = "aborted"


class ChunkedUpload(Base):
    __tablename__ = "chunked_uploads"

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    capture_id: Mapped[int] = mapped_column(ForeignKey("captures.id", ondelete="CASCADE"), index=True)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    state: Mapped[UploadState] = mapped_column(_enum(UploadState), default=UploadState.open)
    #: Bytes per part; every part but the last of a file is exactly this long.
    part_size: Mapped[int] = mapped_column(BigInteger)
    #: SHA-256 of the declared file list: an init with the same list resumes the open upload.
    manifest_sha256: Mapped[str] = mapped_column(String(64), index=True)
    staging_key: Mapped[str] = mapped_column(String(1024))
    result: Mapped[dict | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    #: Last part received (or state change): the sweep removes uploads idle for longer than its limit.
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    committed_at: Mapped[datetime | None]


class ChunkedUploadFile(Base):
    __tablename__ = "chunked_upload_files"
    __table_args__ = (UniqueConstraint("upload_id", "index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    upload_id: Mapped[int] = mapped_column(ForeignKey("chunked_uploads.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(Integer)
    name: Mapped[str] = mapped_column(String(255))
    size: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    parts: Mapped[int] = mapped_column(Integer)


class ChunkedUploadPart(Base):
    __tablename__ = "chunked_upload_parts"
    __table_args__ = (UniqueConstraint("upload_id", "file_index", "part_number"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    upload_id: Mapped[int] = mapped_column(ForeignKey("chunked_uploads.id", ondelete="CASCADE"))
    file_index: Mapped[int] = mapped_column(Integer)
    part_number: Mapped[int] = mapped_column(Integer)  # 1-based, as in S3 multipart uploads
    size: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    received_at: Mapped[datetime] = mapped_column(default=utcnow)
