"""Scenarios: the tissue, the needle, the entry frame, the target and the obstacles.

A scenario is a frozen :class:`Scenario`, read from TOML by :func:`load_scenario` and
checked once, there. Every problem found gives one line that names the field, the value
and what is allowed; all of them are raised together as a :class:`ScenarioError`. A
Scenario that was built is valid, and the code behind it trusts it.

Units are in the key names (``youngs_modulus_kpa``, ``start_mm``, ``curvature_per_mm``):
mm, s, degrees and kPa in files; the dataclasses keep the file's units and say so in their
names, and :meth:`Entry.pose` gives the (4, 4) tip frame at entry.

Built-in scenarios live in ``needlesteer/data/scenarios/*.toml``; :func:`builtin_scenarios`
lists them, and :func:`load_scenario` takes either a built-in name or a path.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from needlesteer.cost import CostParameters
from needlesteer.se3 import FloatArray

__all__ = [
    "FORMAT_VERSION",
    "Entry",
    "Insertion",
    "InteractionParameters",
    "Marker",
    "MeshSettings",
    "Needle",
    "PlannerSettings",
    "Region",
    "Scenario",
    "ScenarioError",
    "Tissue",
    "builtin_scenarios",
    "interaction_range",
    "load_scenario",
    "save_scenario",
    "scenario_differences",
    "scenario_digest",
    "scenario_from_dict",
    "scenario_to_dict",
]

FORMAT_VERSION = 1
MAX_SEGMENTS = 50  # paper 3.4.2: past 50 segments the target is unreachable
MAX_ELEMENTS = 2e6  # the structured tissue mesh: larger ones do not fit a workstation's memory
# planner.aim: its values, and what each does (see PlannerSettings)
AIMS = {
    "exact": "every candidate's tip on the predicted target (the paper's)",
    "cost": "the chosen plan may end off the predicted target, within half the tolerance (or "
    "the exact aim's own miss if larger), where that lowers the general insertion error "
    "(eq. 17: wider of the obstacles within d0)",
}


class ScenarioError(ValueError):
    """A scenario that cannot be used; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class Tissue:
    """The tissue block ``[0, size_x] x [0, size_y] x [0, size_z]`` in mm, world frame."""

    size_mm: tuple[float, float, float]
    youngs_modulus_kpa: float
    poisson_ratio: float
    plane: str = "strain"

    def contains(self, point_mm: FloatArray, margin_mm: float = 0.0) -> bool:
        """True when the point lies in the block (grown by ``margin_mm``)."""
        p = np.asarray(point_mm, dtype=np.float64)
        size = np.asarray(self.size_mm)
        return bool(np.all(p >= -margin_mm) and np.all(p <= size + margin_mm))


@dataclass(frozen=True)
class Region:
    """A part of the tissue with another Young's modulus (an inclusion, a stiffer layer).

    ``shape`` is ``circle`` (``centre_mm``, ``radius_mm``) or ``box`` (``min_mm``,
    ``max_mm``), in the XOY plane of the 2D model; elements whose centroid lies inside take
    ``youngs_modulus_kpa`` (the Poisson ratio stays the tissue's).
    """

    name: str
    shape: str
    youngs_modulus_kpa: float
    centre_mm: tuple[float, float] = (0.0, 0.0)
    radius_mm: float = 0.0
    min_mm: tuple[float, float] = (0.0, 0.0)
    max_mm: tuple[float, float] = (0.0, 0.0)

    def contains(self, xy_mm: FloatArray) -> np.ndarray:
        """Which points (N, 2) lie inside, (N,) bool.

        >>> Region("r", "circle", 60.0, centre_mm=(0.0, 0.0), radius_mm=1.0).contains(
        ...     np.array([[0.5, 0.0], [2.0, 0.0]])).tolist()
        [True, False]
        """
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        if self.shape == "circle":
            return np.asarray(np.hypot(*(xy - self.centre_mm).T) <= self.radius_mm)
        lo, hi = np.asarray(self.min_mm), np.asarray(self.max_mm)
        return np.asarray(np.all((xy >= lo) & (xy <= hi), axis=1))


@dataclass(frozen=True)
class Needle:
    """The needle: diameter and length in mm, bevel angle in degrees, curvature in 1/mm."""

    diameter_mm: float
    length_mm: float
    bevel_angle_deg: float
    curvature_per_mm: float

    @property
    def radius_mm(self) -> float:
        """Half the diameter, mm."""
        return 0.5 * self.diameter_mm


