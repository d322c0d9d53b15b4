"""A scenario's structures of real shape (``[[structures]]``) and a target given as a label.

A structure is a tube (a vessel), a closed surface or a label of a label-map image::

    [[structures]]
    name = "portal vein"
    kind = "tube"
    points_mm = [[40.0, 20.0, 5.0], [40.0, 60.0, 5.0], [55.0, 90.0, 5.0]]
    radii_mm = [2.0, 1.6, 1.2]      # or radius_mm = 1.5 for all
    margin_mm = 2.0                 # its safety distance d0 (the cost's by default)

    [[structures]]
    name = "liver"
    kind = "surface"
    file = "liver.stl"              # STL, OBJ, PLY, OFF, VTK, VTP, VTU; closed
    frame = "LPS"                   # only where the file does not say (Slicer's SPACE=)
    spacing_mm = 0.5                # its distance field's grid

    [[structures]]
    name = "vessels"
    kind = "label"
    file = "case.nrrd"              # NRRD or NIfTI, placed by its header
    label = 4

A tube may also take its centre line from a curve of the scenario's markups file
(``curve = "vessel 1"``, the node's name). Files are relative to the scenario's folder.
The target may be a label's centroid (``[target] file = "case.nrrd"``, ``label = 3``), its
tolerance by default how deep that centroid lies in the label (the radius of the ball
about it that stays in the region), so that a tip within the tolerance is in the lesion.

:func:`read_structures` validates the tables (one problem line per field, as every
section); :func:`resolve_files` makes the files absolute and checks that they exist;
:func:`build_structure` reads and builds one (cached by its spec and frame: a label map
is read once for all its labels); :func:`check_anatomy` the checks that need the built
structures (the entry and the target outside each). A target given as a label is
:mod:`needlesteer.scenario.target_region`.

Cost: reading, O(S) for S structures; building, the files' reads and fields
(:mod:`needlesteer.anatomy`).
"""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path
from typing import Any, get_args

import numpy as np

from needlesteer.anatomy import LabelStructure, Structure, Surface, Tube
from needlesteer.anatomy.field import DistanceField
from needlesteer.anatomy.images import LabelImage, read_label_image
from needlesteer.anatomy.moving import TRACKING_PREFIX, tracking_points
from needlesteer.anatomy.surface import read_surface
from needlesteer.scenario.table import TableReader, nan_to
from needlesteer.scenario.values import Scenario, ScenarioError, StructureKind, StructureSpec
from needlesteer.se3 import FloatArray

__all__ = [
    "build_structure",
    "check_anatomy",
    "file_stamp",
    "label_image",
    "read_structures",
    "resolve_files",
    "structure_table",
    "tracking_markers",
]

_KEYS = {
    "tube": ["points_mm", "radii_mm", "radius_mm", "curve"],
    "surface": ["file", "frame", "spacing_mm"],
    "label": ["file", "frame", "label"],
}
_FRAMES = ("RAS", "LPS")


def _read_tube(
    sec: TableReader,
) -> tuple[tuple[tuple[float, float, float], ...], tuple[float, ...]]:
    if "curve" in sec.data:  # resolved from the markups file before, if the scenario names one
        sec.problem(sec.name("curve"), sec.data["curve"], "needs markups = FILE in the scenario")
        return (), ()
    raw: Any = sec.data.get("points_mm")
    if raw is None:
        sec.missing("points_mm", "the tube's centre line, a list of [x, y, z] (mm)")
        return (), ()
    ok = (
        isinstance(raw, list)
        and len(raw) >= 2
        and all(
            isinstance(p, list)
            and len(p) == 3
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)
            for p in raw
        )
    )
    if not ok or not np.isfinite(np.asarray(raw, dtype=np.float64)).all():
        sec.problem(sec.name("points_mm"), raw, "must be a list of 2 or more [x, y, z] (mm)")
        return (), ()
    points = tuple((float(a), float(b), float(c)) for a, b, c in raw)
    if "radii_mm" in sec.data and "radius_mm" in sec.data:
        sec.problem(sec.name("radius_mm"), sec.data["radius_mm"], "give radius_mm or radii_mm")
        return points, ()
    if "radius_mm" in sec.data:
        r = sec.number("radius_mm", "mm, the tube's radius", gt=0.0, le=100.0)
        return points, (r,) * len(points) if r == r else ()
    radii: Any = sec.data.get("radii_mm")
    if radii is None:
        sec.missing("radii_mm", "a radius per centre line point (mm), or radius_mm")
        return points, ()
    fine = (
        isinstance(radii, list)
        and len(radii) == len(points)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in radii)
        and all(0.0 < float(v) <= 100.0 for v in radii)
    )
    if not fine:
        sec.problem(
            sec.name("radii_mm"),
            radii,
            f"must be {len(points)} radii in (0, 100] mm, one per point (or radius_mm)",
        )
        return points, ()
    return points, tuple(float(v) for v in radii)


