"""Presenting results: JSON that is plain and stable, and readable tables."""

from __future__ import annotations

import json
import math
from typing import Any, Iterable

import numpy as np

from phenomvs.traits.result import TRAIT_UNITS


def to_jsonable(value: Any, digits: int = 7) -> Any:
    """Numpy types to plain Python, floats kept to ``digits`` significant digits, NaN to None."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, digits) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist(), digits)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return float(f"{value:.{digits}g}") if math.isfinite(value) else None
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def dumps(result: dict, indent: int | None = 2) -> str:
    """The result as JSON text."""
    return json.dumps(to_jsonable(result), indent=indent, ensure_ascii=False)


def format_value(value: Any, unit: str = "") -> str:
    """A trait value for a table: lengths in metres to 0.1 mm, lists shortened."""
    if value is None:
        return "—"
    if isinstance(value, (list, tuple)):
        shown = ", ".join(format_value(v, unit) for v in value[:6])
        return f"[{shown}{', …' if len(value) > 6 else ''}] ({len(value)})"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if unit == "m":
            return f"{value:.4f}"
        return f"{value:.4g}"
    return str(value)


def table(rows: Iterable[Iterable[Any]], header: Iterable[str], right: Iterable[int] = ()) -> str:
    """A plain-text table with aligned columns; the columns numbered in ``right`` align right."""
    header = [str(h) for h in header]
    rows = [[str(c) for c in row] for row in rows]
    right = set(right)
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([line(header), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


def trait_table(result: dict) -> str:
    """The traits of one result object as a table of key, value, unit."""
    rows = []
    for key, unit in TRAIT_UNITS.items():
        if key in result:
            rows.append([key, format_value(result[key], unit), unit])
    quality = result.get("quality", {})
    ground = result.get("ground")
    lines = [table(rows, ["trait", "value", "unit"], right=[1]), ""]
    leaves = result.get("leaves")
    if leaves:
        lines += [leaf_table(leaves), ""]
    lines += ["ground: not found" if ground is None else
              f"ground: normal {ground['normal']}, offset {ground['offset']} m (in the input frame)",
              f"plant points: {quality.get('points')}"]
    warnings = quality.get("warnings", [])
    pending = [w for w in warnings if w.endswith("(not measured yet)")]
    lines += [f"warning: {w}" for w in warnings if w not in pending]
    if pending:
        lines.append(f"{len(pending)} traits not measured yet (see --json for why)")
    return "\n".join(lines)


#: Columns of the per-leaf table: result key, header, unit (lengths shown in cm, area in cm²).
LEAF_COLUMNS = (("id", "leaf", ""), ("node", "node", ""), ("length", "length cm", "cm"), ("width", "width cm", "cm"),
                ("area", "area cm²", "cm²"), ("insertion_height", "insertion cm", "cm"),
                ("inclination", "inclination °", "deg"), ("azimuth", "azimuth °", "deg"))


def leaf_table(leaves: list[dict]) -> str:
    """The per-leaf traits (TRAITS.md ``leaves``) as a table, one row a leaf, bottom up.

    Lengths are shown in centimetres and areas in square centimetres (a
    leaf's metres would read 0.0x); a value not measured shows as a dash.
    """
    scale = {"cm": 100.0, "cm²": 1e4, "deg": 1.0, "": 1.0}
    rows = []
    for leaf in leaves:
        row = []
        for key, _, unit in LEAF_COLUMNS:
            value = leaf.get(key)
            if value is None:
                row.append("—")
            elif unit:
                row.append(f"{float(value) * scale[unit]:.1f}")
            else:
                row.append(str(int(value)))
        rows.append(row)
    return table(rows, [h for _, h, _ in LEAF_COLUMNS], right=range(len(LEAF_COLUMNS)))