@dataclass(frozen=True)
class Entry:
    """The entry frame: point on the tissue surface, insertion direction, bevel-0 direction.

    ``direction`` is body z and ``bevel_zero_direction`` body y (the way the tip curves at
    bevel angle 0); both unit vectors in the world frame.
    """

    start_mm: tuple[float, float, float]
    direction: tuple[float, float, float]
    bevel_zero_direction: tuple[float, float, float]

    def pose(self) -> FloatArray:
        """Tip frame at entry, (4, 4), world frame: columns body x, y, z and the start point.

        >>> e = Entry((53.0, 0.0, 5.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0))
        >>> e.pose()[:3, 0]  # body x = world -z, as in SPEC.md
        array([ 0.,  0., -1.])
        """
        z = np.asarray(self.direction, dtype=np.float64)
        y = np.asarray(self.bevel_zero_direction, dtype=np.float64)
        T = np.eye(4)
        T[:3, 0] = np.cross(y, z)
        T[:3, 1] = y
        T[:3, 2] = z
        T[:3, 3] = self.start_mm
        return T


@dataclass(frozen=True)
class Insertion:
    """How the needle is driven: speed, pauses after rotations, nominal segment lengths."""

    speed_mm_s: float
    pause_after_rotation_s: float
    segment_lengths_mm: tuple[float, ...]
    camera_rate_hz: float = 12.0
    hold_at_end_s: float = 10.0


@dataclass(frozen=True)
class Marker:
    """A named point (or sphere of ``radius_mm``) in the tissue, world frame, mm."""

    name: str
    position_mm: tuple[float, float, float]
    radius_mm: float = 0.0


@dataclass(frozen=True)
class InteractionParameters:
    """Needle-tissue interaction, in totals through the phantom's thickness.

    Attributes
    ----------
    friction_static_n_per_mm, friction_kinetic_n_per_mm : float
        Friction force per mm of inserted shaft at the stick limit and while slipping, N/mm.
        Equal by default: a static limit above the kinetic force makes the tissue jerk
        (stick-slip), and the marker paths then depend on the step size.
    cutting_force_n : float
        Force with which the tip pushes the tissue ahead while it cuts, N.
    puncture_force_n : float
        Reaction of the indented surface at which the tip cuts in, N.
    axial_loss : float
        Fraction of base travel that does not reach the tip after the puncture, 0..0.5.
    relaxation_time_s : float
        Time constant of the interface relaxation during pauses, s (> 0).
    relaxation_fraction : float
        Fraction of the interface forces that relax during a long pause, 0..1.
    constraint_spacing_mm : float
        Arc length between constraint points, mm.
    capture_deformed : bool
        A new constraint point is the material point under the tip in the deformed tissue
        (True, the physics), or at rest (False: then the model is exactly linear in the
        loads when no point sticks, which the tests use).
    thickness_mm : float
        Phantom thickness the 2D model stands for, mm: FE forces are totals / thickness.
    """

    friction_static_n_per_mm: float = 0.026
    friction_kinetic_n_per_mm: float = 0.026
    cutting_force_n: float = 0.6
    puncture_force_n: float = 0.25
    axial_loss: float = 0.0105
    relaxation_time_s: float = 3.0
    relaxation_fraction: float = 0.3
    constraint_spacing_mm: float = 1.0
    thickness_mm: float = 20.0
    capture_deformed: bool = True


@dataclass(frozen=True)
class MeshSettings:
    """How the tissue block is meshed (see :func:`needlesteer.tissue.mesh.block_mesh`)."""

    element_size_mm: float = 2.0
    corridor_half_width_mm: float = 6.0
    corridor_element_size_mm: float = 1.0
    order: int = 2
    fixed_edges: tuple[str, ...] = ("x_min", "x_max", "y_max")
    file: str = ""
    """A mesh file (gmsh ``.msh``, VTK, ...) instead of the structured block; "" for none."""


@dataclass(frozen=True)
class PlannerSettings:
    """Candidate fan size M (paper eq. 20), the cap on the segment count (paper 3.4.2) and
    the aim.

    ``aim``: one of :data:`AIMS`, ``"exact"`` (the paper's: inverse kinematics puts every
    candidate's tip on the predicted target) or ``"cost"`` (see
    :func:`needlesteer.planning.fan._refine`).
    """

    candidates: int = 21
    max_segments: int = MAX_SEGMENTS
    aim: str = "exact"


@dataclass(frozen=True)
class Scenario:
    """Everything a planner needs; valid by construction (see :func:`scenario_from_dict`)."""

    name: str
    description: str
    tissue: Tissue
    needle: Needle
    entry: Entry
    insertion: Insertion
    target: Marker
    tolerance_mm: float
    obstacles: tuple[Marker, ...]
    cost: CostParameters = field(default_factory=CostParameters)
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    interaction: InteractionParameters = field(default_factory=InteractionParameters)
    mesh: MeshSettings = field(default_factory=MeshSettings)
    regions: tuple[Region, ...] = ()

    @property
    def obstacle_positions_mm(self) -> FloatArray:
        """Obstacle centres, (K, 3), mm."""
        return np.array([o.position_mm for o in self.obstacles], dtype=np.float64).reshape(-1, 3)

    @property
    def obstacle_radii_mm(self) -> FloatArray:
        """Obstacle radii, (K,), mm."""
        return np.array([o.radius_mm for o in self.obstacles], dtype=np.float64)