def _read_one(item: Any, i: int, problems: list[str]) -> StructureSpec | None:
    kind = item.get("kind") if isinstance(item, dict) else None
    where = f"structures[{i}]"
    if kind not in _KEYS:
        problems.append(
            f"{where}.kind = {kind!r} is not allowed: one of {', '.join(get_args(StructureKind))}"
        )
        return None
    sec = TableReader(item, where, problems, ["name", "kind", "margin_mm", *_KEYS[kind]])
    name = sec.string("name", "the structure's name", default=f"S{i + 1}")
    if not name.strip() or name == "tip" or name.startswith(TRACKING_PREFIX):
        sec.problem(
            sec.name("name"),
            name,
            f"must be a non-empty name other than 'tip', not starting {TRACKING_PREFIX!r}",
        )
    margin = None
    if "margin_mm" in sec.data:
        margin = sec.number("margin_mm", "mm, this structure's safety distance d0", gt=0.0)
    spec = StructureSpec(name=name, kind=kind, margin_mm=margin)
    if kind == "tube":
        points, radii = _read_tube(sec)
        spec = replace(spec, points_mm=points, radii_mm=radii)
    else:
        file = sec.string("file", "the file, relative to the scenario's folder")
        frame = sec.data.get("frame")
        if frame is not None and frame not in _FRAMES:
            sec.problem(sec.name("frame"), frame, "must be RAS or LPS (the file's frame)")
            frame = None
        spec = replace(spec, file=file, frame=frame)
        if kind == "label":
            label = sec.number("label", "the label's value in the image", integer=True)
            spec = replace(spec, label=int(nan_to(label, 0)))
        else:
            h = sec.number("spacing_mm", "mm, the field's grid", gt=0.01, le=10.0, default=0.5)
            spec = replace(spec, spacing_mm=nan_to(h, 0.5))
    sec.finish()
    return spec


def read_structures(raw: Any, problems: list[str], top: TableReader) -> tuple[StructureSpec, ...]:
    """``[[structures]]``, named S1, S2, ... by default (see the module)."""
    if not isinstance(raw, list):
        top.problem("structures", raw, "must be an array of tables [[structures]]")
        return ()
    specs = [_read_one(item, i, problems) for i, item in enumerate(raw)]
    return tuple(s for s in specs if s is not None)


def structure_table(s: StructureSpec) -> dict[str, Any]:
    """The TOML table of a structure (the inverse of :func:`read_structures`)."""
    table: dict[str, Any] = {"name": s.name, "kind": s.kind}
    if s.margin_mm is not None:
        table["margin_mm"] = s.margin_mm
    if s.kind == "tube":
        return {**table, "points_mm": [list(p) for p in s.points_mm], "radii_mm": list(s.radii_mm)}
    table["file"] = s.file
    if s.frame is not None:
        table["frame"] = s.frame
    if s.kind == "label":
        return {**table, "label": s.label}
    return {**table, "spacing_mm": s.spacing_mm}


