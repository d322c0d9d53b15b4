"""MkDocs hook: the file-format tables, generated from the code so they cannot drift.

A page holds a marker, an HTML comment such as ``<!-- generated: scenario-keys -->``, and
the hook replaces it with a table made from what the code writes:

- ``scenario-keys``: every key :func:`needlesteer.scenario.scenario_to_dict` writes for the
  built-in ``paper-phantom`` (with one circle and one box region added, so that the
  ``[[regions]]`` keys are written too), its type and the built-in value;
- ``plan-keys``: every top-level key of the ``plan.json`` that ``needlesteer plan --planner
  static`` writes, its JSON type and, for the tables of named columns, their names;
- ``public-api``: every name of ``import needlesteer as ns`` (``needlesteer._API``, the
  lazy-import table) with the object it stands for.

The meaning of each key is written here, in :data:`SCENARIO_KEYS` and :data:`PLAN_KEYS`. The
build fails (a :class:`~mkdocs.exceptions.PluginError`) when the code writes a key that has
no meaning here, when a meaning names a key the code no longer writes, or when a page has
lost its marker. ``tests/test_docs.py`` checks the same without building the site.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

try:
    from mkdocs.exceptions import PluginError
except ImportError:  # pragma: no cover - the tests import this file without mkdocs' help
    PluginError = RuntimeError  # type: ignore[misc,assignment]

ROOT = Path(__file__).resolve().parents[2]
if importlib.util.find_spec("needlesteer") is None:  # a source tree, not installed
    sys.path.insert(0, str(ROOT / "src"))

MARKER = "<!-- generated: {} -->"

# key -> (meaning, allowed). Dotted keys are tables (``tissue.size_mm`` is ``size_mm`` in
# ``[tissue]``); ``obstacles[].name`` is ``name`` in each ``[[obstacles]]``.
SCENARIO_KEYS: dict[str, tuple[str, str]] = {
    "format_version": ("scenario format", "1"),
    "name": ("label", "a string; defaults to the file name"),
    "description": ("label", "a string"),
    "frame": (
        "the anatomical frame of the coordinates: `RAS` (3D Slicer) or `LPS` (DICOM, ITK); "
        "the files for Slicer say it",
        "default `RAS`, written when `LPS`",
    ),
    "tissue.size_mm": ("block `[0, x] x [0, y] x [0, z]`, world frame", "3 numbers > 0"),
    "tissue.youngs_modulus_kpa": ("Young's modulus, kPa", "> 0"),
    "tissue.poisson_ratio": ("Poisson ratio", "0 <= nu < 0.5"),
    "tissue.plane": ("2D model: plane `strain` or plane `stress`", "default `strain`"),
    "needle.diameter_mm": ("needle diameter", "> 0"),
    "needle.length_mm": ("needle length", "> 0"),
    "needle.bevel_angle_deg": ("bevel angle", "0 < a < 90, default 30"),
    "needle.curvature_per_mm": (
        "curvature kappa = 1 / bending radius",
        ">= 0; 0 only if the target is on the straight line",
    ),
    "needle.bevel_offset_deg": (
        "a world's needle: its tip's bevel off the base's, degrees (the planner commands as if 0)",
        "-180..180, default 0, written when not 0",
    ),
    "needle.torsion_lag": (
        "a world's needle: the share of each base turn its tip misses",
        "0 <= lag < 1, default 0, written when not 0",
    ),
    "entry.start_mm": ("entry point", "on a face of the block"),
    "entry.direction": (
        "insertion direction (body z)",
        "nonzero, entering through the entry face",
    ),
    "entry.bevel_zero_direction": (
        "where the tip curves at bevel 0 (body y)",
        "nonzero, perpendicular to `direction`",
    ),
    "insertion.speed_mm_s": ("base speed", "0.01..100"),
    "insertion.pause_after_rotation_s": ("rest after each rotation", "0..3600, default 0"),
    "insertion.segment_lengths_mm": (
        "nominal segment lengths, n_0 = their count",
        "> 0, non-increasing, at most 50, sum <= needle length",
    ),
    "insertion.camera_rate_hz": (
        "timeline sampling during motion",
        "0 < r <= 240, default 12",
    ),
    "insertion.hold_at_end_s": (
        "rest after the last segment (tissue model)",
        "0..3600, default 10",
    ),
    "target.name": ("the goal's name", "non-empty"),
    "target.position_mm": ("the goal", "inside the block, outside every obstacle"),
    "target.tolerance_mm": ("end constraint", "0 < t <= 50, default 0.5"),
    "target.alternatives_mm": (
        'points of a target region to try (`choose = "safest"`: the planner takes the one '
        "reached with the widest clearance)",
        "a list of [x, y, z]; written when given",
    ),
    "target.alternative_tolerances_mm": (
        "each alternative's tolerance (its depth in the region)",
        "one per point, 0 < t <= 50",
    ),
    "obstacles[].name": ("a structure to avoid", "non-empty, unique"),
    "obstacles[].position_mm": ("its centre", "inside the block, not on the entry point"),
    "obstacles[].radius_mm": ("its radius: 0 for a point, else a sphere", ">= 0"),
    "obstacles[].margin_mm": (
        "this obstacle's safety distance d0 beyond its surface (eq. 12)",
        "> 0; default `cost.d0_mm`, written when given",
    ),
    "entry.region_mm": (
        "an entry region: offsets from `start_mm` along the entry face's two axes (x and z "
        "for a face y = const), searched for the best entry point (eq. 14)",
        "[[min, max], [min, max]], min <= 0 <= max, on the face; written when given",
    ),
    "entry.region_spacing_mm": ("the entry region's grid", "0.1 < h <= 50, default 4"),
    "structures[].name": ("a structure of real shape to avoid", "non-empty, unique among all"),
    "structures[].kind": (
        "`tube` (a vessel), `surface` (a closed triangle surface) or `label` (a label map's label)",
        "one of the three",
    ),
    "structures[].margin_mm": (
        "its safety distance d0 beyond its surface (eq. 12)",
        "> 0; default `cost.d0_mm`, written when given",
    ),
    "structures[].points_mm": (
        "a tube's centre line, world frame (or `curve`: a markups curve's name)",
        "2 or more [x, y, z]",
    ),
    "structures[].radii_mm": (
        "a tube's radius at each centre line point (or `radius_mm` for all; a markups "
        "curve's `Radius` measurement)",
        "one per point, 0 < r <= 100",
    ),
    "structures[].file": (
        "a surface (STL, OBJ, PLY, OFF, VTK, VTP, VTU) or label map (NRRD, NIfTI), relative "
        "to the scenario file",
        "an existing file; absolute once read",
    ),
    "structures[].frame": (
        "the file's frame where the scenario says it (checked against the file's header)",
        "`RAS` or `LPS`; written when given",
    ),
    "structures[].label": ("the label map's label", "an integer the image holds"),
    "structures[].spacing_mm": ("a surface's distance field grid", "0.01 < h <= 10, default 0.5"),
    "cost.kappa_g": ("attractive factor of the general insertion error", ">= 0, default 1"),
    "cost.kappa_o": ("repulsive factor", ">= 0, default 10"),
    "cost.d0_mm": ("safety distance", "> 0, default 2"),
    "cost.sample_spacing_mm": ("depth spacing of the cost samples", "0.01..5, default 0.5"),
    "planner.candidates": (
        "M, initial angles over the full turn (both ends included: M - 1 distinct)",
        "2..3600, default 21",
    ),
    "planner.max_segments": ("cap on the segment count", "n_0..50, default 50"),
    "planner.aim": (
        "`exact`: every tip on the predicted target (the paper's); `cost`: the chosen plan "
        "may end off it, within half the tolerance (or the exact aim's own miss if larger), "
        "where that lowers eq. 17 (see [How the planner works](../explanation/planner.md))",
        "`exact` or `cost`, default `exact`",
    ),
    "interaction.friction_static_n_per_mm": (
        "friction per mm of inserted shaft at the stick limit, N/mm",
        "0..1",
    ),
    "interaction.friction_kinetic_n_per_mm": (
        "friction per mm of inserted shaft while slipping, N/mm",
        "0..1, <= the static limit",
    ),
    "interaction.cutting_force_n": ("the push of the tip on the tissue ahead, N", "0..20"),
    "interaction.puncture_force_n": (
        "the indented surface's reaction at which the tip cuts in, N",
        "0..20",
    ),
    "interaction.axial_loss": (
        "fraction of base travel that does not reach the tip after the puncture",
        "0..0.5",
    ),
    "interaction.relaxation_time_s": ("time constant of the relaxation in a pause", "0.001..1e4"),
    "interaction.relaxation_fraction": (
        "fraction of the interface forces that relaxes in a long pause",
        "0..1",
    ),
    "interaction.constraint_spacing_mm": ("arc length between constraint points", "0.1..10"),
    "interaction.thickness_mm": ("phantom thickness the 2D model stands for", "0.1..1000"),
    "interaction.capture_deformed": (
        "a new constraint point is the material point under the tip in the deformed tissue "
        "(`true`), or at rest",
        "`true` or `false`",
    ),
    "interaction.loads": (
        "where the needle's loads act: on single material points (`point`, the paper's "
        "model, whose values hold for one mesh), or spread over the needle's size with the "
        "near field the mesh cannot resolve added in closed form (`distributed`, converged "
        "under refinement; see the tissue model's explanation)",
        "`point` or `distributed`, default `point` in 2D and `distributed` in 3D (written "
        "when `distributed`)",
    ),
    "regions[].name": ("a part of the tissue with another modulus", "defaults to `regionN`"),
    "regions[].shape": ("its outline, in the insertion plane", "`circle` or `box`"),
    "regions[].youngs_modulus_kpa": ("its Young's modulus (elements by centroid)", "> 0"),
    "regions[].centre_mm": ("a circle's centre, x and y", "2 numbers"),
    "regions[].radius_mm": ("a circle's radius", "> 0"),
    "regions[].min_mm": ("a box's lower corner, x and y", "2 numbers"),
    "regions[].max_mm": ("a box's upper corner, x and y", "2 numbers, above `min_mm`"),
    "mesh.element_size_mm": ("element size of the structured block", "0.05..100, default 2"),
    "mesh.corridor_half_width_mm": (
        "half width of the refined corridor along the straight insertion",
        "0..1000 (0 for none), default 6",
    ),
    "mesh.corridor_element_size_mm": ("element size in the corridor", "0.05..100, default 1"),
    "mesh.order": ("element order (P2 avoids locking near nu = 0.5)", "1 or 2, default 2"),
    "mesh.fixed_edges": (
        "the block's supported edges (2D) or faces (3D)",
        "a non-empty list of `x_min`, `x_max`, `y_min`, `y_max` (and `z_min`, `z_max` in 3D)",
    ),
    "mesh.roller_faces": (
        "edges or faces held only normal to themselves, so that they slide (a phantom on a "
        "slippery floor; `z_min` and `z_max` make a 3D slab plane strain)",
        "a list of the block's edges or faces, default none (written when there are some)",
    ),
    "mesh.dimension": (
        "the tissue model: 2, the plane model of the XOY plane (the paper's), or 3, the solid "
        "block meshed with P1/P2 tetrahedra, the needle as its 3D curve; the interaction's "
        "forces are totals in both (`thickness_mm` is the 2D model's only)",
        "2 or 3, default 2 (written for 3D only)",
    ),
    "mesh.mesher": (
        "how the 3D block is meshed: `gmsh`, a tube of corridor-size elements of radius "
        "`corridor_half_width_mm` around the insertion line, growing away from it; "
        "`structured`, a graded tensor grid of tetrahedra, symmetric about the needle's planes",
        "`gmsh` or `structured`, default `gmsh` (3D only)",
    ),
    "mesh.sparse_solver": (
        "the stiffness's sparse factorisation: `auto`, MKL PARDISO (a supernodal Cholesky, 28 "
        "times CHOLMOD's speed on a 147k-dof 3D stiffness) in 3D where it is installed, else "
        "CHOLMOD; `cholmod` (cholespy, everywhere); `pardiso` (pypardiso, installed with "
        "needlesteer on Linux and Windows on x86-64). The columns agree to about 1e-13",
        "`auto`, `cholmod` or `pardiso`, default `auto` (written when not `auto`)",
    ),
    "mesh.file": (
        "a mesh file (gmsh, VTK, ... through meshio) instead of the block, relative to the "
        "scenario",
        'a path, `""` for none',
    ),
}

# the regions added to the built-in scenario so that scenario_to_dict writes their keys
DOC_REGIONS: list[dict[str, Any]] = [
    {"name": "inclusion", "shape": "circle", "youngs_modulus_kpa": 60.0,
     "centre_mm": [30.0, 60.0], "radius_mm": 5.0},
    {"name": "layer", "shape": "box", "youngs_modulus_kpa": 45.0,
     "min_mm": [0.0, 120.0], "max_mm": [80.0, 150.0]},
]  # fmt: skip

PLAN_KEYS: dict[str, str] = {
    "format_version": "plan format (provenance)",
    "needlesteer_version": "the version that wrote it (provenance)",
    "scenario": "the scenario's name (provenance)",
    "scenario_sha256": (
        "SHA-256 of the scenario, the mesh file's bytes included: `simulate --plan` refuses "
        "an edited scenario"
    ),
    "scenario_content": (
        "the whole scenario the plan was planned in, as in "
        "[the scenario file](scenario-file.md): where `simulate --plan` executes it"
    ),
    "planner": "`static` or `dynamic` (provenance)",
    "status": (
        "`reached`, `infeasible` (no plan met the end constraint: the closest is given) or "
        "`collision` (every plan that reached the target hit an obstacle)"
    ),
    "reason": "why, when the status is not `reached`; or a note such as a raised segment count",
    "note": "what the numbers mean (a static plan is the model's own)",
    "n_segments": "the segment count used",
    "segment_counts_tried": "the segment counts tried (3, 6, 12, ...)",
    "rotations_deg": "relative base turns before each segment, what a rotator is commanded",
    "bevel_deg": "absolute bevel angle of each segment: the running sum, wrapped to [-180, 180)",
    "segment_lengths_mm": "arc length of each segment",
    "insertion_depths_mm": (
        "cumulative base travel at the end of each segment, what the stage is commanded"
    ),
    "tip_arc_depths_mm": (
        "cumulative arc length of the tip at the end of each segment (the running sum of "
        "`segment_lengths_mm`; less than the base travel by the puncture and the axial loss "
        "in a dynamic plan)"
    ),
    "start_pose": "4 x 4 tip frame at entry, world frame, rows",
    "tip_final_mm": "the tip at the end of the plan",
    "target_final_mm": (
        "the target at the end of the plan, where the tissue moved it (a dynamic plan: in its "
        "full insertion, the one the timeline is)"
    ),
    "target_error_mm": "distance between the two",
    "clearance_mm": (
        "per obstacle, the minimum needle-axis-to-marker-centre distance over the insertion: "
        "a lower bound of it, over every instant and the whole needle body, not only at the "
        "depth samples"
    ),
    "min_clearance_mm": "the smallest of `clearance_mm`",
    "clearance_method": (
        "how the clearances were found: `interval-bound` (exact between the model's states, "
        "the obstacles moving linearly from one to the next, less the arcs' departure from "
        "their chords)"
    ),
    "clearance_note": "the same in words",
    "cost": (
        "sum of the general insertion error over depth samples (eq. 17); `null` when infinite"
    ),
    "cost_status": "`ok`, or `collision` when the cost is infinite",
    "timeline": (
        "the insertion over time: samples at the camera rate while the base moves, every 2 s "
        "in a pause; `obstacles_mm` by obstacle name"
    ),
    "parameters": "the planner's parameters, from the scenario (`candidates` is M)",
}

# plan keys whose table has fixed column names, listed in the table
PLAN_TABLES = ("timeline", "parameters")


def check(documented: set[str], written: set[str], what: str) -> None:
    """Raise a PluginError unless the documented keys are exactly those the code writes."""
    missing = sorted(written - documented)
    stale = sorted(documented - written)
    problems = []
    if missing:
        problems.append(f"written by the code but not documented: {', '.join(missing)}")
    if stale:
        problems.append(f"documented but no longer written: {', '.join(stale)}")
    if problems:
        raise PluginError(
            f"{what}: {'; '.join(problems)} (docs/hooks/file_formats.py keeps the meanings)"
        )


def flat_keys(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted key -> value; an array of tables ``obstacles`` gives ``obstacles[].name``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flat_keys(value, f"{name}."))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                for k, v in flat_keys(item, f"{name}[].").items():
                    out.setdefault(k, v)
        elif (
            isinstance(value, list)
            and not value
            and name
            in (
                "obstacles",
                "regions",
                "structures",
            )
        ):
            continue  # an empty array of tables has no keys to show
        else:
            out[name] = value
    return out


# one of each kind, for the table (their files are not read by scenario_from_dict)
DOC_STRUCTURES = [
    {
        "name": "vessel",
        "kind": "tube",
        "points_mm": [[40.0, 50.0, 5.0], [50.0, 52.0, 5.0]],
        "radii_mm": [1.5, 1.2],
        "margin_mm": 2.5,
    },
    {"name": "organ", "kind": "surface", "file": "organ.stl", "frame": "LPS", "spacing_mm": 0.5},
    {"name": "nerve", "kind": "label", "file": "case.nrrd", "label": 4},
]


def documentation_scenario() -> tuple[dict[str, Any], dict[str, Any]]:
    """The built-in scenario's table and the same with :data:`DOC_REGIONS`, as written."""
    from needlesteer.scenario import load_scenario, scenario_from_dict, scenario_to_dict

    builtin = scenario_to_dict(load_scenario("paper-phantom"))
    # the regions, and the 3D model's keys (written for a 3D scenario only)
    mesh3d = {
        **builtin["mesh"],
        "dimension": 3,
        "mesher": "gmsh",
        "element_size_mm": 10.0,
        "roller_faces": ["z_max"],
        "sparse_solver": "cholmod",
    }
    interaction = {**builtin["interaction"], "loads": "distributed"}
    with_regions = scenario_to_dict(
        scenario_from_dict(
            {
                **builtin,
                "frame": "LPS",
                "obstacles": [{**builtin["obstacles"][0], "margin_mm": 3.0}],
                "structures": DOC_STRUCTURES,
                "entry": {**builtin["entry"], "region_mm": [[-6.0, 6.0], [-2.0, 2.0]]},
                "target": {
                    **builtin["target"],
                    "alternatives_mm": [builtin["target"]["position_mm"]],
                    "alternative_tolerances_mm": [0.5],
                },
                "regions": DOC_REGIONS,
                "mesh": mesh3d,
                "interaction": interaction,
                "needle": {**builtin["needle"], "bevel_offset_deg": 2.0, "torsion_lag": 0.05},
            },
            source="docs",
        )
    )
    return builtin, with_regions