# --------------------------------------------------------------------------- reading

_MISSING = object()


class _Section:
    """Reads one TOML table, recording problems instead of raising."""

    def __init__(self, data: Any, path: str, problems: list[str], allowed: list[str]):
        self.path = path
        self.problems = problems
        self.allowed = allowed
        self.reported: set[str] = set()
        if not isinstance(data, dict):
            self.problem(path, data, "must be a table")
            data = {}
        self.data = data

    def name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def problem(self, name: str, value: Any, allowed: str) -> None:
        shown = _show(value)
        self.problems.append(f"{name} = {shown} is not allowed: {allowed}")

    def missing(self, key: str, what: str) -> None:
        # a misspelt key (a wrong unit, say) is one mistake: report it once, as the misspelling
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
        default: Any = _MISSING,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
        integer: bool = False,
    ) -> float:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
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

    def vector(
        self, key: str, what: str, *, length: int = 3, default: Any = _MISSING
    ) -> FloatArray:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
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
        default: Any = _MISSING,
        choices: tuple[str, ...] | None = None,
    ) -> str:
        value = self.data.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                self.missing(key, what)
                return ""
            return str(default)
        if not isinstance(value, str) or (choices is not None and value not in choices):
            allowed = f"one of {', '.join(choices)}" if choices else "a string"
            self.problem(self.name(key), value, f"must be {allowed} ({what})")
            return ""
        return value

    def finish(self) -> None:
        for key in self.data:
            if key not in self.allowed and key not in self.reported:
                hint = difflib.get_close_matches(key, self.allowed, n=1, cutoff=0.5)
                tip = f"; did you mean '{hint[0]}'?" if hint else ""
                self.problems.append(
                    f"{self.name(key)} is not a known key (allowed: {', '.join(self.allowed)}){tip}"
                )


def _show(value: Any) -> str:
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v), dtype=np.float64)


