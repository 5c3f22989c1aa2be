"""Uploaded tables (CSV or JSON) as numbered records, and the all-or-nothing error they raise.

Every upload of the growth package (sensor readings, observations, manual measurements,
yield records) comes as

- CSV: a header line, then one record a line (blank lines and lines starting with ``#``
  are skipped); a record's number is its **line** in the file (the header is line 1);
- JSON: a list of objects, or an object holding the list under one key (``records``,
  ``readings``, ``observations``, ``measurements`` or ``yield``); a record's number is
  its place in the list, from 1;
- in memory: a list of dicts (the service's parsed body), numbered from 1.

A loader checks every record and raises one :class:`UploadError` that lists **every** bad
record with its number and reason; then nothing is imported.
"""

from __future__ import annotations

import csv
import io
import json
import math
from datetime import datetime, timezone
from pathlib import Path
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from phenomvs.errors import PhenoMVSError

#: Keys under which a JSON object may hold its list of records.
LIST_KEYS = ("records", "readings", "observations", "measurements", "yield")
#: Problems named in the one-line message; the rest are counted (all are in ``problems``).
SHOWN_PROBLEMS = 5
#: Times accepted, as UTC years ``[first, last]``: beyond them a stored ``datetime`` (years 1 to 9999, and
#: a local offset pushes the edges out of it) or the store cannot hold the time, and no greenhouse reading
#: or measurement is that old or that far ahead: such a time is a typing error.
FIRST_YEAR, LAST_YEAR = 1900, 2199
#: The same bounds in seconds since 1970 UTC: ``[1900-01-01T00:00:00Z, 2200-01-01T00:00:00Z)``.
MIN_SECONDS = datetime(FIRST_YEAR, 1, 1, tzinfo=timezone.utc).timestamp()
MAX_SECONDS = datetime(LAST_YEAR + 1, 1, 1, tzinfo=timezone.utc).timestamp()


class UploadError(PhenoMVSError):
    """An upload with bad records; nothing of it was imported.

    ``problems`` lists every bad record as ``{"row": number, "reason": text}`` (the
    service returns it as the 4xx body); ``str(error)`` is one line naming the first few.
    """

    def __init__(self, source: str, problems: list[dict], unit: str = "line"):
        self.source = source
        self.problems = problems
        self.unit = unit
        shown = "; ".join(f"{unit} {p['row']}: {p['reason']}" if p["row"] else p["reason"]
                          for p in problems[:SHOWN_PROBLEMS])
        more = f"; and {len(problems) - SHOWN_PROBLEMS} more" if len(problems) > SHOWN_PROBLEMS else ""
        n = len(problems)
        super().__init__(f"{source}: {n} bad {unit}{'s' if n != 1 else ''}, nothing imported: {shown}{more}")

    def as_dict(self) -> dict:
        return {"source": self.source, "row_unit": self.unit, "problems": list(self.problems)}


def load_records(source, name: str | None = None) -> tuple[list[tuple[int, dict]], str, str]:
    """Numbered records of ``source``: ``([(number, record), ...], source name, row unit)``.

    ``source`` is a path (``.csv``, ``.tsv``, ``.txt`` or ``.json``; a ``str`` counts as a
    path unless it holds a line break or starts with ``[`` or ``{``), the bytes or text of
    such a file (``name`` gives its file name, for the format and the messages), or a
    list of dicts. The row unit is ``"line"`` for CSV, ``"record"`` otherwise.
    """
    if isinstance(source, list):
        return [(i, r) for i, r in enumerate(source, start=1)], name or "upload", "record"
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source
                                    and source.lstrip()[:1] not in ("[", "{")):
        path = Path(source)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise PhenoMVSError(f"cannot read {path}: {exc.strerror or exc}") from None
        return load_records(data, name or str(path))
    if isinstance(source, bytes):
        try:
            source = source.decode("utf-8-sig")
        except UnicodeDecodeError:
            raise PhenoMVSError(f"{name or 'upload'} is not UTF-8 text") from None
    text = str(source)
    name = name or "upload"
    suffix = Path(name).suffix.lower()
    if suffix == ".json" or (suffix not in (".csv", ".tsv", ".txt") and text.lstrip()[:1] in ("[", "{")):
        return _json_records(text, name), name, "record"
    return _csv_records(text, name, delimiter="\t" if suffix == ".tsv" else None), name, "line"


