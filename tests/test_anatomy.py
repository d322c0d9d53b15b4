"""Structures of real shape: exact clearances against brute force, the fields' stated bounds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from needlesteer.anatomy import Tube, polyline_clearance, prefix_distances
from needlesteer.anatomy.field import DistanceField
from needlesteer.anatomy.images import LabelStructure
from needlesteer.anatomy.moving import (
    moved,
    moving_polyline_clearance,
    moving_prefix_distances,
    tracking_points,
)
from needlesteer.anatomy.surface import Surface, point_triangle_distances
from needlesteer.anatomy.tube import chord_cone_distance, point_cone_distance


def _golden(f, lo: float, hi: float, iterations: int = 200) -> float:
    """The least value of a convex function of one variable on [lo, hi]."""
    g = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(iterations):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if f(a) < f(b):
            hi = b
        else:
            lo = a
    return float(f(0.5 * (lo + hi)))


def _brute_chord_cone(p0, p1, c0, c1, r0, r1) -> float:
    """min over t of (distance from the ball centre c(t) to the chord) - r(t): convex in t,
    searched on a grid of 201 and then by golden sections about the best."""

    def psi(t: float) -> float:
        c = c0 + t * (c1 - c0)
        ab = p1 - p0
        den = ab @ ab
        s = np.clip((c - p0) @ ab / den, 0.0, 1.0) if den > 0 else 0.0
        return float(np.linalg.norm(p0 + s * ab - c) - (r0 + t * (r1 - r0)))

    ts = np.linspace(0.0, 1.0, 201)
    values = [psi(t) for t in ts]
    i = int(np.argmin(values))
    best = _golden(psi, ts[max(i - 1, 0)], ts[min(i + 1, 200)])
    return min(best, min(values))


def test_chord_cone_distance_is_exact_against_brute_force():
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(1500):
        scale = rng.choice([0.1, 1.0, 10.0])
        p0, p1, c0, c1 = rng.normal(size=(4, 3)) * scale
        if k % 7 == 0:
            p1 = p0.copy()  # a needle resting: its chord is a point
        if k % 11 == 0:
            p1 = p0 + 0.3 * (c1 - c0)  # parallel to the cone's axis
        r0, r1 = rng.uniform(0.0, 2.0, 2) * scale
        exact = float(chord_cone_distance(p0, p1, c0, c1, r0, r1))
        worst = max(worst, abs(exact - _brute_chord_cone(p0, p1, c0, c1, r0, r1)))
    assert worst < 1e-9


def test_point_cone_distance_of_a_cylinder_and_a_ball():
    # a cylinder of radius 1 along x: 2 mm from a point 3 mm off the axis, -1 on the axis
    d = point_cone_distance([[5.0, 3.0, 0.0], [5.0, 0.0, 0.0]], [0, 0, 0], [10, 0, 0], 1.0, 1.0)
    assert d.tolist() == [2.0, -1.0]
    # one ball holds the other: the larger one's distance
    assert float(point_cone_distance([0.0, 0.0, 9.0], [0, 0, 0], [0, 0, 0.5], 4.0, 1.0)) == 5.0


def test_tube_is_the_least_of_its_cones_and_prefix_distances_run_down():
    rng = np.random.default_rng(3)
    centre = np.cumsum(rng.normal(size=(6, 3)), axis=0) * 5.0
    tube = Tube("v", centre, rng.uniform(0.5, 2.0, 6))
    a, b = rng.normal(size=(50, 3)) * 10.0, rng.normal(size=(50, 3)) * 10.0
    each = np.array(
        [
            chord_cone_distance(
                a, b, centre[i], centre[i + 1], tube.radii_mm[i], tube.radii_mm[i + 1]
            )
            for i in range(5)
        ]
    )
    np.testing.assert_array_equal(tube.chord_distances(a, b), each.min(axis=0))
    line = np.cumsum(rng.normal(size=(2, 30, 3)), axis=1)
    d = prefix_distances([tube], line)[..., 0]
    assert d.shape == (2, 30)
    assert (np.diff(d, axis=1) <= 0.0).all()
    np.testing.assert_allclose(d[:, -1], [polyline_clearance(tube, p) for p in line], atol=1e-12)


def _random_label(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A union of random balls on a grid of random spacing, rotated: mask and transform."""
    shape = (30, 26, 22)
    spacing = rng.uniform(0.4, 1.2, 3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    affine = np.eye(4)
    affine[:3, :3] = q * spacing
    affine[:3, 3] = rng.normal(size=3) * 20.0
    ijk = np.indices(shape).reshape(3, -1).T
    world = ijk @ affine[:3, :3].T + affine[:3, 3]
    mask = np.zeros(len(ijk), dtype=bool)
    for _ in range(3):
        c = world[rng.integers(len(world))]
        mask |= np.linalg.norm(world - c, axis=1) < rng.uniform(2.0, 6.0)
    return mask.reshape(shape), affine


def test_label_field_is_within_its_bound_of_the_distance_to_the_labelled_voxels():
    rng = np.random.default_rng(11)
    for _ in range(4):
        mask, affine = _random_label(rng)
        field = DistanceField.from_mask(mask, affine)
        centres = np.argwhere(mask) @ affine[:3, :3].T + affine[:3, 3]
        tree = cKDTree(centres)
        # points over the grid and a few voxels beyond it
        ijk = rng.uniform(-3.0, np.array(mask.shape) + 2.0, size=(4000, 3))
        x = ijk @ affine[:3, :3].T + affine[:3, 3]
        g = tree.query(x)[0] - field.offset_mm
        f = field.at(x)
        # never farther than the reference by more than the bound
        assert (f <= g + field.bound_mm + 1e-6).all()
        # and within it where the cell's corners are all outside the label
        ijk = (x - affine[:3, 3]) @ np.linalg.inv(affine[:3, :3]).T
        base = np.floor(ijk).astype(int)
        inside_grid = ((base >= 0) & (base + 1 < np.array(mask.shape))).all(axis=1)
        clear = inside_grid.copy()
        for corner in np.indices((2, 2, 2)).reshape(3, -1).T:
            idx = np.clip(base + corner, 0, np.array(mask.shape) - 1)
            clear &= ~mask[idx[:, 0], idx[:, 1], idx[:, 2]]
        assert clear.sum() > 1000
        assert (np.abs(f - g)[clear] <= field.bound_mm + 1e-6).all()
        # off the grid a lower bound
        assert (f[~inside_grid] <= g[~inside_grid] + field.bound_mm + 1e-6).all()


def test_polyline_clearance_of_a_label_bounds_the_distance_from_below():
    rng = np.random.default_rng(5)
    mask, affine = _random_label(rng)
    structure = LabelStructure("l", DistanceField.from_mask(mask, affine), "test")
    centres = np.argwhere(mask) @ affine[:3, :3].T + affine[:3, 3]
    tree = cKDTree(centres)
    for _ in range(20):
        line = centres.mean(axis=0) + np.cumsum(rng.normal(size=(12, 3)), axis=0) * 3.0
        dense = np.concatenate([np.linspace(a, b, 200) for a, b in itertools.pairwise(line)])
        exact = tree.query(dense)[0].min() - structure.field.offset_mm
        got = polyline_clearance(structure, line)
        assert got <= exact + 1e-9
        if exact > 0.0:
            allowed = 2.0 * structure.bound_mm + 0.5 * structure.resolution_mm + 1e-6
            assert exact - got <= allowed


def _surface(rng: np.random.Generator) -> tuple[Surface, trimesh.Trimesh, np.ndarray]:
    """A random ellipsoid's polyhedron, and the transform of the unit ball to the ellipsoid."""
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    scale = np.diag([*rng.uniform(3.0, 9.0, 3), 1.0])
    mesh.apply_transform(scale)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = q, rng.normal(size=3) * 5.0
    mesh.apply_transform(t)
    surface = Surface("s", np.asarray(mesh.vertices), np.asarray(mesh.faces), spacing_mm=0.4)
    return surface, mesh, t @ scale


def test_surface_distances_are_exact_within_their_reach_and_lower_bounds_beyond():
    rng = np.random.default_rng(2)
    for _ in range(3):
        surface, mesh, ball_to_world = _surface(rng)
        tri = mesh.vertices[mesh.faces]
        x = mesh.bounds[0] - 6.0 + rng.uniform(size=(600, 3)) * (mesh.extents + 12.0)
        brute = np.array(
            [point_triangle_distances(p, tri[:, 0], tri[:, 1], tri[:, 2]).min() for p in x]
        )
        got = surface.exact_distances(x)
        near = brute <= surface.exact_within_mm
        assert near.sum() > 50 and (~near).sum() > 50
        np.testing.assert_allclose(got[near], brute[near], rtol=0, atol=1e-9)
        assert (got[~near] <= brute[~near] + 1e-9).all()
        assert (got[~near] >= surface.exact_within_mm - 1e-9).all()
        # the planner's field: within half a cell's diagonal where the distance is in reach
        f = surface.point_distances(x)
        assert (np.abs(f - brute)[near] <= surface.bound_mm + 1e-6).all()
        # inside: as the ellipsoid says, away from the polyhedron's faces (it is inscribed)
        unit = (x - ball_to_world[:3, 3]) @ np.linalg.inv(ball_to_world[:3, :3]).T
        far = brute > 0.3
        inside = np.linalg.norm(unit, axis=1) < 1.0
        np.testing.assert_array_equal(surface.contains(x[far]), inside[far])


@pytest.mark.parametrize("offset", [0.0, 0.25])
def test_point_triangle_distance_against_dense_sampling(offset):
    rng = np.random.default_rng(9)
    a, b, c = rng.normal(size=(3, 3))
    u, v = np.meshgrid(np.linspace(0, 1, 301), np.linspace(0, 1, 301))
    keep = u + v <= 1.0
    pts = a + u[keep, None] * (b - a) + v[keep, None] * (c - a)
    for x in rng.normal(size=(20, 3)) * 2.0 + offset:
        exact = float(point_triangle_distances(x, a, b, c))
        sampled = float(np.linalg.norm(pts - x, axis=1).min())
        assert exact <= sampled + 1e-12
        assert sampled - exact < 2e-2  # the sampling's own spacing


def _moving_case(rng: np.random.Generator):
    """Three needles of 60 samples past a tube, and a tube's and a label's tracking points
    wandering along them."""
    tube = Tube("v", np.array([[0.0, -10, 0], [0, 0, 1], [2, 10, 0]]), np.array([1.0, 1.5, 1.0]))
    p = np.cumsum(rng.normal(size=(3, 60, 3)) * 0.7, axis=1) + np.array([-6.0, 0.0, 0.0])
    p[:, :, 0] += np.linspace(0.0, 12.0, 60)
    walk = np.cumsum(rng.normal(size=(3, 60, 8, 3)) * 0.05, axis=1)  # 8: a label's box
    mask = np.zeros((30, 30, 30), dtype=bool)
    mask[10:14, 12:15, 13:17] = True
    label = LabelStructure("l", DistanceField.from_mask(mask, np.eye(4)), "test")
    return tube, label, p, walk


def test_moving_distances_are_the_direct_minimum_over_every_earlier_chord():
    tube, label, p, walk = _moving_case(np.random.default_rng(4))
    tracks = tracking_points(tube)[None, None] + walk[:, :, :3]
    got = moving_prefix_distances(tube, p, tracks)
    shifted = p + np.array([10.0, 14.0, 14.0])
    label_tracks = tracking_points(label)[None, None] + walk  # its box's 8 corners
    got_label = moving_prefix_distances(label, shifted, label_tracks)
    for u in range(3):
        for j in range(60):
            a = np.concatenate([p[u, :1], p[u, :j]])
            direct = moved(tube, tracks[u, j]).chord_distances(a, p[u, : j + 1]).min()
            assert got[u, j] == pytest.approx(direct, abs=1e-12)
            at_j = moved(label, label_tracks[u, j]).point_distances(shifted[u, : j + 1]).min()
            assert got_label[u, j] == pytest.approx(at_j, abs=1e-12)


def test_a_long_tubes_moving_distances_keep_only_cones_that_can_be_nearest():
    """A vessel of many cones: each pair's cones are pruned by their distance at rest,
    and the result is still the direct minimum over every cone, to the bit."""
    rng = np.random.default_rng(11)
    s = np.linspace(0.0, 1.0, 25)
    line = np.stack([30.0 * s, 6.0 * np.sin(6.0 * s), 4.0 * np.cos(5.0 * s)], axis=1)
    tube = Tube("v", line, 0.8 + 0.4 * s)
    p = np.cumsum(rng.normal(size=(2, 40, 3)) * 0.5, axis=1) + np.array([0.0, 3.0, 0.0])
    p[:, :, 0] += np.linspace(0.0, 30.0, 40)
    tracks = line[None, None] + np.cumsum(rng.normal(size=(2, 40, 25, 3)) * 0.04, axis=1)
    got = moving_prefix_distances(tube, p, tracks)
    for u in range(2):
        for j in range(40):
            a = np.concatenate([p[u, :1], p[u, :j]])
            direct = moved(tube, tracks[u, j]).chord_distances(a, p[u, : j + 1]).min()
            assert got[u, j] == direct
    one = Tube("b", line[:1], np.array([1.0]))  # one ball: a cone of equal ends
    got_one = moving_prefix_distances(one, p, tracks[:, :, :1])
    a = np.concatenate([p[0, :1], p[0, :-1]])
    assert got_one[0, -1] == pytest.approx(
        moved(one, tracks[0, -1, :1]).chord_distances(a, p[0]).min(), abs=1e-12
    )


def test_moving_clearance_is_the_least_over_the_samples_less_the_motion_between_them():
    tube, label, p, walk = _moving_case(np.random.default_rng(8))
    for s, points, track in (
        (tube, p[0], tracking_points(tube)[None] + walk[0, :, :3]),
        (label, p[0] + (10.0, 14.0, 14.0), tracking_points(label)[None] + walk[0]),
    ):
        step = np.zeros(60)
        step[:-1] = np.linalg.norm(np.diff(track, axis=0), axis=-1).max(axis=-1)
        direct = min(
            polyline_clearance(moved(s, track[j]), points[: j + 1]) - step[j] for j in range(60)
        )
        assert moving_polyline_clearance(s, points, track) == pytest.approx(direct, abs=1e-12)
    # a structure that does not move: the still clearance
    still = np.broadcast_to(tracking_points(tube), (60, 3, 3))
    assert moving_polyline_clearance(tube, p[0], still) == pytest.approx(
        polyline_clearance(tube, p[0]), abs=1e-12
    )


def test_a_label_deforms_with_its_box_and_a_translation_is_exact():
    mask = np.zeros((30, 30, 30), dtype=bool)
    mask[10:14, 12:15, 13:17] = True
    label = LabelStructure("l", DistanceField.from_mask(mask, np.eye(4)), "test")
    rest = tracking_points(label)
    np.testing.assert_allclose(rest[0], [10 - 2.0, 12 - 2.0, 13 - 2.0])  # the box: extent + 2
    np.testing.assert_allclose(rest[7], [13 + 2.0, 14 + 2.0, 16 + 2.0])
    x = np.random.default_rng(1).uniform(0.0, 29.0, size=(500, 3))
    shift = np.array([0.3, -0.2, 0.5])
    translated = moved(label, rest + shift)
    np.testing.assert_allclose(translated.point_distances(x), label.point_distances(x - shift))
    # a stretch along x: the displacement is trilinear between the corners
    stretch = rest.copy()
    stretch[4:, 0] += 1.0  # the corners at x max move by 1 mm
    bent = moved(label, stretch)
    mid = (rest[0] + rest[7]) / 2.0
    np.testing.assert_allclose(bent.displacement(mid[None])[0], [0.5, 0.0, 0.0])
    assert (np.abs(bent.displacement(x)) <= 1.0 + 1e-12).all()


def test_the_cone_problem_and_the_norms_are_the_stacked_numpy_forms_to_the_bit() -> None:
    """``_line_min`` picks among t = 0, 1 and the root as an argmin over the stacked three
    would, and ``norms3`` sums as ``np.linalg.norm``: the written-out forms change no bit."""
    from needlesteer.anatomy.tube import _dot, _line_min
    from needlesteer.clearance import norms3

    def stacked(e: np.ndarray, f: np.ndarray, dr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        big_f, g, big_e = _dot(f, f), _dot(e, f), _dot(e, e)
        steep = big_f > dr * dr
        safe = np.where(steep, big_f - dr * dr, 1.0)
        u = np.sign(dr) * np.abs(dr) * np.sqrt(np.maximum(big_e * big_f - g * g, 0.0) / safe)
        root = np.where(steep & (big_f > 0.0), (g + u) / np.where(big_f > 0.0, big_f, 1.0), 0.0)
        ts = np.stack([np.zeros_like(dr), np.ones_like(dr), np.clip(root, 0.0, 1.0)])
        values = np.linalg.norm(e[None] - ts[..., None] * f[None], axis=-1) - dr[None] * ts
        i = np.argmin(values, axis=0)[None]
        return np.take_along_axis(values, i, 0)[0], np.take_along_axis(ts, i, 0)[0]

    rng = np.random.default_rng(12)
    for n in (1, 9, 400):
        e, f, dr = 40 * rng.normal(size=(n, 3)), 8 * rng.normal(size=(n, 3)), rng.normal(size=n)
        f[::4], dr[::5] = 0.0, 0.0  # a ball; equal radii
        e[::3] = 0.4 * f[::3]  # on the axis
        for got, want in zip(_line_min(e, f, dr), stacked(e, f, dr), strict=True):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(norms3(e), np.linalg.norm(e, axis=-1))
    np.testing.assert_array_equal(norms3(np.ones((4, 2))), np.sqrt(2.0) * np.ones(4))