def _tuple3(v: FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _read_marker(
    data: Any, path: str, problems: list[str], default_name: str, *, is_target: bool
) -> tuple[Marker, float]:
    """A marker table; the target has a tolerance and no radius, an obstacle a radius."""
    keys = ["name", "position_mm"] + (["tolerance_mm"] if is_target else ["radius_mm"])
    sec = _Section(data, path, problems, keys)
    name = sec.string("name", "the marker's name", default=default_name)
    if sec.data.get("name", default_name) == "" or (name and not name.strip()):
        sec.problem(sec.name("name"), name, "must be a non-empty name")
    elif name and not name.isprintable():
        sec.problem(sec.name("name"), name, "must be printable (no newline, tab or control)")
    elif name == "tip":
        sec.problem(sec.name("name"), name, "'tip' is the needle tip's name in every output")
    pos = sec.vector("position_mm", "x, y, z in mm, world frame")
    radius = 0.0
    tolerance = 0.0
    if is_target:
        tolerance = sec.number(
            "tolerance_mm", "mm, the end constraint", gt=0.0, le=50.0, default=0.5
        )
    else:
        radius = sec.number("radius_mm", "mm, 0 for a point marker", default=0.0, ge=0.0)
    sec.finish()
    return Marker(name=name, position_mm=_tuple3(pos), radius_mm=radius), tolerance


def scenario_from_dict(data: dict[str, Any], source: str = "scenario") -> Scenario:
    """Validate a scenario table (as read from TOML) and build the :class:`Scenario`.

    Raises
    ------
    ScenarioError
        With one line per problem, each naming the field, its value and what is allowed.
    """
    problems: list[str] = []
    top = _Section(
        data,
        "",
        problems,
        [
            "format_version",
            "name",
            "description",
            "tissue",
            "needle",
            "entry",
            "insertion",
            "target",
            "obstacles",
            "cost",
            "planner",
            "interaction",
            "mesh",
            "regions",
        ],
    )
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

    sec = _Section(
        data.get("tissue", {}),
        "tissue",
        problems,
        ["size_mm", "youngs_modulus_kpa", "poisson_ratio", "plane"],
    )
    size = sec.vector("size_mm", "extent along x, y, z in mm")
    if np.all(np.isfinite(size)) and np.any(size <= 0):
        sec.problem("tissue.size_mm", size.tolist(), "every extent must be > 0 mm")
        size = np.full(3, np.nan)
    tissue = Tissue(
        size_mm=_tuple3(size),
        youngs_modulus_kpa=sec.number(
            "youngs_modulus_kpa", "kPa, soft tissue: 0.01 to 1e5", ge=0.01, le=1e5
        ),
        poisson_ratio=sec.number("poisson_ratio", "dimensionless, 0 <= nu < 0.5", ge=0.0, lt=0.5),
        plane=sec.string("plane", "the 2D model", default="strain", choices=("strain", "stress")),
    )
    sec.finish()

    sec = _Section(
        data.get("needle", {}),
        "needle",
        problems,
        ["diameter_mm", "length_mm", "bevel_angle_deg", "curvature_per_mm"],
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
    )
    sec.finish()

    sec = _Section(
        data.get("entry", {}), "entry", problems, ["start_mm", "direction", "bevel_zero_direction"]
    )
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
    entry = Entry(_tuple3(start), _tuple3(direction), _tuple3(bevel0))
    sec.finish()

    sec = _Section(
        data.get("insertion", {}),
        "insertion",
        problems,
        [
            "speed_mm_s",
            "pause_after_rotation_s",
            "segment_lengths_mm",
            "camera_rate_hz",
            "hold_at_end_s",
        ],
    )
    raw = sec.data.get("segment_lengths_mm", _MISSING)
    lengths: tuple[float, ...] = ()
    if raw is _MISSING:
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
        lengths = tuple(float(v) for v in raw)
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

    target, tolerance = _read_marker(
        data.get("target", {}), "target", problems, "target", is_target=True
    )

    raw_obstacles = data.get("obstacles", [])
    obstacles: list[Marker] = []
    if not isinstance(raw_obstacles, list):
        top.problem("obstacles", raw_obstacles, "must be an array of tables [[obstacles]]")
    else:
        for i, item in enumerate(raw_obstacles):
            marker, _ = _read_marker(
                item, f"obstacles[{i}]", problems, f"O{i + 1}", is_target=False
            )
            obstacles.append(marker)
    names = [target.name] + [o.name for o in obstacles]
    for dup in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"marker name {dup!r} is used more than once: names must be unique")

    sec = _Section(
        data.get("cost", {}), "cost", problems, ["kappa_g", "kappa_o", "d0_mm", "sample_spacing_mm"]
    )
    cost = CostParameters(
        kappa_g=sec.number("kappa_g", "attractive factor", ge=0.0, default=1.0),
        kappa_o=sec.number("kappa_o", "repulsive factor", ge=0.0, default=10.0),
        d0_mm=sec.number("d0_mm", "safety distance in mm", gt=0.0, default=2.0),
        sample_spacing_mm=sec.number("sample_spacing_mm", "mm", ge=0.01, le=5.0, default=0.5),
    )
    sec.finish()

    sec = _Section(
        data.get("planner", {}), "planner", problems, ["candidates", "max_segments", "aim"]
    )
    aim = sec.data.get("aim", "exact")
    if aim not in AIMS:
        sec.problem("planner.aim", aim, f"must be one of {', '.join(AIMS)}")
        aim = "exact"
    planner = PlannerSettings(
        candidates=int(
            _nan_to(
                sec.number(
                    "candidates",
                    "M, initial angles over the full turn",
                    ge=2,
                    le=3600,
                    integer=True,
                    default=21,
                ),
                21,
            )
        ),
        max_segments=int(
            _nan_to(
                sec.number(
                    "max_segments",
                    "the cap on the segment count",
                    ge=1,
                    le=MAX_SEGMENTS,
                    integer=True,
                    default=MAX_SEGMENTS,
                ),
                MAX_SEGMENTS,
            )
        ),
        aim=aim,
    )
    sec.finish()
    interaction = _read_interaction(data.get("interaction", {}), problems, tissue)
    regions = _read_regions(data.get("regions", []), problems, top)
    mesh = _read_mesh_settings(data.get("mesh", {}), problems)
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
        obstacles=tuple(obstacles),
        cost=cost,
        planner=planner,
        interaction=interaction,
        mesh=mesh,
        regions=regions,
    )
    if not problems:
        problems.extend(_cross_check(scenario))
    if problems:
        raise ScenarioError([f"{source}: {p}" for p in problems])
    return scenario


_INTERACTION_FIELDS = {
    "friction_static_n_per_mm": ("N per mm of inserted shaft, the stick limit", 0.0, 1.0),
    "friction_kinetic_n_per_mm": ("N per mm of inserted shaft, while slipping", 0.0, 1.0),
    "cutting_force_n": ("N, the push of the tip on the tissue ahead", 0.0, 20.0),
    "puncture_force_n": ("N, the surface reaction at which the tip cuts in", 0.0, 20.0),
    "axial_loss": ("fraction of base travel lost after the puncture", 0.0, 0.5),
    "relaxation_time_s": ("s, the interface relaxation time constant", 1e-3, 1e4),
    "relaxation_fraction": ("fraction of interface force that relaxes in a pause", 0.0, 1.0),
    "constraint_spacing_mm": ("mm between constraint points", 0.1, 10.0),
    "thickness_mm": ("mm of phantom the 2D model stands for", 0.1, 1e3),
}


def interaction_range(key: str) -> tuple[float, float]:
    """The allowed range of an interaction parameter (a field of InteractionParameters).

    >>> interaction_range("axial_loss")
    (0.0, 0.5)
    """
    _, lo, hi = _INTERACTION_FIELDS[key]
    return float(lo), float(hi)


