"""Reading a scenario table (as parsed from TOML) into a valid :class:`Scenario`.

:func:`scenario_from_dict` reads the file's sections in a fixed order, one reader
function per section (tissue, needle, entry, insertion, target, obstacles, cost, planner,
interaction, regions, mesh), each through a :class:`~needlesteer.scenario.table.TableReader`
that records problems instead of raising. When every section is valid alone, the checks
that involve several sections run (:mod:`needlesteer.scenario.checks`). Every problem found
gives one line naming the field, the value and what is allowed, and all of them are raised
together, prefixed with the source's name, as one :class:`ScenarioError`.

Cost: one pass over the table, O(K + R) for K obstacles and R regions.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any, cast, get_args

import numpy as np

from needlesteer.anatomy.moving import TRACKING_PREFIX
from needlesteer.cost import CostParameters
from needlesteer.scenario.checks import cross_check
from needlesteer.scenario.read_tissue import (
    read_interaction,
    read_mesh_settings,
    read_regions,
    read_tissue,
)
from needlesteer.scenario.structures import read_structures
from needlesteer.scenario.table import MISSING, TableReader, nan_to, tuple3
from needlesteer.scenario.target_region import read_alternatives
from needlesteer.scenario.uncertainty_table import read_uncertainty
from needlesteer.scenario.values import (
    AIMS,
    FORMAT_VERSION,
    MAX_SEGMENTS,
    Entry,
    Frame,
    Insertion,
    Marker,
    Needle,
    PlannerSettings,
    Scenario,
    ScenarioError,
    StructureSpec,
)
from needlesteer.se3 import FloatArray

__all__ = ["scenario_from_dict"]

TOP_KEYS = [
    "format_version",
    "name",
    "description",
    "frame",
    "tissue",
    "needle",
    "entry",
    "insertion",
    "target",
    "obstacles",
    "structures",
    "cost",
    "planner",
    "interaction",
    "mesh",
    "regions",
    "uncertainty",
]
"""The sections (and top-level keys) of a scenario file, in the order they are written."""


def scenario_from_dict(data: dict[str, Any], source: str = "scenario") -> Scenario:
    """Validate a scenario table (as read from TOML) and build the :class:`Scenario`.

    Raises
    ------
    ScenarioError
        With one line per problem, each naming the field, its value and what is allowed.

    Examples
    --------
    >>> scenario_from_dict({"format_version": 2}, "a.toml")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    needlesteer.scenario.values.ScenarioError: a.toml: format_version = 2 is not allowed: ...
    """
    problems: list[str] = []
    top = TableReader(data, "", problems, TOP_KEYS)
    name, description = _read_header(top, source)
    frame = cast(
        Frame,
        top.string("frame", "the frame of the coordinates", default="RAS", choices=get_args(Frame)),
    )
    tissue = read_tissue(data.get("tissue", {}), problems)
    needle = _read_needle(data.get("needle", {}), problems)
    entry = _read_entry(data.get("entry", {}), problems)
    insertion = _read_insertion(data.get("insertion", {}), problems)
    target, tolerance = _read_marker(
        data.get("target", {}), "target", problems, "target", is_target=True
    )
    obstacles = _read_obstacles(data.get("obstacles", []), problems, top)
    structures = read_structures(data.get("structures", []), problems, top)
    _check_unique_names(target, (*obstacles, *structures), problems)
    cost = _read_cost(data.get("cost", {}), problems)
    planner = _read_planner(data.get("planner", {}), problems)
    interaction = read_interaction(data.get("interaction", {}), problems, tissue)
    regions = read_regions(data.get("regions", []), problems, top)
    mesh = read_mesh_settings(data.get("mesh", {}), problems)
    raw_interaction = data.get("interaction", {})
    if mesh.dimension == 3 and isinstance(raw_interaction, dict) and "loads" not in raw_interaction:
        # a point load is no needle in 3D (its response grows like 1/h): spread by default
        interaction = replace(interaction, loads="distributed")
    top.finish()
    scenario = Scenario(
        name=name,
        description=description,
        tissue=tissue,
        needle=needle,
        entry=entry,
        insertion=insertion,
        target=target,
        tolerance_mm=tolerance,
        obstacles=obstacles,
        cost=cost,
        planner=planner,
        interaction=interaction,
        mesh=mesh,
        regions=regions,
        frame=frame,
        structures=structures,
        target_alternatives=read_alternatives(data.get("target", {}), problems),
        uncertainty=read_uncertainty(data.get("uncertainty", {}), problems),
    )
    if not problems:
        problems.extend(cross_check(scenario))
    if problems:
        raise ScenarioError([f"{source}: {p}" for p in problems])
    return scenario


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v), dtype=np.float64)


def _read_header(top: TableReader, source: str) -> tuple[str, str]:
    """The format version (checked), the scenario's name and description."""
    version = top.number(
        "format_version",
        f"the scenario format, {FORMAT_VERSION}",
        default=FORMAT_VERSION,
        integer=True,
    )
    if version == version and version != FORMAT_VERSION:
        top.problem("format_version", int(version), f"this needlesteer reads {FORMAT_VERSION}")
    name = top.string("name", "the scenario's name", default=source)
    description = top.string("description", "one line", default="")
    return name, description


