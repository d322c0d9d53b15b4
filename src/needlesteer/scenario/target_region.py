"""A target given as a region: a label of a label-map image, and the points of it to try.

``[target] file = "case.nrrd"``, ``label = 3``: the target is the label's centroid, and its
tolerance, unless the scenario gives one, how deep the centroid lies in the label (the
radius of the ball about it that stays inside, less the field's bound), so that a tip within
the tolerance is in the region.

``choose = "safest"`` also gives the planner other points of the region to try
(``alternatives_mm``, each with the tolerance its depth allows): the centroid first, then the
deepest voxel centre nearest each node of a 3 x 3 x 3 grid over the deeper half of the region
(points at least half the region's greatest depth inside), without repeats. ``needlesteer
plan`` plans each (:mod:`needlesteer.planning.target_search`) and takes the one the needle
reaches most safely: the reached plan of the largest least clearance. The scenario that
results holds the numbers, not the file, like a markups label.

Cost: one read of the image (cached) and two distance transforms of the label.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from needlesteer.anatomy.field import DistanceField
from needlesteer.anatomy.images import AnatomyError, LabelImage
from needlesteer.scenario.structures import file_stamp, label_image
from needlesteer.scenario.values import ScenarioError
from needlesteer.se3 import FloatArray

__all__ = ["read_alternatives", "with_label_target"]

_CHOICES = ("centroid", "safest")


def _alternatives(
    image: LabelImage, mask: np.ndarray, field: DistanceField, centre: FloatArray, depth: float
) -> tuple[list[list[float]], list[float]]:
    """The centroid and up to 27 deep points of the region, with their tolerances."""
    ijk = np.argwhere(mask)
    depths = -field.values[mask].astype(np.float64) - field.bound_mm
    deep = depths >= 0.5 * depths.max()
    ijk, depths = ijk[deep], depths[deep]
    lo, hi = ijk.min(axis=0), ijk.max(axis=0)
    nodes = np.stack(
        np.meshgrid(*[np.linspace(a, b, 3) for a, b in zip(lo, hi, strict=True)], indexing="ij"),
        axis=-1,
    ).reshape(-1, 3)
    picked = {int(np.argmin(np.linalg.norm(ijk - n, axis=1))) for n in nodes}
    points, tolerances = [[float(v) for v in centre]], [round(min(depth, 50.0), 6)]
    for k in sorted(picked):
        at = image.world(ijk[k].astype(np.float64))
        if depths[k] > 0.0 and np.linalg.norm(at - centre) > 1e-9:  # the centroid once
            points.append([float(v) for v in at])
            tolerances.append(round(min(float(depths[k]), 50.0), 6))
    return points, tolerances


def with_label_target(data: dict[str, Any], folder: Path, source: str) -> dict[str, Any]:
    """The scenario table with a target given as a label (``file``, ``label``) replaced by
    its centroid and tolerance, and with ``choose = "safest"`` the region's points to try
    (see the module)."""
    target = data.get("target")
    if not isinstance(target, dict) or "label" not in target:
        return data
    where = f"{source}: target"
    if "position_mm" in target:
        raise ScenarioError([f"{where}.label and target.position_mm are both given: give one"])
    file, label = target.get("file"), target.get("label")
    if not isinstance(file, str) or not isinstance(label, int) or isinstance(label, bool):
        raise ScenarioError(
            [
                f'{where}: a label target needs file = "IMAGE" and an integer label ({file!r}, '
                f"{label!r})"
            ]
        )
    choose = target.get("choose", "centroid")
    if choose not in _CHOICES:
        raise ScenarioError(
            [f"{where}.choose = {choose!r} is not allowed: one of {', '.join(_CHOICES)}"]
        )
    frame = "LPS" if data.get("frame") == "LPS" else "RAS"
    path = Path(file).expanduser()
    path = path if path.is_absolute() else folder / path
    if not path.is_file():
        raise ScenarioError([f"{where}.file = {file!r} is not an existing file"])
    declared = target.get("frame")
    try:
        image = label_image(
            str(path.resolve()), frame, declared, "target.file", file_stamp(str(path))
        )
        mask = image.mask(label, "target.label")
    except AnatomyError as exc:
        raise ScenarioError([f"{source}: {p}" for p in exc.problems]) from None
    field = DistanceField.from_mask(mask, image.ijk_to_world)
    centre = image.world(np.argwhere(mask).mean(axis=0))
    depth = -float(field.at(centre)) - field.bound_mm
    if depth <= 0.0:
        raise ScenarioError(
            [
                f"{where}: label {label} of {file} has its centroid {centre.round(3).tolist()} "
                "outside or at its edge (a hollow or split region): give target.position_mm"
            ]
        )
    rest = {k: v for k, v in target.items() if k not in ("file", "label", "frame", "choose")}
    rest.setdefault("tolerance_mm", round(min(depth, 50.0), 6))
    if choose == "safest":
        points, tolerances = _alternatives(image, mask, field, centre, depth)
        rest["alternatives_mm"], rest["alternative_tolerances_mm"] = points, tolerances
    return {**data, "target": {**rest, "position_mm": [float(v) for v in centre]}}


def read_alternatives(
    data: Any, problems: list[str]
) -> tuple[tuple[tuple[float, float, float], float], ...]:
    """``target.alternatives_mm`` and ``target.alternative_tolerances_mm``: the points of a
    target region to try, each with its tolerance (written by :func:`with_label_target`)."""
    if not isinstance(data, dict) or "alternatives_mm" not in data:
        return ()
    points, tolerances = data.get("alternatives_mm"), data.get("alternative_tolerances_mm")
    ok = (
        isinstance(points, list)
        and isinstance(tolerances, list)
        and len(points) == len(tolerances) >= 1
        and all(
            isinstance(p, list)
            and len(p) == 3
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)
            for p in points
        )
        and all(
            isinstance(t, int | float) and not isinstance(t, bool) and 0.0 < t <= 50.0
            for t in tolerances
        )
    )
    if not ok:
        problems.append(
            f"target.alternatives_mm = {points!r} is not allowed: "
            "a list of [x, y, z] (mm) with as many alternative_tolerances_mm in (0, 50]"
        )
        return ()
    assert isinstance(points, list) and isinstance(tolerances, list)
    return tuple(
        ((float(p[0]), float(p[1]), float(p[2])), float(t))
        for p, t in zip(points, tolerances, strict=True)
    )