def _read_interaction(data: Any, problems: list[str], tissue: Tissue) -> InteractionParameters:
    sec = _Section(data, "interaction", problems, [*_INTERACTION_FIELDS, "capture_deformed"])
    defaults = InteractionParameters(thickness_mm=tissue.size_mm[2])
    values: dict[str, Any] = {}
    invalid = set()
    for key, (what, lo, hi) in _INTERACTION_FIELDS.items():
        v = sec.number(key, what, ge=lo, le=hi, default=getattr(defaults, key))
        if v != v:
            invalid.add(key)
        values[key] = v if v == v else getattr(defaults, key)
    capture = sec.data.get("capture_deformed", True)
    if not isinstance(capture, bool):
        sec.problem("interaction.capture_deformed", capture, "must be true or false")
        capture = True
    sec.finish()
    out = InteractionParameters(**values, capture_deformed=capture)
    frictions = {"friction_static_n_per_mm", "friction_kinetic_n_per_mm"}
    # a friction already refused is not compared again (its stand-in is the class default)
    if not invalid & frictions and out.friction_kinetic_n_per_mm > out.friction_static_n_per_mm > 0:
        problems.append(
            f"interaction.friction_kinetic_n_per_mm = {out.friction_kinetic_n_per_mm:g} is "
            f"not allowed: must be <= friction_static_n_per_mm = "
            f"{out.friction_static_n_per_mm:g} (kinetic friction does not exceed static)"
        )
    return out


def _read_regions(raw: Any, problems: list[str], top: _Section) -> tuple[Region, ...]:
    if not isinstance(raw, list):
        top.problem("regions", raw, "must be an array of tables [[regions]]")
        return ()
    out = []
    for i, item in enumerate(raw):
        path = f"regions[{i}]"
        sec = _Section(
            item,
            path,
            problems,
            ["name", "shape", "youngs_modulus_kpa", "centre_mm", "radius_mm", "min_mm", "max_mm"],
        )
        name = sec.string("name", "the region's name", default=f"region{i + 1}")
        shape = sec.string("shape", "the region's outline", choices=("circle", "box"))
        e = sec.number("youngs_modulus_kpa", "kPa", gt=0.0)
        if shape == "circle":
            c = sec.vector("centre_mm", "x, y in mm", length=2)
            r = sec.number("radius_mm", "mm", gt=0.0)
            region = Region(name, shape, e, centre_mm=(float(c[0]), float(c[1])), radius_mm=r)
            for key in ("min_mm", "max_mm"):
                if key in sec.data:
                    sec.problem(f"{path}.{key}", sec.data[key], "is for a box, not a circle")
        else:
            lo = sec.vector("min_mm", "x, y of the lower corner in mm", length=2)
            hi = sec.vector("max_mm", "x, y of the upper corner in mm", length=2)
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.any(hi <= lo):
                sec.problem(f"{path}.max_mm", hi.tolist(), f"must exceed min_mm {lo.tolist()}")
            region = Region(
                name,
                shape,
                e,
                min_mm=(float(lo[0]), float(lo[1])),
                max_mm=(float(hi[0]), float(hi[1])),
            )
            for key in ("centre_mm", "radius_mm"):
                if key in sec.data:
                    sec.problem(f"{path}.{key}", sec.data[key], "is for a circle, not a box")
        sec.finish()
        out.append(region)
    return tuple(out)


def _read_mesh_settings(data: Any, problems: list[str]) -> MeshSettings:
    sec = _Section(
        data,
        "mesh",
        problems,
        [
            "element_size_mm",
            "corridor_half_width_mm",
            "corridor_element_size_mm",
            "order",
            "fixed_edges",
            "file",
        ],
    )
    d = MeshSettings()
    size = sec.number("element_size_mm", "mm", ge=0.05, le=100.0, default=d.element_size_mm)
    half = sec.number(
        "corridor_half_width_mm", "mm, 0 for none", ge=0.0, le=1e3, default=d.corridor_half_width_mm
    )
    fine = sec.number(
        "corridor_element_size_mm", "mm", ge=0.05, le=100.0, default=d.corridor_element_size_mm
    )
    order = sec.number(
        "order",
        "1 or 2 (P2 avoids locking near nu = 0.5)",
        ge=1,
        le=2,
        integer=True,
        default=d.order,
    )
    edges = sec.data.get("fixed_edges", list(d.fixed_edges))
    allowed_edges = ("x_min", "x_max", "y_min", "y_max")
    if not isinstance(edges, list) or any(e not in allowed_edges for e in edges) or not edges:
        sec.problem(
            "mesh.fixed_edges", edges, f"must be a non-empty list of {', '.join(allowed_edges)}"
        )
        edges = list(d.fixed_edges)
    file = sec.string("file", "a mesh file path, relative to the scenario", default="")
    sec.finish()
    return MeshSettings(
        element_size_mm=_nan_to(size, d.element_size_mm),
        corridor_half_width_mm=_nan_to(half, d.corridor_half_width_mm),
        corridor_element_size_mm=_nan_to(fine, d.corridor_element_size_mm),
        order=int(_nan_to(order, d.order)),
        fixed_edges=tuple(dict.fromkeys(edges)),
        file=file,
    )


