"""The checks of a scenario that involve several of its sections.

Each check is a function of a :class:`Scenario` whose sections are each valid alone, and
returns its problem lines (empty when it passes); :func:`cross_check` runs them in a fixed
order: the entry on the surface and pointing in, the target ahead of it, the markers in
the tissue, the obstacles clear of the entry and the target, the segment lengths within
the needle and the planner's cap, the entry face free of the mesh's fixed edges, the
structured mesh's size and the constraint spacing it allows, and a straight needle's reach.

Cost: O(K) for K obstacles; the mesh is bounded from the settings, never built.
"""

from __future__ import annotations

import numpy as np

from needlesteer.scenario.values import MAX_ELEMENTS, MAX_ELEMENTS_3D, Scenario

__all__ = [
    "check_constraint_spacing",
    "check_entry",
    "check_entry_face_free",
    "check_entry_region",
    "check_markers_inside",
    "check_mesh_size",
    "check_obstacles_clear",
    "check_segments",
    "check_straight_needle_reach",
    "check_target_ahead",
    "cross_check",
    "entry_face_axes",
]


def cross_check(s: Scenario) -> list[str]:
    """Checks that involve several sections; run only when each section is valid alone.

    >>> from needlesteer.scenario import load_scenario
    >>> cross_check(load_scenario("paper-phantom"))
    []
    """
    entry_problems = check_entry(s)
    out = list(entry_problems)
    if not entry_problems:
        out += check_target_ahead(s)
    out += check_markers_inside(s)
    out += check_obstacles_clear(s)
    out += check_segments(s)
    out += check_entry_face_free(s)
    out += check_entry_region(s)
    if not s.mesh.file:
        out += check_mesh_size(s)
        out += check_constraint_spacing(s)
    out += check_straight_needle_reach(s)
    return out


def _surface_tolerance(s: Scenario) -> float:
    """How far from a face a point still lies on it, mm."""
    return 1e-6 * float(np.asarray(s.tissue.size_mm).max())


def check_entry(s: Scenario) -> list[str]:
    """The entry point lies on a face of the block and the direction enters through one."""
    size = np.asarray(s.tissue.size_mm)
    start = np.asarray(s.entry.start_mm)
    direction = np.asarray(s.entry.direction)
    tol_surface = _surface_tolerance(s)
    on_face = np.any(
        np.isclose(start, 0.0, atol=tol_surface) | np.isclose(start, size, atol=tol_surface)
    )
    if not s.tissue.contains(start, tol_surface) or not on_face:
        return [
            f"entry.start_mm = {list(s.entry.start_mm)} is not on the tissue surface "
            f"(the block 0..{size.tolist()} mm): the needle enters through a face"
        ]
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
        return [
            f"entry.direction = {[round(v, 6) for v in s.entry.direction]} does not point "
            "into the tissue from the entry face: it needs a component along the face's "
            "inward normal"
        ]
    return []


def check_target_ahead(s: Scenario) -> list[str]:
    """The target lies more than its tolerance ahead of the entry (a valid entry)."""
    start = np.asarray(s.entry.start_mm)
    direction = np.asarray(s.entry.direction)
    ahead = float((np.asarray(s.target.position_mm) - start) @ direction)
    if ahead <= s.tolerance_mm:
        return [
            f"target.position_mm = {list(s.target.position_mm)} is {ahead:.3g} mm ahead of the "
            f"entry along entry.direction: the target must lie inside the tissue, more than "
            f"its tolerance ({s.tolerance_mm:g} mm) ahead of the entry"
        ]
    return []


def check_markers_inside(s: Scenario) -> list[str]:
    """The target and every obstacle lie inside the tissue block."""
    size = np.asarray(s.tissue.size_mm)
    out: list[str] = []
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
    return out


def check_obstacles_clear(s: Scenario) -> list[str]:
    """No obstacle on the entry point, and the target inside none."""
    start = np.asarray(s.entry.start_mm)
    out: list[str] = []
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
    return out


def check_segments(s: Scenario) -> list[str]:
    """The segment lengths fit on the needle, and their count under the planner's cap."""
    out: list[str] = []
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
    return out


def entry_face_axes(s: Scenario) -> tuple[int, tuple[int, int]]:
    """The world axis normal to the face the entry lies on, and the face's two axes.

    >>> from needlesteer.scenario import load_scenario
    >>> entry_face_axes(load_scenario("paper-phantom"))
    (1, (0, 2))
    """
    start = np.asarray(s.entry.start_mm)
    size = np.asarray(s.tissue.size_mm)
    gap = np.minimum(np.abs(start), np.abs(size - start))
    normal = int(np.argmin(gap / np.maximum(size, 1e-9)))
    a, b = (ax for ax in range(3) if ax != normal)
    return normal, (a, b)


def check_entry_region(s: Scenario) -> list[str]:
    """An entry region lies on the entry face: its corners within the block."""
    if s.entry.region_mm is None:
        return []
    start = np.asarray(s.entry.start_mm)
    size = np.asarray(s.tissue.size_mm)
    _, axes = entry_face_axes(s)
    out = []
    for (lo, hi), ax in zip(s.entry.region_mm, axes, strict=True):
        if start[ax] + lo < -1e-9 or start[ax] + hi > size[ax] + 1e-9:
            out.append(
                f"entry.region_mm = {[list(r) for r in s.entry.region_mm]} leaves the entry "
                f"face: {'xyz'[ax]} from {start[ax] + lo:g} to {start[ax] + hi:g} mm is not "
                f"within 0..{size[ax]:g} mm"
            )
    return out