def _read_needle(data: Any, problems: list[str]) -> Needle:
    sec = TableReader(
        data,
        "needle",
        problems,
        [
            "diameter_mm",
            "length_mm",
            "bevel_angle_deg",
            "curvature_per_mm",
            "bevel_offset_deg",
            "torsion_lag",
        ],
    )
    needle = Needle(
        diameter_mm=sec.number("diameter_mm", "mm, a needle: at most 10", gt=0.0, le=10.0),
        length_mm=sec.number("length_mm", "mm, at most 2000", gt=0.0, le=2000.0),
        bevel_angle_deg=sec.number("bevel_angle_deg", "degrees", gt=0.0, lt=90.0, default=30.0),
        curvature_per_mm=sec.number(
            "curvature_per_mm",
            "1/mm, the inverse of the needle's bending radius, at most 0.2: a 5 mm radius",
            ge=0.0,
            le=0.2,
        ),
        bevel_offset_deg=sec.number(
            "bevel_offset_deg", "degrees, the tip's bevel off the base's", default=0.0,
            ge=-180.0, le=180.0,
        ),
        torsion_lag=sec.number(
            "torsion_lag", "the share of each base turn the tip misses", default=0.0,
            ge=0.0, lt=1.0,
        ),
    )  # fmt: skip
    sec.finish()
    return needle


def _read_entry(data: Any, problems: list[str]) -> Entry:
    keys = ["start_mm", "direction", "bevel_zero_direction", "region_mm", "region_spacing_mm"]
    sec = TableReader(data, "entry", problems, keys)
    start = sec.vector("start_mm", "entry point x, y, z in mm, on the tissue surface")
    direction = sec.vector("direction", "insertion direction, a nonzero vector")
    bevel0 = sec.vector(
        "bevel_zero_direction", "where the tip curves at bevel 0, perpendicular to the direction"
    )
    for key, vec in (("direction", direction), ("bevel_zero_direction", bevel0)):
        if np.all(np.isfinite(vec)) and np.linalg.norm(vec) < 1e-12:
            sec.problem(f"entry.{key}", vec.tolist(), "must be a nonzero vector")
            vec[:] = np.nan
    if np.all(np.isfinite(direction)) and np.all(np.isfinite(bevel0)):
        raw_direction, raw_bevel0 = direction.tolist(), bevel0.tolist()
        direction, bevel0 = _unit(direction), _unit(bevel0)
        if abs(float(direction @ bevel0)) > 1e-6:
            sec.problem(
                "entry.bevel_zero_direction",
                raw_bevel0,
                f"must be perpendicular to entry.direction {raw_direction}",
            )
    region = _read_entry_region(sec)
    spacing = sec.number(
        "region_spacing_mm", "mm, the entry region's grid", gt=0.1, le=50.0, default=4.0
    )
    entry = Entry(tuple3(start), tuple3(direction), tuple3(bevel0), region, nan_to(spacing, 4.0))
    sec.finish()
    return entry


