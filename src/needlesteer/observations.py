"""Recorded insertions: the observation files that calibration reads.

An observation file is a small TOML header that names the executed plan, with the
measurements as tracks (a CSV), as a summary (per marker the final position and the
maximal displacement per axis, the form papers report), or both::

    format = "needlesteer-observations"
    format_version = 1
    name = "my-phantom-run-3"
    scenario = "paper-phantom"        # optional: the scenario it was recorded on

    [plan]
    bevel_deg = [0.20, 178.86, -0.24] # absolute bevel angles, or rotations_deg (relative)
    base_travel_mm = [34.0, 33.0, 33.0]
    speed_mm_s = 5.0                  # optional, default the scenario's; so are
    pause_after_rotation_s = 10.0     # the pause after each rotation and
    hold_at_end_s = 10.0              # the rest after the last segment

    [uncertainty]
    sigma_mm = 0.1                    # optional: one standard deviation of a coordinate

    [tracks]
    file = "tracks.csv"               # relative to this file

    [summary.O2]
    final_mm = [55.34, 40.91]         # x, y (a z is allowed and ignored)
    max_displacement_mm = { x = 0.07, y = 1.55 }
    [summary.tip]
    final_mm = [52.03, 97.73]

The tracks CSV has the columns ``t_s, marker, x_mm, y_mm, z_mm`` and optionally
``sigma_mm`` (that row's uncertainty); ``z_mm`` may be empty (planar tracking); a marker
named ``tip`` is the needle tip. Time runs from the first rotation, on the clock of
``needlesteer simulate``'s ``markers.csv``, which is itself a valid tracks file. A CSV given
alone is read with the header of the same name and suffix ``.toml`` beside it.

Without a stated uncertainty the measurements are weighted equally and the standard errors
of a fit come from its residuals (a reduced chi-square of one).

Loading reads the header and the tracks CSV (:mod:`needlesteer.observation_tracks`) once,
O(N) for N rows, and raises every problem found together as one :class:`ObservationError`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from needlesteer.errors import NeedlesteerInputError
from needlesteer.observation_tracks import Tracks, read_tracks
from needlesteer.se3 import FloatArray

__all__ = [
    "OBSERVATIONS_FORMAT",
    "ObservationError",
    "Observations",
    "SummaryEntry",
    "builtin_observations",
    "load_observations",
]

OBSERVATIONS_FORMAT = "needlesteer-observations"


class ObservationError(NeedlesteerInputError):
    """An observation file that cannot be used; ``problems`` has one line per problem."""

    def __init__(self, problems: list[str]):
        super().__init__("; ".join(problems))
        self.problems = problems


@dataclass(frozen=True)
class SummaryEntry:
    """What a summary says of one marker (or the tip): final xy, maximal |dx|, |dy|."""

    final_mm: FloatArray | None = None
    max_displacement_mm: FloatArray | None = None
    sigma_mm: float | None = None


@dataclass(frozen=True)
class Observations:
    """A recorded insertion: the plan that was executed and what was measured.

    Attributes
    ----------
    name : str
    scenario : str
        The scenario it was recorded on ("" when the file does not say).
    rotations_rad : ndarray, shape (n,)
        Relative base turns before each segment.
    base_lengths_mm : ndarray, shape (n,)
        Base travel of each segment.
    speed_mm_s, pause_after_rotation_s, hold_at_end_s : float or None
        The recorded timing (None: the scenario's).
    sigma_mm : float or None
        Default uncertainty of a coordinate (None: unknown).
    track_t_s : ndarray, shape (N,)
    track_marker : tuple of str, length N
    track_xy_mm : ndarray, shape (N, 2)
    track_sigma_mm : ndarray, shape (N,)
        NaN where the row states none.
    summary : dict of str to SummaryEntry
    """

    name: str
    scenario: str
    rotations_rad: FloatArray
    base_lengths_mm: FloatArray
    speed_mm_s: float | None = None
    pause_after_rotation_s: float | None = None
    hold_at_end_s: float | None = None
    sigma_mm: float | None = None
    track_t_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    track_marker: tuple[str, ...] = ()
    track_xy_mm: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    track_sigma_mm: FloatArray = field(default_factory=lambda: np.zeros(0))
    summary: dict[str, SummaryEntry] = field(default_factory=dict)

    @property
    def markers(self) -> list[str]:
        """Every marker the file measures (``tip`` included), in order of appearance."""
        names = dict.fromkeys([*self.track_marker, *self.summary])
        return list(names)

    @property
    def n_values(self) -> int:
        """Number of measured coordinates (the residuals of a fit)."""
        n = 2 * len(self.track_t_s)
        for e in self.summary.values():
            n += 2 * (e.final_mm is not None) + 2 * (e.max_displacement_mm is not None)
        return n

    def check_against(
        self,
        marker_names: tuple[str, ...],
        needle_length_mm: float,
        tissue_size_mm: tuple[float, ...] | None = None,
    ) -> list[str]:
        """Problems of these observations with a scenario's markers, needle and tissue.

        With ``tissue_size_mm``, every measured position must lie within the tissue block
        grown by its own size (markers move, but not that far), and every displacement
        within that size: a value of 1e300 is a broken file, not a measurement.
        """
        problems = []
        if tissue_size_mm is not None:
            size = np.asarray(tissue_size_mm[:2], dtype=np.float64)
            lo, hi = -size, 2.0 * size
            bad = np.flatnonzero(np.any((self.track_xy_mm < lo) | (self.track_xy_mm > hi), axis=1))
            if len(bad):
                i = int(bad[0])
                problems.append(
                    f"{self.name}: tracks row {i + 1} ({self.track_marker[i]} at t = "
                    f"{self.track_t_s[i]:g} s) = {self.track_xy_mm[i].tolist()} mm is far "
                    f"outside the tissue (0..{size.tolist()} mm): {len(bad)} row(s) like it"
                )
            for name, e in self.summary.items():
                if e.final_mm is not None and np.any((e.final_mm < lo) | (e.final_mm > hi)):
                    problems.append(
                        f"{self.name}: summary {name} final_mm = {e.final_mm.tolist()} is far "
                        f"outside the tissue (0..{size.tolist()} mm)"
                    )
                md = e.max_displacement_mm
                if md is not None and np.any(md > size):
                    problems.append(
                        f"{self.name}: summary {name} max_displacement_mm = {md.tolist()} is "
                        f"larger than the tissue ({size.tolist()} mm)"
                    )
        known = ("tip", *marker_names)
        for name in self.markers:
            if name not in known:
                problems.append(
                    f"{self.name}: marker {name!r} is not in the scenario (its markers: "
                    f"{', '.join(known)})"
                )
        total = float(np.sum(self.base_lengths_mm))
        if total > needle_length_mm:
            problems.append(
                f"{self.name}: plan.base_travel_mm sums to {total:g} mm, more than "
                f"needle.length_mm = {needle_length_mm:g} mm"
            )
        return problems


def builtin_observations() -> list[str]:
    """Names of the recordings shipped with needlesteer.

    >>> builtin_observations()
    ['paper-3rotation', 'paper-4rotation']
    """
    folder = resources.files("needlesteer") / "data" / "observations"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_observations(name_or_path: str | Path) -> Observations:
    """Read a built-in recording by name, or an observation file (TOML header or CSV).

    Raises
    ------
    ObservationError
        Unreadable or malformed file, a missing column, a NaN, times that do not increase.

    Examples
    --------
    >>> obs = load_observations("paper-3rotation")
    >>> obs.markers, obs.n_values
    (['O2', 'O5', 'G', 'tip'], 14)
    """
    text = str(name_or_path)
    path = Path(text)
    if text in builtin_observations() and not path.exists():
        res = resources.files("needlesteer") / "data" / "observations" / f"{text}.toml"
        return _from_header(_parse_toml(res.read_text(encoding="utf-8"), text), text, None)
    if not path.is_file():
        known = ", ".join(builtin_observations())
        raise ObservationError(
            [f"observations {text!r} is neither a built-in recording ({known}) nor a file"]
        )
    if path.suffix.lower() == ".csv":
        header = path.with_suffix(".toml")
        if not header.is_file():
            raise ObservationError(
                [
                    f"{path.name}: a tracks file needs its header {header.name} beside it "
                    "(the plan that was executed: see 'needlesteer calibrate --help')"
                ]
            )
        data = _parse_toml(_read_text(header), header.name)
        data.setdefault("tracks", {})["file"] = path.name
        return _from_header(data, header.name, header.parent)
    return _from_header(_parse_toml(_read_text(path), path.name), path.name, path.parent)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ObservationError([f"{path.name}: cannot read the file ({exc})"]) from None


def _parse_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ObservationError([f"{source}: malformed TOML: {exc}"]) from None


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _numbers(
    value: Any, where: str, problems: list[str], length: int | None = None
) -> FloatArray | None:
    ok = isinstance(value, list) and value and all(_is_number(v) for v in value)
    if ok and length is not None and len(value) not in (length, length + 1):
        ok = False
    if not ok:
        size = "" if length is None else f" of {length} (or {length + 1})"
        problems.append(f"{where} = {value!r}: must be a list{size} of finite numbers")
        return None
    return np.asarray(value, dtype=np.float64)


def _positive(data: dict[str, Any], key: str, where: str, problems: list[str]) -> float | None:
    if key not in data:
        return None
    v = data[key]
    if not _is_number(v) or v < 0 or (v == 0 and key in ("speed_mm_s", "sigma_mm")):
        allowed = "> 0" if key in ("speed_mm_s", "sigma_mm") else ">= 0"
        problems.append(f"{where}.{key} = {v!r}: must be a finite number {allowed}")
        return None
    return float(v)


def _from_header(data: dict[str, Any], source: str, folder: Path | None) -> Observations:
    problems: list[str] = []
    _check_format(data, source, problems)
    name = str(data.get("name", Path(source).stem))
    plan = data.get("plan")
    rotations = lengths = None
    timing: dict[str, float | None] = {}
    if not isinstance(plan, dict):
        problems.append(
            f"{source}: no [plan] table: the executed plan (bevel_deg or rotations_deg, "
            "base_travel_mm) is needed"
        )
    else:
        rotations, lengths, timing = _read_plan(plan, source, problems)
    unc = data.get("uncertainty", {})
    sigma = _positive(unc, "sigma_mm", f"{source}: uncertainty", problems) if unc else None
    summary = _read_summary(data.get("summary", {}), source, problems)
    tracks: Tracks | None = None
    if "tracks" in data:
        tracks = read_tracks(data["tracks"], source, folder, problems)
    if tracks is None and not summary and not problems:
        problems.append(f"{source}: nothing measured: give [tracks] file or [summary.<marker>]")
    if problems:
        raise ObservationError(problems)
    assert rotations is not None and lengths is not None
    if tracks is None:
        tracks = Tracks(np.zeros(0), (), np.zeros((0, 2)), np.zeros(0))
    return Observations(
        name=name,
        scenario=str(data.get("scenario", "")),
        rotations_rad=rotations,
        base_lengths_mm=lengths,
        speed_mm_s=timing["speed_mm_s"],
        pause_after_rotation_s=timing["pause_after_rotation_s"],
        hold_at_end_s=timing["hold_at_end_s"],
        sigma_mm=sigma,
        track_t_s=tracks.t_s,
        track_marker=tracks.marker,
        track_xy_mm=tracks.xy_mm,
        track_sigma_mm=tracks.sigma_mm,
        summary=summary,
    )


def _check_format(data: dict[str, Any], source: str, problems: list[str]) -> None:
    """The header's format, version and top-level keys."""
    fmt = data.get("format", OBSERVATIONS_FORMAT)
    if fmt != OBSERVATIONS_FORMAT:
        problems.append(f"{source}: format = {fmt!r}: must be {OBSERVATIONS_FORMAT!r}")
    version = data.get("format_version", 1)
    if version != 1:
        problems.append(f"{source}: format_version = {version!r}: this needlesteer reads 1")
    known_top = {"format", "format_version", "name", "description", "scenario", "plan"}
    known_top |= {"uncertainty", "tracks", "summary"}
    for key in data:
        if key not in known_top:
            problems.append(f"{source}: unknown key {key!r} (allowed: {', '.join(known_top)})")


def _read_plan(
    plan: dict[str, Any], source: str, problems: list[str]
) -> tuple[FloatArray | None, FloatArray | None, dict[str, float | None]]:
    """The executed plan: relative rotations (rad), base travel (mm), and its timing."""
    rotations = None
    lengths = _numbers(plan.get("base_travel_mm"), f"{source}: plan.base_travel_mm", problems)
    if lengths is not None and np.any(lengths <= 0):
        problems.append(
            f"{source}: plan.base_travel_mm = {lengths.tolist()}: every segment must "
            "advance (> 0 mm)"
        )
    if ("bevel_deg" in plan) == ("rotations_deg" in plan):
        problems.append(
            f"{source}: plan needs exactly one of bevel_deg (absolute) or rotations_deg (relative)"
        )
    else:
        key = "bevel_deg" if "bevel_deg" in plan else "rotations_deg"
        angles = _numbers(plan[key], f"{source}: plan.{key}", problems)
        if angles is not None:
            rel = np.diff(angles, prepend=0.0) if key == "bevel_deg" else angles
            rotations = np.radians(rel)
            if lengths is not None and len(angles) != len(lengths):
                problems.append(
                    f"{source}: plan.{key} has {len(angles)} angles but "
                    f"plan.base_travel_mm {len(lengths)} segments: one angle per segment"
                )
    timing: dict[str, float | None] = {}
    for key in ("speed_mm_s", "pause_after_rotation_s", "hold_at_end_s"):
        timing[key] = _positive(plan, key, f"{source}: plan", problems)
    return rotations, lengths, timing


def _read_summary(raw: Any, source: str, problems: list[str]) -> dict[str, SummaryEntry]:
    if not isinstance(raw, dict):
        problems.append(f"{source}: summary must be tables [summary.<marker>]")
        return {}
    out = {}
    for marker, entry in raw.items():
        where = f"{source}: summary.{marker}"
        if not isinstance(entry, dict):
            problems.append(f"{where} must be a table (final_mm, max_displacement_mm)")
            continue
        for key in entry:
            if key not in ("final_mm", "max_displacement_mm", "sigma_mm"):
                problems.append(
                    f"{where}: unknown key {key!r} (allowed: final_mm, max_displacement_mm, "
                    "sigma_mm)"
                )
        final = None
        if "final_mm" in entry:
            final = _numbers(entry["final_mm"], f"{where}.final_mm", problems, length=2)
        peak = None
        if "max_displacement_mm" in entry:
            m = entry["max_displacement_mm"]
            if (
                isinstance(m, dict)
                and set(m) == {"x", "y"}
                and all(_is_number(v) and v >= 0 for v in m.values())
            ):
                peak = np.array([m["x"], m["y"]], dtype=np.float64)
            else:
                problems.append(
                    f"{where}.max_displacement_mm = {m!r}: must be {{ x = ..., y = ... }}, "
                    "finite numbers >= 0 (mm)"
                )
        if marker == "tip" and "max_displacement_mm" in entry:
            problems.append(f"{where}: the tip has a final position, not a max displacement")
        if "final_mm" not in entry and "max_displacement_mm" not in entry:
            problems.append(f"{where}: give final_mm, max_displacement_mm or both")
        sigma = _positive(entry, "sigma_mm", where, problems)
        out[str(marker)] = SummaryEntry(None if final is None else final[:2], peak, sigma)
    return out