def resolve_files(s: Scenario, folder: Path, source: str) -> Scenario:
    """The scenario with every structure's file absolute (relative ones to ``folder``).

    Raises
    ------
    ScenarioError
        A file that does not exist.
    """
    out, problems = [], []
    for i, spec in enumerate(s.structures):
        if spec.kind != "tube":
            path = Path(spec.file).expanduser()
            path = path if path.is_absolute() else folder / path
            if not path.is_file():
                problems.append(
                    f"{source}: structures[{i}].file = {spec.file!r} is not an existing file "
                    "(a path relative to the scenario file)"
                )
            spec = replace(spec, file=str(path.resolve()))
        out.append(spec)
    if problems:
        raise ScenarioError(problems)
    return replace(s, structures=tuple(out))


@functools.lru_cache(maxsize=16)
def label_image(
    path: str, frame: str, declared: str | None, field: str, stamp: float
) -> LabelImage:
    return read_label_image(path, frame, field, declared)


def file_stamp(path: str) -> float:
    try:
        return Path(path).stat().st_mtime_ns
    except OSError:
        return 0.0


@functools.lru_cache(maxsize=64)
def _built(spec: StructureSpec, frame: str, field: str, d0_mm: float, stamp: float) -> Structure:
    margin = spec.margin_mm if spec.margin_mm is not None else d0_mm
    if spec.kind == "tube":
        return Tube(spec.name, np.array(spec.points_mm), np.array(spec.radii_mm), spec.margin_mm)
    if spec.kind == "surface":
        grid = {"exact_within_mm": margin + 1.0 + spec.spacing_mm, "spacing_mm": spec.spacing_mm}
        return read_surface(spec.file, spec.name, frame, field, spec.frame, spec.margin_mm, **grid)
    image = label_image(spec.file, frame, spec.frame, f"{field}.file", stamp)
    mask = image.mask(spec.label, f"{field}.label")
    source = f"{spec.file} label {spec.label}"
    return LabelStructure(
        spec.name, DistanceField.from_mask(mask, image.ijk_to_world), source, spec.margin_mm
    )


def build_structure(s: Scenario, i: int) -> Structure:
    """Structure i of scenario s, read and built (cached; see the module).

    Raises
    ------
    AnatomyError
        Its file cannot be used (each problem names the field).
    """
    spec = s.structures[i]
    return _built(spec, s.frame, f"structures[{i}]", s.cost.d0_mm, file_stamp(spec.file))


def tracking_markers(s: Scenario) -> tuple[tuple[str, ...], FloatArray]:
    """The names and positions (M, 3) of the points the tissue model tracks for the
    structures, in order (:func:`needlesteer.anatomy.moving.tracking_points`), named
    ``@NAME:k``."""
    names: list[str] = []
    points = [np.zeros((0, 3))]
    for built in s.anatomy:
        p = tracking_points(built)
        names += [f"{TRACKING_PREFIX}{built.name}:{k + 1}" for k in range(len(p))]
        points.append(p)
    return tuple(names), np.vstack(points)


def check_anatomy(s: Scenario) -> list[str]:
    """The entry point and the target outside every structure (the needle starts outside
    all: :mod:`needlesteer.anatomy.surface`), one line each otherwise."""
    out = []
    points = {"entry.start_mm": s.entry.start_mm, f"target {s.target.name!r}": s.target.position_mm}
    p = np.array(list(points.values()), dtype=np.float64)
    for i, spec in enumerate(s.structures):
        built = build_structure(s, i)
        if isinstance(built, Surface):
            inside = built.contains(p)
            depth = built.exact_distances(p)
        else:
            depth = built.point_distances(p)
            inside = depth <= s.needle.radius_mm
        for (what, where), hit, d in zip(points.items(), inside, depth, strict=True):
            if hit:
                out.append(
                    f"{what} = {list(where)} is inside or on structure {spec.name!r} "
                    f"(distance {float(d):.3g} mm to its surface, needle radius "
                    f"{s.needle.radius_mm:g} mm): move it or the structure"
                )
    return out
