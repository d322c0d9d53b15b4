"""The plan for 3D Slicer: a markups file and a VTK model, loaded by drag and drop.

- ``plan.mrk.json``: a Slicer markups file (schema 1.0.3). Its first node is a ``Curve``,
  "needle", of the needle's axis as planned. It has a control point every ``spacing_mm``
  of arc and at each segment's end, and each point's description gives its arc length
  and segment. Then come ``Fiducial`` lists of the target and the obstacles, each point
  labelled by its name: ``needlesteer plan`` writes "markers before", where the scenario
  puts them, and "markers after", where the plan's insertion leaves them.
- ``needle.vtp``: the same axis as a VTK XML PolyData polyline, with the arc length as
  point data (``arc_mm``), for ParaView and Slicer's Models module. meshio, which writes
  the project's ``.vtu``, has no PolyData writer, and the format is a short XML file
  (:func:`polydata_text`). Its field data ``SPACE`` says its frame: 3D Slicer takes a
  model file that does not say as LPS.

Coordinates are the scenario's world coordinates in mm, and each node names the frame they
are in: the scenario's ``frame``, RAS (3D Slicer's) unless it says LPS (DICOM's and ITK's).
Slicer places either correctly. :func:`read_markups` reads a file of either system into
the frame asked for.

Cost: O(N) in the curve's N points.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.json_values import rounded
from needlesteer.kinematics import Curvature, positions_at_depths
from needlesteer.output import write_json_atomic, write_text_atomic
from needlesteer.scenario.markups import read_markups
from needlesteer.se3 import FloatArray

__all__ = [
    "MARKUPS_SCHEMA",
    "markups_node",
    "markups_point",
    "needle_axis",
    "plan_markups",
    "polydata_text",
    "read_markups",
    "write_needle_vtp",
    "write_plan_markups",
]

MARKUPS_SCHEMA = (
    "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/"
    "Resources/Schema/markups-schema-v1.0.3.json#"
)
"""The schema Slicer's markups files name (Slicer 5 reads and writes it)."""

_COLOURS = ((0.4, 1.0, 1.0), (1.0, 0.4, 0.4))  # the point lists' colours, in turn


def needle_axis(
    T_world_start: ArrayLike,
    rotations_rad: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: Curvature,
    spacing_mm: float = 1.0,
) -> tuple[FloatArray, FloatArray]:
    """The planned needle's axis: arc lengths (N,) every ``spacing_mm`` and at each
    segment's end, and the points there (N, 3), world frame, mm.

    >>> arc, p = needle_axis(np.eye(4), [0.0], [2.5], 0.0)
    >>> arc.tolist(), p[:, 2].tolist()
    ([0.0, 1.0, 2.0, 2.5], [0.0, 1.0, 2.0, 2.5])
    """
    lens = np.asarray(lengths_mm, dtype=np.float64)
    ends = np.cumsum(lens)
    arc = np.unique(np.concatenate([np.arange(0.0, float(ends[-1]), spacing_mm), ends]))
    return arc, positions_at_depths(T_world_start, rotations_rad, lens, kappa, arc)


def plan_markups(
    arc_mm: FloatArray,
    axis_mm: FloatArray,
    lengths_mm: ArrayLike,
    markers: dict[str, dict[str, ArrayLike]],
    frame: str = "RAS",
) -> dict[str, Any]:
    """The content of ``plan.mrk.json`` (see the module): the axis (N, 3) at arc lengths
    (N,), the plan's segment lengths, and a point list per entry of ``markers`` (its name:
    {label: position (3,)}), such as the markers before the insertion and after it; the
    coordinates are in ``frame`` ("RAS" or "LPS"), which each node names."""
    ends = np.cumsum(np.asarray(lengths_mm, dtype=np.float64))
    segment = np.minimum(np.searchsorted(ends, arc_mm - 1e-9), len(ends) - 1) + 1
    curve = [
        markups_point(
            f"needle-{i + 1}",
            p,
            f"arc {a:.3f} mm, segment {s}",
        )
        for i, (a, p, s) in enumerate(zip(arc_mm, axis_mm, segment, strict=True))
    ]
    return {
        "@schema": MARKUPS_SCHEMA,
        "markups": [
            markups_node("Curve", "needle", curve, (1.0, 0.9, 0.1), frame),
            *(
                markups_node(
                    "Fiducial",
                    name,
                    [markups_point(k, p, "") for k, p in points.items()],
                    color,
                    frame,
                )
                for (name, points), color in zip(
                    markers.items(), itertools.cycle(_COLOURS), strict=False
                )
            ),
        ],
    }


