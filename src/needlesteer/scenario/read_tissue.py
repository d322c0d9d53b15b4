"""Reading the sections of a scenario that describe the tissue model.

``[tissue]`` (the block and its material), ``[interaction]`` (needle-tissue forces, each
within its range in :data:`INTERACTION_FIELDS`), ``[[regions]]`` (inclusions with another
modulus) and ``[mesh]`` (how the block is meshed): each reader takes its table and the
shared list of problems (:class:`~needlesteer.scenario.table.TableReader`) and returns
the :mod:`needlesteer.tissue.params` value, with stand-ins where a field was refused.
Cost: O(R) for R regions.
"""

from __future__ import annotations

from typing import Any, cast, get_args

import numpy as np

from needlesteer.scenario.table import TableReader, nan_to, tuple3
from needlesteer.tissue.factor import PARDISO_MISSING, pardiso_installed
from needlesteer.tissue.params import (
    InteractionParameters,
    Loads,
    MeshEdge,
    Mesher,
    MeshSettings,
    Plane,
    Region,
    RegionShape,
    SparseSolver,
    Tissue,
)

__all__ = [
    "INTERACTION_FIELDS",
    "interaction_range",
    "read_interaction",
    "read_mesh_settings",
    "read_region",
    "read_regions",
    "read_tissue",
]

