"""Greenhouse layout: rows of plants, their spacing and orientation, and landmarks.

Frame: the greenhouse floor plan in metres, ``x`` east-ish and ``y`` north-ish as the
user chooses; ``z`` is not used. Plant ``"r-c"`` (row ``r`` = 1..rows, column
``c`` = 1..columns, both 1-based) stands at::

    origin + (c - 1) * plant_spacing * u + (r - 1) * row_spacing * v

with ``u = (cos a, sin a)`` the direction along a row, ``a`` = ``orientation_deg``
counter-clockwise from the x axis, and ``v = (-sin a, cos a)`` the direction from one
row to the next. Landmarks (vents, fans, wet curtains, a reservoir ...) are named
points or polylines in the same frame.

A layout reads from and writes to a plain dict (JSON/YAML file), see :meth:`Layout.as_dict`.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phenomvs.errors import PhenoMVSError

_CODE = re.compile(r"^\s*(\d+)\s*-\s*(\d+)\s*$")


def parse_code(code: str) -> tuple[int, int]:
    """``"3-12"`` -> ``(3, 12)`` (row, column); :class:`PhenoMVSError` if it is not ``row-column``."""
    match = _CODE.match(str(code))
    if match is None:
        raise PhenoMVSError(f"plant code must be 'row-column' such as '3-12', got {code!r}")
    return int(match.group(1)), int(match.group(2))


def plant_code(row: int, column: int) -> str:
    """``(3, 12)`` -> ``"3-12"``."""
    return f"{int(row)}-{int(column)}"


#: Most plant positions (rows x columns) of a layout. Every map and selection interpolates at each one
#: (a 3000 x 3000 layout made one map take 88 s and 137 MB); a greenhouse holds a few thousand plants.
MAX_POSITIONS = 100_000


@dataclass(frozen=True)
class Landmark:
    """A named feature of the greenhouse: one point, or a polyline (a wall-long wet curtain).

    ``points`` (K, 2) metres, K >= 1; ``kind`` a free word (``vent``, ``fan``,
    ``wet_curtain``, ``reservoir`` ...) used for the legend.
    """

    name: str
    kind: str
    points: tuple[tuple[float, float], ...]

    def as_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "points": [list(p) for p in self.points]}


@dataclass(frozen=True)
class Layout:
    """Rows and columns of plants on the floor plan (metres, degrees)."""

    rows: int
    columns: int
    row_spacing: float  #: distance between two rows, m
    plant_spacing: float  #: distance between two plants of a row, m
    origin: tuple[float, float] = (0.0, 0.0)  #: position of plant 1-1, m
    orientation_deg: float = 0.0  #: direction of the rows, degrees counter-clockwise from x
    landmarks: tuple[Landmark, ...] = field(default_factory=tuple)
    name: str = ""

    def __post_init__(self) -> None:
        if int(self.rows) < 1 or int(self.columns) < 1:
            raise PhenoMVSError(f"a layout needs at least one row and one column, got {self.rows} x {self.columns}")
        if int(self.rows) * int(self.columns) > MAX_POSITIONS:
            raise PhenoMVSError(f"a layout of {self.rows} rows x {self.columns} columns has "
                                f"{int(self.rows) * int(self.columns)} plant positions, more than {MAX_POSITIONS}: "
                                "every map interpolates at each position")
        for label, value in (("row_spacing", self.row_spacing), ("plant_spacing", self.plant_spacing)):
            if not (math.isfinite(value) and value > 0):
                raise PhenoMVSError(f"layout {label} must be a positive number of metres, got {value!r}")

    # ------------------------------------------------------------------ geometry

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """``(u, v)``: unit vectors along a row and from one row to the next."""
        a = math.radians(self.orientation_deg)
        return np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])

    def contains(self, row: int, column: int) -> bool:
        return 1 <= row <= self.rows and 1 <= column <= self.columns

    def position_rc(self, row: float, column: float) -> np.ndarray:
        """(2,) metres of (possibly fractional) ``row``, ``column``; no range check."""
        u, v = self.axes
        return np.asarray(self.origin, dtype=np.float64) + (column - 1) * self.plant_spacing * u + (
            row - 1) * self.row_spacing * v

    def position(self, code: str) -> np.ndarray:
        """(2,) metres of plant ``code`` (``"row-column"``); error if it lies outside the layout."""
        row, column = parse_code(code)
        if not self.contains(row, column):
            raise PhenoMVSError(f"plant {code} is outside the layout ({self.rows} rows x {self.columns} columns)")
        return self.position_rc(row, column)

    def codes(self) -> list[str]:
        """Every plant code, row by row."""
        return [plant_code(r, c) for r in range(1, self.rows + 1) for c in range(1, self.columns + 1)]

    def positions(self, codes: list[str] | None = None) -> np.ndarray:
        """(N, 2) metres of ``codes`` (default every plant, in :meth:`codes` order)."""
        codes = self.codes() if codes is None else codes
        return np.array([self.position(c) for c in codes], dtype=np.float64).reshape(-1, 2)

    def nearest_code(self, xy) -> str:
        """Code of the plant position nearest to the point ``xy`` (metres)."""
        u, v = self.axes
        d = np.asarray(xy, dtype=np.float64) - np.asarray(self.origin, dtype=np.float64)
        column = int(np.clip(round(float(d @ u) / self.plant_spacing) + 1, 1, self.columns))
        row = int(np.clip(round(float(d @ v) / self.row_spacing) + 1, 1, self.rows))
        return plant_code(row, column)

    def extent(self, margin: float | None = None) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` metres around the plants and landmarks.

        ``margin`` (m) is added on every side; default half the larger spacing.
        """
        margin = 0.5 * max(self.row_spacing, self.plant_spacing) if margin is None else float(margin)
        corners = [self.position_rc(r, c) for r in (1, self.rows) for c in (1, self.columns)]
        corners += [np.asarray(p, dtype=np.float64) for lm in self.landmarks for p in lm.points]
        pts = np.array(corners)
        return (float(pts[:, 0].min() - margin), float(pts[:, 0].max() + margin),
                float(pts[:, 1].min() - margin), float(pts[:, 1].max() + margin))

    # ------------------------------------------------------------------ plain data

    def as_dict(self) -> dict:
        return {
            "name": self.name, "rows": self.rows, "columns": self.columns,
            "row_spacing": self.row_spacing, "plant_spacing": self.plant_spacing,
            "origin": list(self.origin), "orientation_deg": self.orientation_deg,
            "landmarks": [lm.as_dict() for lm in self.landmarks],
        }

    @classmethod
    def from_dict(cls, data: dict) -> Layout:
        """A layout from the dict of :meth:`as_dict`; every mistake is a :class:`PhenoMVSError`."""
        if not isinstance(data, dict):
            raise PhenoMVSError("a layout must be an object with rows, columns, row_spacing and plant_spacing")
        missing = [k for k in ("rows", "columns", "row_spacing", "plant_spacing") if k not in data]
        if missing:
            raise PhenoMVSError(f"layout is missing {', '.join(missing)}")
        try:
            landmarks = tuple(_landmark(item) for item in data.get("landmarks") or [])
            origin = tuple(float(v) for v in data.get("origin", (0.0, 0.0)))
            if len(origin) != 2:
                raise ValueError("origin needs two numbers x, y")
            return cls(rows=_whole(data["rows"], "rows"), columns=_whole(data["columns"], "columns"),
                       row_spacing=float(data["row_spacing"]), plant_spacing=float(data["plant_spacing"]),
                       origin=origin, orientation_deg=float(data.get("orientation_deg", 0.0)),
                       landmarks=landmarks, name=str(data.get("name", "")))
        except (TypeError, ValueError) as exc:
            raise PhenoMVSError(f"layout: {exc}") from None


def load_layout(path: str | Path) -> Layout:
    """Read a layout from a JSON (``.json``) or YAML (``.yaml``/``.yml``) file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PhenoMVSError(f"cannot read layout {path}: {exc.strerror or exc}") from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # noqa: BLE001 - any parse error is the user's file
        raise PhenoMVSError(f"layout {path} is not valid {path.suffix.lstrip('.') or 'JSON'}: {exc}") from None
    return Layout.from_dict(data)


def _whole(value, name: str) -> int:
    if isinstance(value, bool) or float(value) != int(float(value)):
        raise ValueError(f"{name} must be a whole number, got {value!r}")
    return int(float(value))


def _landmark(item) -> Landmark:
    if not isinstance(item, dict) or "name" not in item or "points" not in item:
        raise ValueError("each landmark needs a name and points [[x, y], ...]")
    points = np.asarray(item["points"], dtype=np.float64)
    if points.ndim == 1:
        points = points.reshape(1, -1)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0 or not np.all(np.isfinite(points)):
        raise ValueError(f"landmark {item['name']!r}: points must be [[x, y], ...] in metres")
    return Landmark(name=str(item["name"]), kind=str(item.get("kind", "")),
                    points=tuple((float(x), float(y)) for x, y in points))