def _read_entry_region(sec: TableReader) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """``entry.region_mm``: two (min, max) offsets along the entry face's axes, mm."""
    raw = sec.data.get("region_mm")
    if raw is None:
        return None
    ok = (
        isinstance(raw, list)
        and len(raw) == 2
        and all(
            isinstance(r, list)
            and len(r) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in r)
            and math.isfinite(r[0])
            and math.isfinite(r[1])
            and -1000.0 <= r[0] <= 0.0 <= r[1] <= 1000.0
            for r in raw
        )
    )
    if not ok:
        sec.problem(
            "entry.region_mm",
            raw,
            "must be [[min, max], [min, max]]: offsets from start_mm along the entry face's "
            "two axes, min <= 0 <= max (mm)",
        )
        return None
    return ((float(raw[0][0]), float(raw[0][1])), (float(raw[1][0]), float(raw[1][1])))


def _read_segment_lengths(sec: TableReader) -> tuple[float, ...]:
    """``insertion.segment_lengths_mm``: positive, not growing, at most MAX_SEGMENTS."""
    raw = sec.data.get("segment_lengths_mm", MISSING)
    if raw is MISSING:
        sec.missing("segment_lengths_mm", "the nominal segment lengths in mm, e.g. [33.33, 33.33]")
    elif (
        not isinstance(raw, list)
        or not raw
        or any(isinstance(v, bool) or not isinstance(v, int | float) for v in raw)
    ):
        sec.problem("insertion.segment_lengths_mm", raw, "must be a non-empty list of numbers (mm)")
    elif any(not math.isfinite(v) or v <= 0 for v in raw):
        sec.problem("insertion.segment_lengths_mm", raw, "every length must be > 0 mm")
    elif any(b > a for a, b in itertools.pairwise(raw)):
        sec.problem(
            "insertion.segment_lengths_mm",
            raw,
            "lengths must not grow along the plan (paper 3.4.2: l_k-1 >= l_k)",
        )
    elif len(raw) > MAX_SEGMENTS:
        sec.problem(
            "insertion.segment_lengths_mm",
            f"{len(raw)} segments",
            f"at most {MAX_SEGMENTS} segments",
        )
    else:
        return tuple(float(v) for v in raw)
    return ()


def _read_insertion(data: Any, problems: list[str]) -> Insertion:
    keys = [
        "speed_mm_s",
        "pause_after_rotation_s",
        "segment_lengths_mm",
        "camera_rate_hz",
        "hold_at_end_s",
    ]
    sec = TableReader(data, "insertion", problems, keys)
    lengths = _read_segment_lengths(sec)
    insertion = Insertion(
        speed_mm_s=sec.number("speed_mm_s", "mm/s", ge=0.01, le=100.0),
        pause_after_rotation_s=sec.number(
            "pause_after_rotation_s", "s", ge=0.0, le=3600.0, default=0.0
        ),
        segment_lengths_mm=lengths,
        camera_rate_hz=sec.number(
            "camera_rate_hz", "Hz, the timeline's sampling", gt=0.0, le=240.0, default=12.0
        ),
        hold_at_end_s=sec.number(
            "hold_at_end_s",
            "s, the rest after the last segment",
            ge=0.0,
            le=3600.0,
            default=10.0,
        ),
    )
    sec.finish()
    return insertion