def _json_records(text: str, name: str) -> list[tuple[int, dict]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PhenoMVSError(f"{name} is not valid JSON: {exc}") from None
    if isinstance(data, dict):
        key = next((k for k in LIST_KEYS if isinstance(data.get(k), list)), None)
        if key is None:
            raise PhenoMVSError(f"{name}: a JSON upload is a list of records, or an object with one of "
                                f"{', '.join(LIST_KEYS)} holding that list")
        data = data[key]
    if not isinstance(data, list):
        raise PhenoMVSError(f"{name}: a JSON upload is a list of records")
    return [(i, r) for i, r in enumerate(data, start=1)]


def _csv_records(text: str, name: str, delimiter: str | None = None) -> list[tuple[int, dict]]:
    """Numbered records of CSV ``text``; a record's number is the line it starts on.

    The csv module reads the records itself, so a quoted cell may hold a line break (a note,
    a sensor name) and still be one record; blank lines and lines starting with ``#`` are skipped.
    """
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip() and not line.lstrip().startswith("#")), None)
    if first is None:
        raise PhenoMVSError(f"{name} is empty: a CSV upload needs a header line and records")
    if delimiter is None:
        delimiter = max((",", ";", "\t"), key=lines[first].count)
    reader = csv.reader(io.StringIO("\n".join(lines[first:])), delimiter=delimiter)
    header, records, end = None, [], first  # end: lines read so far (the reader counts from lines[first])
    try:
        for cells in reader:
            number, end = end + 1, first + reader.line_num
            if not cells or (len(cells) == 1 and not cells[0].strip()) or lines[number - 1].lstrip().startswith("#"):
                continue
            if header is None:
                header = [h.strip() for h in cells]
                if len(set(header)) != len(header) or any(h == "" for h in header):
                    raise PhenoMVSError(f"{name}: the header line needs distinct, non-empty column names, "
                                        f"got {header}")
                continue
            if len(cells) != len(header):
                records.append((number, {"__error__": f"has {len(cells)} fields, the header has {len(header)}"}))
                continue
            records.append((number, {h: c.strip() for h, c in zip(header, cells)}))
    except csv.Error as exc:
        raise PhenoMVSError(f"{name}: line {first + reader.line_num}: not CSV: {exc}") from None
    return records


# ----------------------------------------------------------------------------- field parsers


def resolve_timezone(tz: str | None):
    """A ``tzinfo`` from ``"UTC"``, ``"+02:00"`` or an IANA name (``"Europe/Madrid"``); None stays None."""
    if tz is None or str(tz).strip() == "":
        return None
    text = str(tz).strip()
    if text.upper() in ("UTC", "Z"):
        return timezone.utc
    if text[0] in "+-":
        try:
            return datetime.fromisoformat(f"2000-01-01T00:00:00{text}").tzinfo
        except ValueError:
            raise PhenoMVSError(f"time zone offset must look like +02:00, got {tz!r}") from None
    try:
        return ZoneInfo(text)
    except (ZoneInfoNotFoundError, ValueError):
        raise PhenoMVSError(f"unknown time zone {tz!r} (give an offset such as +02:00 or a name such as "
                            "Europe/Madrid)") from None


def parse_time(value, tzinfo=None) -> float:
    """ISO 8601 time -> seconds since 1970-01-01 UTC.

    A time without an offset is read in ``tzinfo`` (from :func:`resolve_timezone`);
    without one it is refused, because a guess would shift every reading. A bare date
    (``2024-03-05``) is midnight of that day. A time outside the years :data:`FIRST_YEAR`
    to :data:`LAST_YEAR` (UTC) is refused too. Raises ``ValueError`` with the reason.
    """
    if value is None or str(value).strip() == "":
        raise ValueError("no time given")
    text = str(value).strip()
    try:
        moment = datetime.fromisoformat(text.replace(" ", "T", 1) if len(text) > 10 else text)
    except ValueError:
        raise ValueError(f"time {text!r} is not ISO 8601 (e.g. 2024-03-05T14:00:00+01:00)") from None
    if moment.tzinfo is None:
        if tzinfo is None:
            raise ValueError(f"time {text!r} has no time zone: add an offset (+01:00, Z) or give a time zone")
        moment = moment.replace(tzinfo=tzinfo)
    return check_seconds(_timestamp(moment), text)


def _timestamp(moment: datetime) -> float:
    """Seconds since 1970 UTC of an aware ``moment``; NaN where the offset pushes it past year 1 or 9999."""
    try:
        return moment.timestamp()
    except (OverflowError, ValueError):
        return float("nan")


def check_seconds(seconds: float, text: str | None = None) -> float:
    """``seconds`` (since 1970 UTC) when within :data:`FIRST_YEAR` to :data:`LAST_YEAR`, else ``ValueError``.

    Every time of an upload passes here, so a time the store or :func:`iso_time` cannot hold is a
    bad record with its reason, never a crash later.
    """
    if not (isinstance(seconds, (int, float)) and MIN_SECONDS <= seconds < MAX_SECONDS):
        shown = repr(text) if text is not None else repr(seconds)
        raise ValueError(f"time {shown} is outside the years {FIRST_YEAR} to {LAST_YEAR} (UTC)")
    return float(seconds)


def check_moment(moment: datetime) -> float:
    """Seconds since 1970 UTC of an aware ``datetime``, range-checked as :func:`check_seconds`."""
    return check_seconds(_timestamp(moment), moment.isoformat())


def iso_time(seconds: float) -> str:
    """Seconds since 1970 UTC -> ``2024-03-05T13:00:00Z``."""
    return datetime.fromtimestamp(float(seconds), tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def parse_number(value, what: str = "value") -> float:
    """A finite float from a number or its text; ``ValueError`` naming ``what`` otherwise."""
    if isinstance(value, bool) or value is None or (isinstance(value, str) and value.strip() == ""):
        raise ValueError(f"{what} is missing")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} {value!r} is not a number") from None
    if not math.isfinite(number):
        raise ValueError(f"{what} {value!r} is not finite")
    return number


def is_blank(value) -> bool:
    return value is None or (isinstance(value, str) and value.strip() == "")