INTERACTION_FIELDS = {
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
"""The numeric fields of ``[interaction]``: what each is, and its allowed range."""


def interaction_range(key: str) -> tuple[float, float]:
    """The allowed range of an interaction parameter (a field of InteractionParameters).

    >>> interaction_range("axial_loss")
    (0.0, 0.5)
    """
    _, lo, hi = INTERACTION_FIELDS[key]
    return float(lo), float(hi)


def read_tissue(data: Any, problems: list[str]) -> Tissue:
    sec = TableReader(
        data, "tissue", problems, ["size_mm", "youngs_modulus_kpa", "poisson_ratio", "plane"]
    )
    size = sec.vector("size_mm", "extent along x, y, z in mm")
    if np.all(np.isfinite(size)) and np.any(size <= 0):
        sec.problem("tissue.size_mm", size.tolist(), "every extent must be > 0 mm")
        size = np.full(3, np.nan)
    tissue = Tissue(
        size_mm=tuple3(size),
        youngs_modulus_kpa=sec.number(
            "youngs_modulus_kpa", "kPa, soft tissue: 0.01 to 1e5", ge=0.01, le=1e5
        ),
        poisson_ratio=sec.number("poisson_ratio", "dimensionless, 0 <= nu < 0.5", ge=0.0, lt=0.5),
        plane=cast(
            Plane,
            sec.string("plane", "the 2D model", default="strain", choices=get_args(Plane)),
        ),
    )
    sec.finish()
    return tissue


def read_interaction(data: Any, problems: list[str], tissue: Tissue) -> InteractionParameters:
    sec = TableReader(
        data, "interaction", problems, [*INTERACTION_FIELDS, "capture_deformed", "loads"]
    )
    defaults = InteractionParameters(thickness_mm=tissue.size_mm[2])
    values: dict[str, Any] = {}
    invalid = set()
    for key, (what, lo, hi) in INTERACTION_FIELDS.items():
        v = sec.number(key, what, ge=lo, le=hi, default=getattr(defaults, key))
        if v != v:
            invalid.add(key)
        values[key] = v if v == v else getattr(defaults, key)
    capture = sec.data.get("capture_deformed", True)
    if not isinstance(capture, bool):
        sec.problem("interaction.capture_deformed", capture, "must be true or false")
        capture = True
    loads = sec.string(
        "loads",
        "where the needle's loads act: on points (the paper's model) or spread over the "
        "needle's size",
        default=defaults.loads,
        choices=get_args(Loads),
    )
    sec.finish()
    out = InteractionParameters(
        **values, capture_deformed=capture, loads=cast(Loads, loads or defaults.loads)
    )
    frictions = {"friction_static_n_per_mm", "friction_kinetic_n_per_mm"}
    # a friction already refused is not compared again (its stand-in is the class default)
    if not invalid & frictions and out.friction_kinetic_n_per_mm > out.friction_static_n_per_mm > 0:
        problems.append(
            f"interaction.friction_kinetic_n_per_mm = {out.friction_kinetic_n_per_mm:g} is "
            f"not allowed: must be <= friction_static_n_per_mm = "
            f"{out.friction_static_n_per_mm:g} (kinetic friction does not exceed static)"
        )
    return out


def read_regions(raw: Any, problems: list[str], top: TableReader) -> tuple[Region, ...]:
    if not isinstance(raw, list):
        top.problem("regions", raw, "must be an array of tables [[regions]]")
        return ()
    return tuple(read_region(item, i, problems) for i, item in enumerate(raw))


def read_region(item: Any, i: int, problems: list[str]) -> Region:
    """``regions[i]``: a circle (centre, radius) or a box (corners), and its modulus."""
    path = f"regions[{i}]"
    sec = TableReader(
        item,
        path,
        problems,
        ["name", "shape", "youngs_modulus_kpa", "centre_mm", "radius_mm", "min_mm", "max_mm"],
    )
    name = sec.string("name", "the region's name", default=f"region{i + 1}")
    shape = cast(
        RegionShape, sec.string("shape", "the region's outline", choices=get_args(RegionShape))
    )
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
    return region


def read_mesh_settings(data: Any, problems: list[str]) -> MeshSettings:
    keys = [
        "element_size_mm",
        "corridor_half_width_mm",
        "corridor_element_size_mm",
        "order",
        "fixed_edges",
        "file",
        "dimension",
        "mesher",
        "roller_faces",
        "sparse_solver",
    ]
    sec = TableReader(data, "mesh", problems, keys)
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
    dimension = sec.number(
        "dimension",
        "2 (the plane model of the XOY plane) or 3 (the solid block, tetrahedra)",
        ge=2,
        le=3,
        integer=True,
        default=d.dimension,
    )
    dim = int(nan_to(dimension, d.dimension))
    edges = sec.data.get("fixed_edges", list(d.fixed_edges))
    allowed_edges = get_args(MeshEdge)[: 4 if dim == 2 else 6]
    if not isinstance(edges, list) or any(e not in allowed_edges for e in edges) or not edges:
        what = "edges" if dim == 2 else "faces"
        sec.problem(
            "mesh.fixed_edges",
            edges,
            f"must be a non-empty list of the {dim}D block's {what} {', '.join(allowed_edges)}",
        )
        edges = list(d.fixed_edges)
    rollers = sec.data.get("roller_faces", [])
    if not isinstance(rollers, list) or any(e not in allowed_edges for e in rollers):
        sec.problem(
            "mesh.roller_faces",
            rollers,
            f"must be a list (maybe empty) of the {dim}D block's edges or faces "
            f"{', '.join(allowed_edges)}",
        )
        rollers = []
    file = sec.string("file", "a mesh file path, relative to the scenario", default="")
    mesher = (
        sec.string("mesher", "the 3D block's mesher", default=d.mesher, choices=get_args(Mesher))
        or d.mesher
    )
    solver = _sparse_solver(sec, d.sparse_solver)
    sec.finish()
    return MeshSettings(
        element_size_mm=nan_to(size, d.element_size_mm),
        corridor_half_width_mm=nan_to(half, d.corridor_half_width_mm),
        corridor_element_size_mm=nan_to(fine, d.corridor_element_size_mm),
        order=int(nan_to(order, d.order)),
        fixed_edges=cast(tuple[MeshEdge, ...], tuple(dict.fromkeys(edges))),
        file=file,
        dimension=dim,
        mesher=cast(Mesher, mesher),
        roller_faces=cast(tuple[MeshEdge, ...], tuple(dict.fromkeys(rollers))),
        sparse_solver=solver,
    )


def _sparse_solver(sec: TableReader, default: SparseSolver) -> SparseSolver:
    """``mesh.sparse_solver``: one of the factorisations, and one that is installed."""
    what = "the stiffness's sparse factorisation"
    name = sec.string("sparse_solver", what, default=default, choices=get_args(SparseSolver))
    if name == "pardiso" and not pardiso_installed():
        sec.problem("mesh.sparse_solver", name, PARDISO_MISSING)
        return default
    return cast(SparseSolver, name or default)
