"""Argument types shared by the commands: each turns a string into a value or a clear error."""

from __future__ import annotations

import argparse

from phenomvs.errors import PhenoMVSError


def parse_up(text: str) -> tuple[float, float, float] | None:
    """``auto`` (None) or a non-zero direction ``X,Y,Z``."""
    if text.strip().lower() == "auto":
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise PhenoMVSError(f"--up must be 'auto' or three numbers X,Y,Z, got {text!r}") from None
    if len(values) != 3 or not any(values) or not all(map(_finite, values)):
        raise PhenoMVSError(f"--up must be a non-zero direction X,Y,Z, got {text!r}")
    return values  # type: ignore[return-value]


def positive_int(text: str) -> int:
    value = _whole_number(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    value = _whole_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _whole_number(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def stage(text: str) -> int:
    """A growth stage, 1 (seedling) to 7 (fruiting)."""
    value = positive_int(text)
    if value > 7:
        raise argparse.ArgumentTypeError(f"growth stages run from 1 to 7, got {value}")
    return value


def _finite(value: float) -> bool:
    return value == value and abs(value) != float("inf")