def _nan_to(value: float, fallback: float) -> float:
    return fallback if value != value else value


def _cross_check(s: Scenario) -> list[str]:
    """Checks that involve several sections; run only when each section is valid alone."""
    out: list[str] = []
    size = np.asarray(s.tissue.size_mm)
    start = np.asarray(s.entry.start_mm)
    direction = np.asarray(s.entry.direction)
    tol_surface = 1e-6 * float(size.max())
    on_face = np.any(
        np.isclose(start, 0.0, atol=tol_surface) | np.isclose(start, size, atol=tol_surface)
    )
    entry_ok = False
    if not s.tissue.contains(start, tol_surface) or not on_face:
        out.append(
            f"entry.start_mm = {list(s.entry.start_mm)} is not on the tissue surface "
            f"(the block 0..{size.tolist()} mm): the needle enters through a face"
        )
    else:
        # inward normals of the faces the entry lies on; the direction must enter through one
        inward = [
            sign * np.eye(3)[axis]
            for axis in range(3)
            for sign, on in (
                (1.0, np.isclose(start[axis], 0.0, atol=tol_surface)),
                (-1.0, np.isclose(start[axis], size[axis], atol=tol_surface)),
            )
            if on
        ]
        if max(float(direction @ n) for n in inward) < 1e-3:
            out.append(
                f"entry.direction = {[round(v, 6) for v in s.entry.direction]} does not point "
                "into the tissue from the entry face: it needs a component along the face's "
                "inward normal"
            )
        else:
            entry_ok = True
    ahead = float((np.asarray(s.target.position_mm) - start) @ direction)
    if entry_ok and ahead <= s.tolerance_mm:
        out.append(
            f"target.position_mm = {list(s.target.position_mm)} is {ahead:.3g} mm ahead of the "
            f"entry along entry.direction: the target must lie inside the tissue, more than "
            f"its tolerance ({s.tolerance_mm:g} mm) ahead of the entry"
        )
    labelled = [("target.position_mm", s.target)] + [
        (f"obstacles[{i}].position_mm ({o.name})", o) for i, o in enumerate(s.obstacles)
    ]
    for label, m in labelled:
        p = np.asarray(m.position_mm)
        if not s.tissue.contains(p):
            axis = int(np.argmax(np.maximum(-p, p - size)))
            out.append(
                f"{label} = {list(m.position_mm)} is outside the tissue: "
                f"{'xyz'[axis]} = {p[axis]:g} mm is not within 0..{size[axis]:g} mm"
            )
    for o in s.obstacles:
        d = float(np.linalg.norm(np.asarray(o.position_mm) - start))
        if d <= s.needle.radius_mm + o.radius_mm:
            out.append(
                f"obstacle {o.name!r} at {list(o.position_mm)} lies on the entry point "
                f"(distance {d:.3g} mm <= needle radius + obstacle radius): "
                "move the entry or the obstacle"
            )
        dt = float(np.linalg.norm(np.asarray(o.position_mm) - np.asarray(s.target.position_mm)))
        if dt <= o.radius_mm + s.needle.radius_mm:
            out.append(
                f"target {s.target.name!r} lies inside obstacle {o.name!r} "
                f"(distance {dt:.3g} mm): it can never be reached without a collision"
            )
    total = sum(s.insertion.segment_lengths_mm)
    if total > s.needle.length_mm:
        out.append(
            f"insertion.segment_lengths_mm adds up to {total:g} mm, more than "
            f"needle.length_mm = {s.needle.length_mm:g} mm"
        )
    if s.planner.max_segments < len(s.insertion.segment_lengths_mm):
        n = len(s.insertion.segment_lengths_mm)
        out.append(
            f"planner.max_segments = {s.planner.max_segments} is fewer than the "
            f"{n} segments of insertion.segment_lengths_mm"
        )
    # the tissue model: the entry face must be free, and the constraint points along the
    # needle no denser than the mesh's nodes there (else the contact problem degenerates)
    for edge in s.mesh.fixed_edges:
        axis, value = (
            (0 if edge[0] == "x" else 1),
            (0.0 if edge.endswith("min") else size[0 if edge[0] == "x" else 1]),
        )
        if not s.mesh.file and abs(start[axis] - value) <= tol_surface:
            out.append(
                f"mesh.fixed_edges holds {edge!r}, the edge the needle enters through "
                f"(entry.start_mm = {list(s.entry.start_mm)}): the entry face must be free"
            )
    if not s.mesh.file:
        ms = s.mesh
        # the structured block's element count, bounded before a mesh is built
        fine = ms.corridor_element_size_mm if ms.corridor_half_width_mm > 0 else ms.element_size_mm
        width = min(2.0 * ms.corridor_half_width_mm, float(size[0]))
        columns = width / fine + max(float(size[0]) - width, 0.0) / ms.element_size_mm
        elements = 2.0 * columns * float(size[1]) / min(fine, ms.element_size_mm)
        if elements > MAX_ELEMENTS:
            out.append(
                f"the tissue mesh would have about {elements:.3g} elements (tissue.size_mm "
                f"{size[:2].tolist()} mm, mesh.element_size_mm {ms.element_size_mm:g}, "
                f"corridor {ms.corridor_element_size_mm:g} mm), more than {MAX_ELEMENTS:g}: "
                "coarsen the mesh or shrink the tissue"
            )
        corr = ms.corridor_element_size_mm if ms.corridor_half_width_mm > 0 else ms.element_size_mm
        along = (
            max(corr, min(ms.element_size_mm, 2.0 * corr))
            if ms.corridor_half_width_mm > 0
            else ms.element_size_mm
        )
        nodes = along / ms.order
        if s.interaction.constraint_spacing_mm < 0.5 * nodes - 1e-12:
            out.append(
                f"interaction.constraint_spacing_mm = {s.interaction.constraint_spacing_mm:g} is "
                f"not allowed with this mesh: it must be >= {0.5 * nodes:g} mm, half the "
                f"{nodes:g} mm between the mesh's nodes along the needle (P{ms.order} elements "
                f"of {along:g} mm); refine the corridor or space the points wider"
            )
    if s.needle.curvature_per_mm == 0.0:
        rel = np.asarray(s.target.position_mm) - start
        lateral = float(np.linalg.norm(rel - (rel @ direction) * direction))
        if lateral > s.tolerance_mm:
            out.append(
                f"needle.curvature_per_mm = 0 (a straight needle) cannot reach target "
                f"{s.target.name!r}, {lateral:.3g} mm off the insertion line "
                f"(tolerance {s.tolerance_mm:g} mm): a curved needle (> 0) is required"
            )
    return out


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with needlesteer.

    >>> 'paper-phantom' in builtin_scenarios()
    True
    """
    folder = resources.files("needlesteer") / "data" / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path, and validate it.

    Raises
    ------
    ScenarioError
        Unknown name, unreadable file, malformed TOML, or any invalid field.

    Examples
    --------
    >>> s = load_scenario("paper-phantom")
    >>> s.target.name, len(s.obstacles)
    ('G', 5)
    """
    text_name = str(name_or_path)
    path = Path(text_name)
    if text_name in builtin_scenarios() and not path.exists():
        resource = resources.files("needlesteer") / "data" / "scenarios" / f"{text_name}.toml"
        text = resource.read_text(encoding="utf-8")
        source = text_name
    else:
        if not path.exists():
            known = ", ".join(builtin_scenarios())
            raise ScenarioError(
                [
                    f"scenario {text_name!r} is neither a built-in name ({known}) "
                    "nor an existing file"
                ]
            )
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError([f"{text_name}: cannot read the file ({exc})"]) from None
        source = path.name
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{source}: malformed TOML: {exc}"]) from None
    if "name" not in data:
        data["name"] = path.stem if source == path.name else source
    scenario = scenario_from_dict(data, source)
    if scenario.mesh.file:
        mesh_path = Path(scenario.mesh.file)
        if not mesh_path.is_absolute() and source == path.name:
            mesh_path = path.parent / mesh_path
        if not mesh_path.is_file():
            raise ScenarioError(
                [
                    f"{source}: mesh.file = {scenario.mesh.file!r} is not an "
                    "existing file (a path relative to the scenario file)"
                ]
            )
        scenario = replace(scenario, mesh=replace(scenario.mesh, file=str(mesh_path)))
    return scenario


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The TOML table of a scenario (the inverse of :func:`scenario_from_dict`)."""

    def marker(m: Marker) -> dict[str, Any]:
        return {"name": m.name, "position_mm": list(m.position_mm), "radius_mm": m.radius_mm}

    target = {
        "name": s.target.name,
        "position_mm": list(s.target.position_mm),
        "tolerance_mm": s.tolerance_mm,
    }
    return {
        "format_version": FORMAT_VERSION,
        "name": s.name,
        "description": s.description,
        "tissue": {
            "size_mm": list(s.tissue.size_mm),
            "youngs_modulus_kpa": s.tissue.youngs_modulus_kpa,
            "poisson_ratio": s.tissue.poisson_ratio,
            "plane": s.tissue.plane,
        },
        "needle": {
            "diameter_mm": s.needle.diameter_mm,
            "length_mm": s.needle.length_mm,
            "bevel_angle_deg": s.needle.bevel_angle_deg,
            "curvature_per_mm": s.needle.curvature_per_mm,
        },
        "entry": {
            "start_mm": list(s.entry.start_mm),
            "direction": list(s.entry.direction),
            "bevel_zero_direction": list(s.entry.bevel_zero_direction),
        },
        "insertion": {
            "speed_mm_s": s.insertion.speed_mm_s,
            "pause_after_rotation_s": s.insertion.pause_after_rotation_s,
            "segment_lengths_mm": list(s.insertion.segment_lengths_mm),
            "camera_rate_hz": s.insertion.camera_rate_hz,
            "hold_at_end_s": s.insertion.hold_at_end_s,
        },
        "target": target,
        "obstacles": [marker(o) for o in s.obstacles],
        "cost": {
            "kappa_g": s.cost.kappa_g,
            "kappa_o": s.cost.kappa_o,
            "d0_mm": s.cost.d0_mm,
            "sample_spacing_mm": s.cost.sample_spacing_mm,
        },
        "planner": {
            "candidates": s.planner.candidates,
            "max_segments": s.planner.max_segments,
            "aim": s.planner.aim,
        },
        "interaction": {
            **{k: getattr(s.interaction, k) for k in _INTERACTION_FIELDS},
            "capture_deformed": s.interaction.capture_deformed,
        },
        "regions": [
            {
                "name": r.name,
                "shape": r.shape,
                "youngs_modulus_kpa": r.youngs_modulus_kpa,
                **(
                    {"centre_mm": list(r.centre_mm), "radius_mm": r.radius_mm}
                    if r.shape == "circle"
                    else {"min_mm": list(r.min_mm), "max_mm": list(r.max_mm)}
                ),
            }
            for r in s.regions
        ],
        "mesh": {
            "element_size_mm": s.mesh.element_size_mm,
            "corridor_half_width_mm": s.mesh.corridor_half_width_mm,
            "corridor_element_size_mm": s.mesh.corridor_element_size_mm,
            "order": s.mesh.order,
            "fixed_edges": list(s.mesh.fixed_edges),
            "file": s.mesh.file,
        },
    }


def scenario_digest(s: Scenario) -> str:
    """SHA-256 of everything a scenario says (its table, and its mesh file's bytes if any).

    Two scenarios with the same digest plan and execute the same: a plan file records it
    to tell the scenario it was planned in from any other.

    Raises
    ------
    ScenarioError
        The scenario's mesh file cannot be read.

    >>> a = load_scenario("paper-phantom")
    >>> scenario_digest(a) == scenario_digest(load_scenario("paper-phantom"))
    True
    >>> scenario_digest(a) == scenario_digest(replace(a, tolerance_mm=0.4))
    False
    """
    h = hashlib.sha256()
    h.update(json.dumps(scenario_to_dict(s), sort_keys=True, separators=(",", ":")).encode())
    if s.mesh.file:
        try:
            h.update(Path(s.mesh.file).read_bytes())
        except OSError as exc:
            raise ScenarioError(
                [f"mesh.file = {s.mesh.file!r} cannot be read ({exc.strerror})"]
            ) from None
    return h.hexdigest()


# what does not change where and how a plan executes: its name, its words, the planner's
# settings and the cost it was chosen by
_EXECUTION_IGNORES = ("format_version", "name", "description", "planner", "cost")


def scenario_differences(planned: Scenario, other: Scenario) -> list[str]:
    """The fields in which ``other`` is another world than ``planned``, one line each.

    Only what changes an execution counts: the tissue, needle, entry, insertion, target,
    obstacles, interaction, regions and mesh (not the name, the description, the planner
    settings or the cost parameters).

    >>> a = load_scenario("paper-phantom")
    >>> b = replace(a, name="copy", target=replace(a.target, position_mm=(52.5, 80.0, 5.0)))
    >>> scenario_differences(a, b)
    ['target.position_mm: [52.5, 80.0, 5.0] instead of [52.66, 97.64, 5.08]']
    """

    def flat(value: Any, key: str, out: dict[str, Any]) -> dict[str, Any]:
        if isinstance(value, dict):
            for k, v in value.items():
                flat(v, f"{key}.{k}" if key else k, out)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            if key != "obstacles" and key != "regions":
                out[key] = value
            else:
                out[f"{key} (count)"] = len(value)
                for i, v in enumerate(value):
                    flat(v, f"{key}[{i}]", out)
        else:
            out[key] = value
        return out

    def table(s: Scenario) -> dict[str, Any]:
        d = {k: v for k, v in scenario_to_dict(s).items() if k not in _EXECUTION_IGNORES}
        return flat(d, "", {})

    a, b = table(planned), table(other)
    lines = []
    for key in [*a, *(k for k in b if k not in a)]:
        if a.get(key) != b.get(key):
            lines.append(f"{key}: {b.get(key, '(none)')} instead of {a.get(key, '(none)')}")
    if planned.mesh.file and other.mesh.file and not lines:
        if scenario_digest(planned) != scenario_digest(other):
            lines.append(f"mesh.file: {other.mesh.file} holds another mesh")
    return lines


def save_scenario(s: Scenario, path: str | Path) -> None:
    """Write a scenario as TOML that :func:`load_scenario` reads back to an equal Scenario."""
    from needlesteer.output import write_text_atomic

    write_text_atomic(Path(path), tomli_w.dumps(scenario_to_dict(s)))
