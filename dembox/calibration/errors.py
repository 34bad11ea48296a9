"""The input errors of calibration, identification and study files (exit status 2).

They are ScenarioErrors (``str(e) == "<key>: expected ..., found ..."``), so the
command line reports them like every other bad input.
"""
from __future__ import annotations

import math
from typing import Any

from ..scenario import ScenarioError


class InputError(ScenarioError):
    """A file or option that cannot be used; ``key`` says where (file, row, column or key path)."""


def describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"a boolean {str(value).lower()}"
    if isinstance(value, int):
        return f"an integer {value}"
    if isinstance(value, float):
        return f"a float {value!r}"
    if isinstance(value, str):
        return f"a string {value!r}"
    if isinstance(value, list):
        return f"an array of {len(value)} item" + ("" if len(value) == 1 else "s")
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def number(v: Any, key: str, source: str, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, what: str | None = None) -> float:
    """A finite number within [low, high] (or (low, high] with low_open)."""
    expected = what or _range_text(low, high, low_open)
    if not is_number(v):
        raise InputError(key, expected, describe(v), source=source)
    v = float(v)
    if low is not None and (v < low or (low_open and v == low)):
        raise InputError(key, expected, describe(v), source=source)
    if high is not None and v > high:
        raise InputError(key, expected, describe(v), source=source)
    return v


def _range_text(low, high, low_open) -> str:
    if low is None and high is None:
        return "a finite number"
    if high is None:
        return f"a number {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f"a number <= {high:g}"
    return f"a number in {'(' if low_open else '['}{low:g}, {high:g}]"


def vector(v: Any, key: str, source: str, n: int = 3) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n or not all(is_number(x) for x in v):
        raise InputError(key, f"an array of {n} finite numbers", describe(v), source=source)
    return tuple(float(x) for x in v)


def check_keys(table: dict, allowed, prefix: str, source: str) -> None:
    import difflib
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, list(allowed), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise InputError(f"{prefix}.{k}" if prefix else k, f"one of {', '.join(allowed)}{hint}",
                             f"unknown key '{k}'", source=source)


def require(table: dict, key: str, prefix: str, source: str, expected: str) -> Any:
    if key not in table:
        raise InputError(f"{prefix}.{key}" if prefix else key, expected, "nothing (the key is missing)",
                         source=source)
    return table[key]
