"""The scenario store: built-in scenarios, TOML files, the table form and its digest.

:func:`load_scenario` takes a built-in name (``needlesteer/data/scenarios/*.toml``, listed
by :func:`builtin_scenarios`) or a path, parses the TOML and validates it
(:func:`needlesteer.scenario.read.scenario_from_dict`); :func:`save_scenario` writes what
:func:`scenario_to_dict` gives, which reads back to an equal Scenario.
:func:`scenario_digest` is the SHA-256 of that table (and of the mesh file's bytes), and
:func:`scenario_differences` lists, field by field, where one scenario is another world
than another. Each is one pass over the table, O(K + R) for K obstacles and R regions
(plus the mesh file's size for the digest).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w

from needlesteer.anatomy.images import AnatomyError
from needlesteer.output import write_text_atomic
from needlesteer.scenario.markups import with_markups
from needlesteer.scenario.read import scenario_from_dict
from needlesteer.scenario.read_tissue import INTERACTION_FIELDS
from needlesteer.scenario.structures import check_anatomy, resolve_files, structure_table
from needlesteer.scenario.target_region import with_label_target
from needlesteer.scenario.uncertainty_table import uncertainty_table
from needlesteer.scenario.values import FORMAT_VERSION, Marker, Scenario, ScenarioError
from needlesteer.tissue.params import Region

__all__ = [
    "builtin_scenarios",
    "load_scenario",
    "save_scenario",
    "scenario_differences",
    "scenario_digest",
    "scenario_to_dict",
]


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
    folder = Path.cwd()
    if text_name in builtin_scenarios() and not path.exists():
        resource = resources.files("needlesteer") / "data" / "scenarios" / f"{text_name}.toml"
        text = resource.read_text(encoding="utf-8")
        source = text_name
        folder = Path(str(resource)).parent  # its files (anatomy) are beside it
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
        folder = path.parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{source}: malformed TOML: {exc}"]) from None
    if "name" not in data:
        data["name"] = path.stem if source == path.name else source
    # markers given by the labels of a 3D Slicer markups file: their positions, from it
    data = with_markups(data, folder, source)
    # a target given as a label of an image: its centroid, from it
    data = with_label_target(data, folder, source)
    scenario = scenario_from_dict(data, source)
    if scenario.structures:
        scenario = _with_anatomy(resolve_files(scenario, folder, source), source)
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


def _with_anatomy(scenario: Scenario, source: str) -> Scenario:
    """The scenario, its structures built and checked (their files' errors as its own)."""
    try:
        problems = check_anatomy(scenario)
    except AnatomyError as exc:
        problems = exc.problems
    if problems:
        raise ScenarioError([f"{source}: {p}" for p in problems])
    return scenario


def _needle_table(s: Scenario) -> dict[str, Any]:
    """The ``[needle]`` table; a world's needle errors only where they are not 0."""
    n = s.needle
    errors = {k: getattr(n, k) for k in ("bevel_offset_deg", "torsion_lag") if getattr(n, k)}
    return {
        "diameter_mm": n.diameter_mm,
        "length_mm": n.length_mm,
        "bevel_angle_deg": n.bevel_angle_deg,
        "curvature_per_mm": n.curvature_per_mm,
        **errors,
    }


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The TOML table of a scenario (the inverse of :func:`scenario_from_dict`)."""

    target: dict[str, Any] = {
        "name": s.target.name,
        "position_mm": list(s.target.position_mm),
        "tolerance_mm": s.tolerance_mm,
    }
    if s.target_alternatives:  # written only then, so that older files keep their digests
        target["alternatives_mm"] = [list(p) for p, _ in s.target_alternatives]
        target["alternative_tolerances_mm"] = [t for _, t in s.target_alternatives]
    return {
        "format_version": FORMAT_VERSION,
        "name": s.name,
        "description": s.description,
        # written only when it is not the default, so that older files keep their digests
        **({"frame": s.frame} if s.frame != "RAS" else {}),
        "tissue": {
            "size_mm": list(s.tissue.size_mm),
            "youngs_modulus_kpa": s.tissue.youngs_modulus_kpa,
            "poisson_ratio": s.tissue.poisson_ratio,
            "plane": s.tissue.plane,
        },
        "needle": _needle_table(s),
        "entry": _entry_table(s),
        "insertion": {
            "speed_mm_s": s.insertion.speed_mm_s,
            "pause_after_rotation_s": s.insertion.pause_after_rotation_s,
            "segment_lengths_mm": list(s.insertion.segment_lengths_mm),
            "camera_rate_hz": s.insertion.camera_rate_hz,
            "hold_at_end_s": s.insertion.hold_at_end_s,
        },
        "target": target,
        "obstacles": [_marker_table(o) for o in s.obstacles],
        # written only when there are some, so that older files keep their digests
        **({"structures": [structure_table(t) for t in s.structures]} if s.structures else {}),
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
            **{k: getattr(s.interaction, k) for k in INTERACTION_FIELDS},
            "capture_deformed": s.interaction.capture_deformed,
            # written only when not the paper's point loads, so that older scenarios keep
            # their tables and digests
            **({"loads": s.interaction.loads} if s.interaction.loads != "point" else {}),
        },
        "regions": [_region_table(r) for r in s.regions],
        "mesh": {
            "element_size_mm": s.mesh.element_size_mm,
            "corridor_half_width_mm": s.mesh.corridor_half_width_mm,
            "corridor_element_size_mm": s.mesh.corridor_element_size_mm,
            "order": s.mesh.order,
            "fixed_edges": list(s.mesh.fixed_edges),
            "file": s.mesh.file,
            # the 3D fields only for a 3D scenario: a 2D scenario's table (and its digest,
            # which plan files carry) is the one it had before the 3D model existed
            **(
                {"dimension": s.mesh.dimension, "mesher": s.mesh.mesher}
                if s.mesh.dimension == 3
                else {}
            ),
            **({"roller_faces": list(s.mesh.roller_faces)} if s.mesh.roller_faces else {}),
            **({"sparse_solver": s.mesh.sparse_solver} if s.mesh.sparse_solver != "auto" else {}),
        },
        # written only when there is one, so that older files keep their digests
        **({"uncertainty": uncertainty_table(s.uncertainty)} if s.uncertainty else {}),
    }


def _entry_table(s: Scenario) -> dict[str, Any]:
    table: dict[str, Any] = {
        "start_mm": list(s.entry.start_mm),
        "direction": list(s.entry.direction),
        "bevel_zero_direction": list(s.entry.bevel_zero_direction),
    }
    if s.entry.region_mm is not None:  # written only then, so older files keep their digests
        table["region_mm"] = [list(r) for r in s.entry.region_mm]
        table["region_spacing_mm"] = s.entry.region_spacing_mm
    return table


def _marker_table(m: Marker) -> dict[str, Any]:
    table = {"name": m.name, "position_mm": list(m.position_mm), "radius_mm": m.radius_mm}
    return table if m.margin_mm is None else {**table, "margin_mm": m.margin_mm}


def _region_table(r: Region) -> dict[str, Any]:
    return {
        "name": r.name,
        "shape": r.shape,
        "youngs_modulus_kpa": r.youngs_modulus_kpa,
        **(
            {"centre_mm": list(r.centre_mm), "radius_mm": r.radius_mm}
            if r.shape == "circle"
            else {"min_mm": list(r.min_mm), "max_mm": list(r.max_mm)}
        ),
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
    files = [("mesh.file", s.mesh.file)] + [
        (f"structures[{i}].file", t.file) for i, t in enumerate(s.structures) if t.file
    ]
    for field, file in files:
        if not file:
            continue
        try:
            h.update(Path(file).read_bytes())
        except OSError as exc:
            raise ScenarioError([f"{field} = {file!r} cannot be read ({exc.strerror})"]) from None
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
            if key not in ("obstacles", "regions", "structures"):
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
    has_files = planned.mesh.file or any(t.file for t in planned.structures)
    if has_files and not lines and scenario_digest(planned) != scenario_digest(other):
        lines.append("a file the scenario names (its mesh or a structure's) holds other data")
    return lines


def save_scenario(s: Scenario, path: str | Path) -> None:
    """Write a scenario as TOML that :func:`load_scenario` reads back to an equal Scenario."""
    write_text_atomic(Path(path), tomli_w.dumps(scenario_to_dict(s)))
