"""Reading one TOML table of a scenario, recording problems instead of raising.

A :class:`TableReader` wraps one table (``tissue``, ``needle``, ``obstacles[2]``, ...) and
the shared list of problems. Each typed read (:meth:`~TableReader.number`,
:meth:`~TableReader.vector`, :meth:`~TableReader.string`) returns the value, or a
stand-in (NaN, an empty string) after appending one line that names the field, its value
and what is allowed, so that a whole file is read before anything is raised.
:meth:`~TableReader.finish` reports the keys nobody read, with the nearest known key as a
hint (``difflib``: O(k) comparisons for k keys per unknown key).
"""

from __future__ import annotations

import difflib
import math
from typing import Any

import numpy as np

from needlesteer.se3 import FloatArray

__all__ = ["MISSING", "TableReader", "nan_to", "show_value", "tuple3"]

MISSING: Any = object()
"""The default of a read that has no default: the key is required."""


def show_value(value: Any) -> str:
    """A value as a problem line shows it: strings quoted, cut at 60 characters.

    >>> show_value("strain"), show_value(list(range(30)))[-3:]
    ("'strain'", '...')
    """
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 60 else text[:57] + "..."


def tuple3(v: FloatArray) -> tuple[float, float, float]:
    """A (3,) array as a tuple of three floats."""
    return (float(v[0]), float(v[1]), float(v[2]))


def nan_to(value: float, fallback: float) -> float:
    """``value``, or ``fallback`` where a refused read left NaN."""
    return fallback if value != value else value


class TableReader:
    """Reads one TOML table, recording problems instead of raising.

    Parameters
    ----------
    data : Any
        The table as parsed; anything but a dict is itself a problem (read as empty).
    path : str
        Its dotted name in the file ("" for the top level).
    problems : list of str
        Where problem lines are appended (shared by every table of a file).
    allowed : list of str
        The keys the table may hold.
    """

    def __init__(self, data: Any, path: str, problems: list[str], allowed: list[str]):
        self.path = path
        self.problems = problems
        self.allowed = allowed
        self.reported: set[str] = set()
        if not isinstance(data, dict):
            self.problem(path, data, "must be a table")
            data = {}
        self.data: dict[str, Any] = data

    def name(self, key: str) -> str:
        """The dotted name of a key of this table."""
        return f"{self.path}.{key}" if self.path else key

    def problem(self, name: str, value: Any, allowed: str) -> None:
        """Record that field ``name`` holds ``value``, which is not allowed."""
        shown = show_value(value)
        self.problems.append(f"{name} = {shown} is not allowed: {allowed}")

    def missing(self, key: str, what: str) -> None:
        """Record a required key that is absent (or misspelt: then the misspelling, once)."""
        unknown = [k for k in self.data if k not in self.allowed and k not in self.reported]
        close = difflib.get_close_matches(key, unknown, n=1, cutoff=0.6)
        if close:
            self.reported.add(close[0])
            self.problems.append(
                f"{self.name(close[0])} is not a known key; did you mean '{key}' ({what})?"
            )
            return
        self.problems.append(f"{self.name(key)} is missing: give {what}")

    def number(
        self,
        key: str,
        what: str,
        *,
        default: Any = MISSING,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
        integer: bool = False,
    ) -> float:
        """A finite number within the given bounds; NaN after a problem."""
        value = self.data.get(key, MISSING)
        if value is MISSING:
            if default is MISSING:
                self.missing(key, what)
                return math.nan
            return float(default)
        kind = "an integer" if integer else "a number"
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or (integer and not isinstance(value, int))
        ):
            self.problem(self.name(key), value, f"must be {kind} ({what})")
            return math.nan
        if not math.isfinite(value):
            self.problem(self.name(key), value, f"must be a finite number ({what})")
            return math.nan
        checks = [
            (gt, gt is None or value > gt, ">"),
            (ge, ge is None or value >= ge, ">="),
            (lt, lt is None or value < lt, "<"),
            (le, le is None or value <= le, "<="),
        ]
        for bound, ok, op in checks:
            if not ok:
                self.problem(self.name(key), value, f"must be {op} {bound:g} ({what})")
                return math.nan
        return float(value)

    def vector(self, key: str, what: str, *, length: int = 3, default: Any = MISSING) -> FloatArray:
        """A list of ``length`` finite numbers, (length,); NaNs after a problem."""
        value = self.data.get(key, MISSING)
        if value is MISSING:
            if default is MISSING:
                self.missing(key, what)
                return np.full(length, np.nan)
            return np.asarray(default, dtype=np.float64)
        if (
            not isinstance(value, list)
            or len(value) != length
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)
        ):
            self.problem(self.name(key), value, f"must be a list of {length} numbers ({what})")
            return np.full(length, np.nan)
        arr = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            self.problem(self.name(key), value, f"must hold finite numbers ({what})")
            return np.full(length, np.nan)
        return arr

    def string(
        self,
        key: str,
        what: str,
        *,
        default: Any = MISSING,
        choices: tuple[str, ...] | None = None,
    ) -> str:
        """A string (one of ``choices`` if given); "" after a problem."""
        value = self.data.get(key, MISSING)
        if value is MISSING:
            if default is MISSING:
                self.missing(key, what)
                return ""
            return str(default)
        if not isinstance(value, str) or (choices is not None and value not in choices):
            allowed = f"one of {', '.join(choices)}" if choices else "a string"
            self.problem(self.name(key), value, f"must be {allowed} ({what})")
            return ""
        return value

    def finish(self) -> None:
        """Record every key of the table that is not allowed (and was not reported)."""
        for key in self.data:
            if key not in self.allowed and key not in self.reported:
                hint = difflib.get_close_matches(key, self.allowed, n=1, cutoff=0.5)
                tip = f"; did you mean '{hint[0]}'?" if hint else ""
                self.problems.append(
                    f"{self.name(key)} is not a known key (allowed: {', '.join(self.allowed)}){tip}"
                )