def check_entry_face_free(s: Scenario) -> list[str]:
    """The structured block's fixed edges exclude the one the needle enters through."""
    size = np.asarray(s.tissue.size_mm)
    start = np.asarray(s.entry.start_mm)
    tol_surface = _surface_tolerance(s)
    out: list[str] = []
    held = [("fixed_edges", e) for e in s.mesh.fixed_edges]
    held += [("roller_faces", e) for e in s.mesh.roller_faces]
    for field, edge in held:
        axis = "xyz".index(edge[0])
        value = 0.0 if edge.endswith("min") else size[axis]
        if not s.mesh.file and abs(start[axis] - value) <= tol_surface:
            out.append(
                f"mesh.{field} holds {edge!r}, the edge the needle enters through "
                f"(entry.start_mm = {list(s.entry.start_mm)}): the entry face must be free"
            )
    return out


def check_mesh_size(s: Scenario) -> list[str]:
    """The block's element count, bounded before a mesh is built."""
    size = np.asarray(s.tissue.size_mm)
    ms = s.mesh
    if ms.dimension == 3:
        return _check_mesh_size_3d(s)
    fine = ms.corridor_element_size_mm if ms.corridor_half_width_mm > 0 else ms.element_size_mm
    width = min(2.0 * ms.corridor_half_width_mm, float(size[0]))
    columns = width / fine + max(float(size[0]) - width, 0.0) / ms.element_size_mm
    elements = 2.0 * columns * float(size[1]) / min(fine, ms.element_size_mm)
    if elements > MAX_ELEMENTS:
        return [
            f"the tissue mesh would have about {elements:.3g} elements (tissue.size_mm "
            f"{size[:2].tolist()} mm, mesh.element_size_mm {ms.element_size_mm:g}, "
            f"corridor {ms.corridor_element_size_mm:g} mm), more than {MAX_ELEMENTS:g}: "
            "coarsen the mesh or shrink the tissue"
        ]
    return []


def _check_mesh_size_3d(s: Scenario) -> list[str]:
    """The 3D block's tetrahedra, estimated: six per cell of the tensor grid, or for gmsh's
    tube about six per cube of the local size, doubled for the growth between the sizes."""
    size = np.asarray(s.tissue.size_mm, dtype=np.float64)
    ms = s.mesh
    h, fine, r = ms.element_size_mm, ms.corridor_element_size_mm, ms.corridor_half_width_mm
    if r <= 0:
        fine = h
    if ms.mesher == "structured":
        band = min(2.0 * r, float(size[0])), min(2.0 * r, float(size[2]))
        nx = band[0] / fine + (size[0] - band[0]) / h
        nz = band[1] / fine + (size[2] - band[1]) / h
        elements = 6.0 * nx * nz * size[1] / min(h, 2.0 * fine)
    else:
        tube = np.pi * r**2 * size[1]
        elements = 12.0 * (tube / fine**3 + float(size.prod()) / h**3)
    if elements > MAX_ELEMENTS_3D:
        return [
            f"the 3D tissue mesh would have about {elements:.3g} tetrahedra (tissue.size_mm "
            f"{size.tolist()} mm, mesh.element_size_mm {h:g}, corridor {fine:g} mm of radius "
            f"{r:g} mm), more than {MAX_ELEMENTS_3D:g}, whose factorisation would not fit: "
            "coarsen the mesh, narrow the corridor or shrink the tissue"
        ]
    return []


def check_constraint_spacing(s: Scenario) -> list[str]:
    """The constraint points no denser than the structured mesh's nodes along the needle.

    Denser points make the contact problem degenerate.
    """
    ms = s.mesh
    corr = ms.corridor_element_size_mm if ms.corridor_half_width_mm > 0 else ms.element_size_mm
    along = (
        max(corr, min(ms.element_size_mm, 2.0 * corr))
        if ms.corridor_half_width_mm > 0
        else ms.element_size_mm
    )
    if ms.dimension == 3 and ms.mesher == "gmsh":
        along = corr  # gmsh's tube is graded in every direction
    nodes = along / ms.order
    if s.interaction.constraint_spacing_mm < 0.5 * nodes - 1e-12:
        return [
            f"interaction.constraint_spacing_mm = {s.interaction.constraint_spacing_mm:g} is "
            f"not allowed with this mesh: it must be >= {0.5 * nodes:g} mm, half the "
            f"{nodes:g} mm between the mesh's nodes along the needle (P{ms.order} elements "
            f"of {along:g} mm); refine the corridor or space the points wider"
        ]
    return []


def check_straight_needle_reach(s: Scenario) -> list[str]:
    """A straight needle (curvature 0) reaches only targets on its insertion line."""
    if s.needle.curvature_per_mm != 0.0:
        return []
    start = np.asarray(s.entry.start_mm)
    direction = np.asarray(s.entry.direction)
    rel = np.asarray(s.target.position_mm) - start
    lateral = float(np.linalg.norm(rel - (rel @ direction) * direction))
    if lateral > s.tolerance_mm:
        return [
            f"needle.curvature_per_mm = 0 (a straight needle) cannot reach target "
            f"{s.target.name!r}, {lateral:.3g} mm off the insertion line "
            f"(tolerance {s.tolerance_mm:g} mm): a curved needle (> 0) is required"
        ]
    return []