def _type(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if value is None:
        return "null"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        kinds = {_type(v).replace("integer", "number") for v in value}
        if len(kinds) != 1:
            return "array"
        inner = kinds.pop()
        plural = inner.replace("array", "arrays", 1) if inner.startswith("array") else f"{inner}s"
        return f"array of {plural}"
    if isinstance(value, dict):
        return "table"
    return type(value).__name__  # pragma: no cover


def _show(value: Any) -> str:
    text = json.dumps(value, ensure_ascii=False).replace("|", "\\|")
    if len(text) > 60:
        text = text[:57] + "..."
    return f"`{text}`"


def _roles_to_code(text: str) -> str:
    """reST roles and literals (``:func:`x` ``, ````x````) as Markdown code."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)
    return re.sub(r"``([^`]+)``", r"`\1`", text)


def _cell(text: str) -> str:
    return text.replace("\n", " ").replace("|", "\\|")


def scenario_table() -> str:
    """The scenario file's key table (markdown)."""
    builtin, with_regions = documentation_scenario()
    shown = flat_keys(builtin)
    written = flat_keys(with_regions)
    check(set(SCENARIO_KEYS), set(written), "the scenario file's keys")
    rows = [
        "| key | meaning | type | allowed | `paper-phantom` |",
        "|---|---|---|---|---|",
    ]
    for key, value in written.items():
        meaning, allowed = SCENARIO_KEYS[key]
        builtin_value = _show(shown[key]) if key in shown else "(none)"
        rows.append(
            f"| `{key}` | {_cell(meaning)} | {_type(value)} | {_cell(allowed)} | {builtin_value} |"
        )
    return "\n".join(rows)


def plan_content() -> dict[str, Any]:
    """The ``plan.json`` that ``needlesteer plan --planner static`` writes (about 2 s)."""
    from needlesteer.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        args = ["plan", "--planner", "static", "--no-figure", "--no-cache", "--out", tmp]
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(args)
        if code not in (0, None):
            raise PluginError(f"needlesteer {' '.join(args)} exited with {code}")
        return json.loads((Path(tmp) / "plan.json").read_text())


def plan_table(plan: dict[str, Any] | None = None) -> str:
    """The plan file's key table (markdown)."""
    plan = plan_content() if plan is None else plan
    check(set(PLAN_KEYS), set(plan), "the plan file's keys")
    rows = ["| key | meaning | type |", "|---|---|---|"]
    for key, value in plan.items():
        meaning = PLAN_KEYS[key]
        if key in PLAN_TABLES:
            meaning += ": " + ", ".join(f"`{k}`" for k in value)
        kind = {"integer": "integer", "number": "number"}.get(_type(value), _type(value))
        kind = kind.replace("table", "object")
        rows.append(f"| `{key}` | {_cell(meaning)} | {kind} |")
    return "\n".join(rows)


def public_api_table() -> str:
    """``ns.NAME`` -> the object it stands for (markdown)."""
    import needlesteer

    rows = ["| `ns.` name | defined as | what it is |", "|---|---|---|"]
    for name in sorted(needlesteer._API, key=str.lower):
        module, attr = needlesteer._API[name]
        # from its module: a submodule of the same name, once imported, hides the lazy name
        value = getattr(importlib.import_module(module), attr)
        doc = (value.__doc__ or "").strip().splitlines()
        summary = _roles_to_code(doc[0]) if doc else ""
        # a name that is also a submodule (ns.simulate, ns.calibrate) is documented there
        shadowed = importlib.util.find_spec(f"needlesteer.{name}") is not None
        target = f"{module}.{attr}" if shadowed else f"needlesteer.{name}"
        rows.append(f"| [`{name}`][{target}] | `{module}.{attr}` | {_cell(summary)} |")
    return "\n".join(rows)


GENERATORS = {
    "reference/scenario-file.md": ("scenario-keys", scenario_table),
    "reference/plan-file.md": ("plan-keys", plan_table),
    "reference/api/needlesteer.md": ("public-api", public_api_table),
}


def on_page_markdown(markdown: str, *, page: Any, config: Any, files: Any) -> str:
    """Fill a page's marker with its generated table."""
    entry = GENERATORS.get(page.file.src_uri)
    if entry is None:
        return markdown
    name, make = entry
    marker = MARKER.format(name)
    if marker not in markdown:
        raise PluginError(f"{page.file.src_uri} has lost its marker {marker}")
    return markdown.replace(marker, make())
