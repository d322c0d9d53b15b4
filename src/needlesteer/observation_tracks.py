"""The tracks CSV of a recording: marker positions over time, as a camera measured them.

Columns ``t_s, marker, x_mm, y_mm, z_mm`` and optionally ``sigma_mm`` (that row's
uncertainty; empty for none); ``z_mm`` is read for its presence only (planar tracking).
:func:`read_tracks` reads the file named by an observation header's ``[tracks]`` table in
one pass, O(N) for N rows, and records each problem (a bad number, an empty marker, a
time that does not increase for its marker, a negative time) as one line naming the file
and the line; after five, the rest wait until those are fixed.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from needlesteer.se3 import FloatArray

__all__ = ["TRACK_COLUMNS", "Tracks", "read_tracks"]

TRACK_COLUMNS = ("t_s", "marker", "x_mm", "y_mm", "z_mm")
"""The columns a tracks file must have (``sigma_mm`` may follow)."""

_MAX_ROW_PROBLEMS = 5


@dataclass(frozen=True)
class Tracks:
    """The rows of a tracks file, in file order.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Time from the first rotation, s.
    marker : tuple of str, length N
    xy_mm : ndarray, shape (N, 2)
    sigma_mm : ndarray, shape (N,)
        NaN where the row states none.
    """

    t_s: FloatArray
    marker: tuple[str, ...]
    xy_mm: FloatArray
    sigma_mm: FloatArray


def read_tracks(raw: Any, source: str, folder: Path | None, problems: list[str]) -> Tracks | None:
    """The tracks named by a header's ``[tracks]`` table (``file``, relative to ``folder``).

    Returns None, with the problems appended, when the file cannot be used.
    """
    path = _tracks_path(raw, source, folder, problems)
    rows = None if path is None else _csv_rows(path, problems)
    if path is None or rows is None:
        return None
    head = [h.strip() for h in rows[0]]
    missing = [c for c in TRACK_COLUMNS if c not in head]
    if missing:
        problems.append(
            f"{path.name}: missing column {', '.join(missing)} (the columns are "
            f"{', '.join(TRACK_COLUMNS)}[, sigma_mm]; found {', '.join(head)})"
        )
        return None
    return _read_rows(rows, head, path.name, problems)


def _tracks_path(raw: Any, source: str, folder: Path | None, problems: list[str]) -> Path | None:
    if not isinstance(raw, dict) or not isinstance(raw.get("file"), str):
        problems.append(f'{source}: tracks must be a table with file = "<tracks.csv>"')
        return None
    path = Path(raw["file"])
    if not path.is_absolute() and folder is not None:
        path = folder / path
    if not path.is_file():
        problems.append(
            f"{source}: tracks.file = {raw['file']!r} is not an existing file (a path "
            "relative to the header)"
        )
        return None
    return path


def _csv_rows(path: Path, problems: list[str]) -> list[list[str]] | None:
    """The CSV's rows, header first; None (a problem recorded) when unreadable or empty."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        problems.append(f"{path.name}: cannot read the CSV ({exc})")
        return None
    if not rows:
        problems.append(f"{path.name}: empty file (columns {', '.join(TRACK_COLUMNS)})")
        return None
    return rows


def _read_rows(
    rows: list[list[str]], head: list[str], name: str, problems: list[str]
) -> Tracks | None:
    """The data rows: each parsed, each marker's times increasing from 0."""
    col = {c: head.index(c) for c in head}
    t, names, xy, sig = [], [], [], []
    last: dict[str, float] = {}
    before = len(problems)
    for line, row in enumerate(rows[1:], start=2):
        if not any(v.strip() for v in row):
            continue
        if len(problems) - before >= _MAX_ROW_PROBLEMS:
            problems.append(f"{name}: more problems follow; fix these first")
            break
        if len(row) < len(head):
            problems.append(f"{name} line {line}: {len(row)} fields, expected {len(head)}")
            continue
        parsed = _parse_row(row, col, f"{name} line {line}", problems)
        if parsed is None:
            continue
        values, marker = parsed
        if marker in last and values["t_s"] <= last[marker]:
            problems.append(
                f"{name} line {line}: t_s = {values['t_s']:g} after {last[marker]:g} for "
                f"marker {marker}: each marker's times must increase"
            )
            continue
        if values["t_s"] < 0:
            problems.append(
                f"{name} line {line}: t_s = {values['t_s']:g}: time runs from the first "
                "rotation (>= 0 s)"
            )
            continue
        last[marker] = values["t_s"]
        t.append(values["t_s"])
        names.append(marker)
        xy.append((values["x_mm"], values["y_mm"]))
        sig.append(values.get("sigma_mm", math.nan))
    if len(problems) > before:
        return None
    if not t:
        problems.append(f"{name}: no measurements (only the header row)")
        return None
    return Tracks(
        np.asarray(t, dtype=np.float64),
        tuple(names),
        np.asarray(xy, dtype=np.float64),
        np.asarray(sig, dtype=np.float64),
    )


def _parse_row(
    row: list[str], col: dict[str, int], where: str, problems: list[str]
) -> tuple[dict[str, float], str] | None:
    """One row's numbers (t_s, x_mm, y_mm[, sigma_mm]) and marker; None after a problem."""
    values = {}
    bad = False
    for c in ("t_s", "x_mm", "y_mm", *(("sigma_mm",) if "sigma_mm" in col else ())):
        text = row[col[c]].strip()
        if c == "sigma_mm" and text == "":
            values[c] = math.nan
            continue
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v) or (c == "sigma_mm" and v <= 0):
            allowed = "a finite number > 0 (or empty)" if c == "sigma_mm" else "a finite number"
            problems.append(f"{where}: {c} = {text!r}: must be {allowed}")
            bad = True
        values[c] = v
    marker = row[col["marker"]].strip()
    if not marker:
        problems.append(f"{where}: marker is empty")
        bad = True
    return None if bad else (values, marker)