def _read_marker(
    data: Any, path: str, problems: list[str], default_name: str, *, is_target: bool
) -> tuple[Marker, float]:
    """A marker table; the target has a tolerance and no radius, an obstacle a radius."""
    own = ["tolerance_mm", "alternatives_mm", "alternative_tolerances_mm"]
    keys = ["name", "position_mm"] + (own if is_target else ["radius_mm", "margin_mm"])
    sec = TableReader(data, path, problems, keys)
    name = sec.string("name", "the marker's name", default=default_name)
    if sec.data.get("name", default_name) == "" or (name and not name.strip()):
        sec.problem(sec.name("name"), name, "must be a non-empty name")
    elif name and not name.isprintable():
        sec.problem(sec.name("name"), name, "must be printable (no newline, tab or control)")
    elif name == "tip":
        sec.problem(sec.name("name"), name, "'tip' is the needle tip's name in every output")
    elif name.startswith(TRACKING_PREFIX):
        sec.problem(sec.name("name"), name, f"names starting {TRACKING_PREFIX!r} are the tissue's")
    pos = sec.vector("position_mm", "x, y, z in mm, world frame")
    radius = 0.0
    tolerance = 0.0
    if is_target:
        tolerance = sec.number(
            "tolerance_mm", "mm, the end constraint", gt=0.0, le=50.0, default=0.5
        )
    else:
        radius = sec.number("radius_mm", "mm, 0 for a point marker", default=0.0, ge=0.0)
    margin = None
    if not is_target and "margin_mm" in sec.data:
        margin = sec.number("margin_mm", "mm, this obstacle's safety distance d0", gt=0.0)
    sec.finish()
    marker = Marker(name=name, position_mm=tuple3(pos), radius_mm=radius, margin_mm=margin)
    return marker, tolerance


def _read_obstacles(raw: Any, problems: list[str], top: TableReader) -> tuple[Marker, ...]:
    """``[[obstacles]]``, named O1, O2, ... by default."""
    obstacles: list[Marker] = []
    if not isinstance(raw, list):
        top.problem("obstacles", raw, "must be an array of tables [[obstacles]]")
    else:
        for i, item in enumerate(raw):
            marker, _ = _read_marker(
                item, f"obstacles[{i}]", problems, f"O{i + 1}", is_target=False
            )
            obstacles.append(marker)
    return tuple(obstacles)


def _check_unique_names(
    target: Marker, obstacles: tuple[Marker | StructureSpec, ...], problems: list[str]
) -> None:
    names = [target.name] + [o.name for o in obstacles]
    for dup in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"marker name {dup!r} is used more than once: names must be unique")


def _read_cost(data: Any, problems: list[str]) -> CostParameters:
    sec = TableReader(data, "cost", problems, ["kappa_g", "kappa_o", "d0_mm", "sample_spacing_mm"])
    cost = CostParameters(
        kappa_g=sec.number("kappa_g", "attractive factor", ge=0.0, default=1.0),
        kappa_o=sec.number("kappa_o", "repulsive factor", ge=0.0, default=10.0),
        d0_mm=sec.number("d0_mm", "safety distance in mm", gt=0.0, default=2.0),
        sample_spacing_mm=sec.number("sample_spacing_mm", "mm", ge=0.01, le=5.0, default=0.5),
    )
    sec.finish()
    return cost


def _read_planner(data: Any, problems: list[str]) -> PlannerSettings:
    sec = TableReader(data, "planner", problems, ["candidates", "max_segments", "aim"])
    aim = sec.data.get("aim", "exact")
    if not isinstance(aim, str) or aim not in AIMS:  # a list or a table is not hashable
        sec.problem("planner.aim", aim, f"must be one of {', '.join(AIMS)}")
        aim = "exact"
    candidates = sec.number(
        "candidates",
        "M, initial angles over the full turn",
        ge=2,
        le=3600,
        integer=True,
        default=21,
    )
    max_segments = sec.number(
        "max_segments",
        "the cap on the segment count",
        ge=1,
        le=MAX_SEGMENTS,
        integer=True,
        default=MAX_SEGMENTS,
    )
    planner = PlannerSettings(
        candidates=int(nan_to(candidates, 21)),
        max_segments=int(nan_to(max_segments, MAX_SEGMENTS)),
        aim=aim,
    )
    sec.finish()
    return planner