def write_plan_markups(path: Path, content: dict[str, Any]) -> None:
    """Write :func:`plan_markups`' content atomically."""
    write_json_atomic(path, content)


def write_needle_vtp(
    path: Path, arc_mm: FloatArray, axis_mm: FloatArray, frame: str = "RAS"
) -> None:
    """The axis (N, 3) as one VTK XML PolyData polyline, ``arc_mm`` (N,) as point data,
    its coordinates in ``frame`` (said in the file's ``SPACE`` field, as 3D Slicer reads
    it), written atomically."""
    n = len(axis_mm)
    write_text_atomic(
        path,
        polydata_text(axis_mm, lines=[np.arange(n)], point_data={"arc_mm": arc_mm}, frame=frame),
    )


def polydata_text(
    points_mm: ArrayLike,
    *,
    lines: list[np.ndarray] | None = None,
    triangles: ArrayLike | None = None,
    point_data: dict[str, ArrayLike] | None = None,
    frame: str = "RAS",
) -> str:
    """A VTK XML PolyData file (``.vtp``): points (N, 3), polylines (each an array of point
    indices) or triangles (T, 3), scalar point data, and the frame in the field data
    ``SPACE`` (3D Slicer reads a model without it as LPS)."""
    pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    text = " ".join(f"{v:.6f}" for v in pts.ravel())
    space = " ".join(str(ord(c)) for c in frame) + " 0"  # a string array: codes, then 0

    def cells(groups: list[np.ndarray]) -> tuple[str, str, int]:
        conn = " ".join(str(int(i)) for g in groups for i in g)
        offsets = " ".join(str(int(v)) for v in np.cumsum([len(g) for g in groups]))
        return conn, offsets, len(groups)

    line_groups = lines or []
    tri = np.asarray(triangles if triangles is not None else np.zeros((0, 3)), dtype=np.int64)
    l_conn, l_off, n_lines = cells(line_groups)
    p_conn, p_off, n_polys = cells(list(tri))
    data = "".join(
        f'        <DataArray type="Float64" Name="{name}" format="ascii">'
        + " ".join(f"{v:.6f}" for v in np.asarray(values, dtype=np.float64))
        + "</DataArray>\n"
        for name, values in (point_data or {}).items()
    )
    scalars = f' Scalars="{next(iter(point_data))}"' if point_data else ""
    return (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n'
        "  <PolyData>\n"
        "    <FieldData>\n"
        '      <Array type="String" Name="SPACE" NumberOfTuples="1" format="ascii">'
        f"{space}</Array>\n"
        "    </FieldData>\n"
        f'    <Piece NumberOfPoints="{len(pts)}" NumberOfVerts="0" NumberOfLines="{n_lines}" '
        f'NumberOfStrips="0" NumberOfPolys="{n_polys}">\n'
        f"      <PointData{scalars}>\n{data}      </PointData>\n"
        "      <Points>\n"
        '        <DataArray type="Float64" NumberOfComponents="3" format="ascii">'
        f"{text}</DataArray>\n"
        "      </Points>\n"
        "      <Lines>\n"
        f'        <DataArray type="Int64" Name="connectivity" format="ascii">{l_conn}</DataArray>\n'
        f'        <DataArray type="Int64" Name="offsets" format="ascii">{l_off}</DataArray>\n'
        "      </Lines>\n"
        "      <Polys>\n"
        f'        <DataArray type="Int64" Name="connectivity" format="ascii">{p_conn}</DataArray>\n'
        f'        <DataArray type="Int64" Name="offsets" format="ascii">{p_off}</DataArray>\n'
        "      </Polys>\n"
        "    </Piece>\n"
        "  </PolyData>\n"
        "</VTKFile>\n"
    )


def markups_point(label: str, position: ArrayLike, description: str) -> dict[str, Any]:
    """One control point of a markups node."""
    return {
        "label": label,
        "description": description,
        "position": rounded(np.asarray(position, dtype=np.float64)),
        "selected": True,
        "locked": True,
        "visibility": True,
        "positionStatus": "defined",
    }


def markups_node(
    kind: str, name: str, points: list[dict[str, Any]], color: tuple[float, ...], frame: str
) -> dict[str, Any]:
    """A markups node (``kind``: Fiducial, Curve, ...) of control points in ``frame``."""
    return {
        "type": kind,
        "name": name,
        "coordinateSystem": frame,
        "coordinateUnits": "mm",
        "locked": True,
        "controlPoints": points,
        "display": {"visibility": True, "color": list(color), "selectedColor": list(color)},
    }
