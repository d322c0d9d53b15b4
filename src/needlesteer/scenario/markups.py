"""Positions from a 3D Slicer markups file: a scenario's target, obstacles and entry by label.

A scenario file may name a markups file (``markups = "case.mrk.json"``, relative to the
scenario's folder) and then give a marker's position by the label of one of its points
instead of by numbers::

    markups = "case.mrk.json"
    [target]
    name = "lesion"
    markup = "T-1"          # instead of position_mm
    [[obstacles]]
    markup = "V-1"
    radius_mm = 1.5
    [entry]
    start_markup = "E-1"    # instead of start_mm

:func:`with_markups` resolves those labels before the scenario is validated. Each point is
read in the scenario's ``frame`` (RAS unless it says LPS), so the file's own
coordinate system is converted. The scenario that results holds the numbers, and no longer
the reference, so a plan file that embeds it does not depend on the markups file staying
where it was. Labels are looked up among the control points of every node. A label that
is missing or that two points share is an error naming the field and the labels the file
has.

:func:`read_markups` reads the points of a markups file (``needlesteer.io.slicer_files``
writes them).

Cost: one read of the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from needlesteer.scenario.values import ScenarioError
from needlesteer.se3 import FloatArray

__all__ = ["read_curve_radii", "read_markups", "with_markups"]

_LPS_TO_RAS = np.array([-1.0, -1.0, 1.0])  # and back

_FIELDS = (("target", "markup", "position_mm"), ("entry", "start_markup", "start_mm"))


def with_markups(data: dict[str, Any], folder: Path, source: str) -> dict[str, Any]:
    """The scenario table ``data`` with every marker given by a markups label replaced by its
    position (see the module); ``data`` itself when it names no markups file.

    Raises
    ------
    ScenarioError
        The file cannot be read, a label is missing or ambiguous, or a marker gives both a
        label and a position.
    """
    if "markups" not in data:
        return data
    name = data["markups"]
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError([f"{source}: markups = {name!r} is not allowed: a file name"])
    path = (folder / name).expanduser()
    frame = "LPS" if data.get("frame") == "LPS" else "RAS"  # a bad one is reported later
    try:
        nodes = read_markups(path, frame)
        radii = read_curve_radii(path)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ScenarioError([f"{source}: markups = {name!r}: cannot be read ({exc})"]) from None
    points: dict[str, list[list[float]]] = {}
    for node in nodes.values():
        for label, position in node:
            points.setdefault(label, []).append([float(v) for v in position])
    out = {k: v for k, v in data.items() if k != "markups"}
    problems: list[str] = []

    def resolve(table: Any, where: str, key: str, into: str) -> Any:
        if not isinstance(table, dict) or key not in table:
            return table
        label = table[key]
        found = points.get(label, []) if isinstance(label, str) else []
        if into in table:
            problems.append(f"{where}.{key} and {where}.{into} are both given: give one")
        elif len(found) != 1:
            why = "is not a point of" if not found else "names more than one point of"
            labels = ", ".join(sorted(points)) or "no points"
            problems.append(f"{where}.{key} = {label!r} {why} {name} (it has {labels})")
        else:
            return {**{k: v for k, v in table.items() if k != key}, into: found[0]}
        return table

    for section, key, into in _FIELDS:
        if section in out:
            out[section] = resolve(out[section], section, key, into)
    if isinstance(out.get("structures"), list):
        out["structures"] = [
            _curve(s, f"structures[{i}]", (nodes, radii), name, problems)
            for i, s in enumerate(out["structures"])
        ]
    if isinstance(out.get("obstacles"), list):
        out["obstacles"] = [
            resolve(o, f"obstacles[{i}]", "markup", "position_mm")
            for i, o in enumerate(out["obstacles"])
        ]
    if problems:
        raise ScenarioError([f"{source}: {p}" for p in problems])
    return out


def _curve(
    table: Any,
    where: str,
    known: tuple[dict[str, list[tuple[str, FloatArray]]], dict[str, FloatArray]],
    file: str,
    problems: list[str],
) -> Any:
    """A structure table whose ``curve`` names a node: its points as ``points_mm``, and its
    ``Radius`` measurement, where it has one and the table gives no radius, as ``radii_mm``."""
    if not isinstance(table, dict) or "curve" not in table:
        return table
    nodes, radii = known
    node = nodes.get(table["curve"]) if isinstance(table["curve"], str) else None
    if "points_mm" in table:
        problems.append(f"{where}.curve and {where}.points_mm are both given: give one")
    elif node is None or len(node) < 2:
        names = ", ".join(sorted(nodes)) or "no nodes"
        problems.append(
            f"{where}.curve = {table['curve']!r} is not a node of 2 or more points of {file} "
            f"(it has {names})"
        )
    else:
        rest = {k: v for k, v in table.items() if k != "curve"}
        own = radii.get(table["curve"])
        if own is not None and "radius_mm" not in rest and "radii_mm" not in rest:
            rest["radii_mm"] = [float(v) for v in own]
        return {**rest, "points_mm": [[float(v) for v in p] for _, p in node]}
    return table


def read_curve_radii(path: Path) -> dict[str, FloatArray]:
    """Each node's per-point ``Radius`` measurement (as SlicerVMTK's centre lines carry it):
    ``{node name: radii (N,) mm}``, for the nodes that have one."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    out: dict[str, FloatArray] = {}
    for k, node in enumerate(data.get("markups", [])):
        name = node.get("name") or f"{node.get('type', 'node')}-{k + 1}"
        for m in node.get("measurements", []):
            if str(m.get("name", "")).lower() == "radius" and "controlPointValues" in m:
                out[name] = np.asarray(m["controlPointValues"], dtype=np.float64)
    return out


def read_markups(path: Path, frame: str = "RAS") -> dict[str, list[tuple[str, FloatArray]]]:
    """The control points of every node of a Slicer markups file: ``{node name: [(label,
    position (3,) mm), ...]}``, in ``frame`` ("RAS" or "LPS": a node in the other has x
    and y negated; a node that names none is LPS, the schema's default). A node without a
    name is keyed by its type and place (``"Fiducial-1"``).

    Raises
    ------
    ValueError
        The file is not a markups file, or names a coordinate system other than RAS
        and LPS.
    """
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    nodes = data.get("markups") if isinstance(data, dict) else None
    if not isinstance(nodes, list):
        raise ValueError(f"{path}: not a markups file (no 'markups' list)")
    out: dict[str, list[tuple[str, FloatArray]]] = {}
    for k, node in enumerate(nodes):
        system = node.get("coordinateSystem", "LPS")
        if system not in ("RAS", "LPS"):
            raise ValueError(
                f"{path}: markups[{k}].coordinateSystem = {system!r} is not allowed: RAS or LPS"
            )
        flip = _LPS_TO_RAS if system != frame else np.ones(3)
        name = node.get("name") or f"{node.get('type', 'node')}-{k + 1}"
        out[name] = [
            (str(p.get("label", "")), np.asarray(p["position"], dtype=np.float64) * flip)
            for p in node.get("controlPoints", [])
        ]
    return out
