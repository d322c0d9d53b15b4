"""Physics of the needle-tissue interaction model on a small block (fast meshes)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from needlesteer.tissue.model import (
    InteractionParameters,
    MeshSettings,
    TissueModel,
    Trajectory,
    run,
    tip_arc_for_base,
)
from needlesteer.tissue.path import NeedlePath

ENTRY = np.array([20.0, 0.0])
# beside the shaft at 2, 6 and 15 mm; its mirror image; ahead of the tip; far away
MARKERS = np.array(
    [
        [22.0, 20.0, 0.0],
        [26.0, 20.0, 0.0],
        [35.0, 20.0, 0.0],
        [18.0, 20.0, 0.0],
        [20.0, 40.0, 0.0],
        [3.0, 50.0, 0.0],
    ]
)
NAMES = ("near", "mid", "far", "mirror", "ahead", "corner")
MESH = MeshSettings(element_size_mm=2.0, corridor_half_width_mm=4.0, corridor_element_size_mm=1.0)
T_ENTRY = np.array(
    [[0.0, -1.0, 0.0, 20.0], [0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)  # body z = +y, body y = -x


def _model(inter: InteractionParameters | None = None, E: float = 30.0) -> TissueModel:
    return TissueModel(
        (40.0, 60.0),
        E,
        0.45,
        "strain",
        NAMES,
        MARKERS,
        ENTRY,
        np.array([0.0, 1.0]),
        inter or InteractionParameters(),
        MESH,
    )


def _straight_path(depth: float = 60.0) -> NeedlePath:
    return NeedlePath.from_plan(T_ENTRY, np.zeros(1), np.array([depth]), 0.0)


def _insert(
    model: TissueModel, depth: float, pause_s: float = 0.0, back_to: float | None = None
) -> Trajectory:
    t = np.arange(0.0, depth / 5.0 + 1e-9, 1 / 12)
    base = 5.0 * t
    if pause_s:
        tp = t[-1] + np.arange(0.5, pause_s + 1e-9, 0.5)
        t, base = np.concatenate([t, tp]), np.concatenate([base, np.full(len(tp), depth)])
    if back_to is not None:
        tr = t[-1] + np.arange(1 / 12, (depth - back_to) / 5.0 + 1e-9, 1 / 12)
        t = np.concatenate([t, tr])
        base = np.concatenate([base, depth - 5.0 * (tr - tr[0] + 1 / 12)])
        base[-1] = back_to
    return run(model, _straight_path(), t, base)


@pytest.fixture(scope="module")
def inserted() -> tuple[TissueModel, Trajectory]:
    model = _model()
    return model, _insert(model, 35.0)


def _disp(model: TissueModel, traj: Trajectory) -> np.ndarray:
    return traj.markers_mm[:, :, :2] - model.markers_mm[None, :, :2]


def test_displacement_decays_with_distance_from_the_needle(
    inserted: tuple[TissueModel, Trajectory],
) -> None:
    model, traj = inserted
    u = np.linalg.norm(_disp(model, traj)[-1], axis=1)
    near, mid, far, corner = u[0], u[1], u[2], u[5]
    assert near > mid > far > corner
    assert near > 0.1  # a real drag, mm


def test_beside_the_shaft_markers_move_in_the_insertion_direction(
    inserted: tuple[TissueModel, Trajectory],
) -> None:
    model, traj = inserted
    d = _disp(model, traj)[-1]
    assert d[0, 1] > 0 and d[1, 1] > 0 and abs(d[0, 0]) < d[0, 1]


def test_the_marker_ahead_of_the_tip_is_pushed_ahead(
    inserted: tuple[TissueModel, Trajectory],
) -> None:
    model, traj = inserted
    d = _disp(model, traj)
    ahead = d[:, 4, 1]
    assert ahead[-1] > 0.05
    # it moves more as the tip comes closer
    assert ahead[len(ahead) // 2] < ahead[-1]


def test_insertion_along_a_symmetry_line_gives_a_symmetric_field(
    inserted: tuple[TissueModel, Trajectory],
) -> None:
    model, traj = inserted
    d = _disp(model, traj)[-1]
    scale = np.abs(d).max()
    assert d[0, 0] == pytest.approx(-d[3, 0], abs=1e-6 * scale)
    assert d[0, 1] == pytest.approx(d[3, 1], abs=1e-6 * scale)
    assert abs(d[4, 0]) < 1e-6 * scale  # on the line itself: no sideways motion


def test_pure_force_loading_scales_with_force_and_inversely_with_modulus() -> None:
    """Every point slipping (no static hold) at the kinetic friction, no cutting force and no
    puncture: the loads are forces only, and the tissue lags the needle everywhere."""
    base = InteractionParameters(
        friction_static_n_per_mm=0.0,
        friction_kinetic_n_per_mm=0.01,
        cutting_force_n=0.0,
        puncture_force_n=0.0,
        axial_loss=0.0,
        capture_deformed=False,
    )
    ref = _model(base)
    u1 = _disp(ref, _insert(ref, 20.0))[-1]
    doubled = replace(base, friction_kinetic_n_per_mm=0.02)
    m2 = _model(doubled)
    t2 = _insert(m2, 20.0)
    assert not t2.final.stick.any()  # every point slips
    u2 = _disp(m2, t2)[-1]
    stiff = _model(base, E=60.0)
    u3 = _disp(stiff, _insert(stiff, 20.0))[-1]
    scale = np.abs(u1).max()
    np.testing.assert_allclose(u2, 2.0 * u1, atol=1e-8 * scale)
    np.testing.assert_allclose(u3, 0.5 * u1, atol=1e-8 * scale)


def test_full_retraction_without_friction_returns_the_tissue_to_rest() -> None:
    inter = InteractionParameters(
        friction_static_n_per_mm=0.0,
        friction_kinetic_n_per_mm=0.0,
        puncture_force_n=0.0,
        axial_loss=0.0,
    )
    model = _model(inter)
    traj = _insert(model, 25.0, back_to=0.0)
    d = _disp(model, traj)
    assert np.abs(d).max() > 0.01  # the cutting force moved the tissue on the way in
    np.testing.assert_allclose(d[-1], 0.0, atol=1e-10)
    assert len(traj.final.points_s) == 0


def test_markers_relax_toward_rest_during_a_pause() -> None:
    model = _model()
    traj = _insert(model, 25.0, pause_s=10.0)
    u = np.linalg.norm(_disp(model, traj)[:, 0], axis=1)
    n_motion = int(np.ceil(25.0 / 5.0 * 12)) + 1
    pause = u[n_motion - 1 :]
    assert pause[-1] < 0.9 * pause[0]
    assert np.all(np.diff(pause) <= 1e-12)  # monotone toward rest
    assert pause[-1] > 0  # friction still holds some of it


def test_base_travel_is_not_tip_travel() -> None:
    model = _model()
    b_p = model.puncture_base_mm
    assert b_p == pytest.approx(
        model.interaction.puncture_force_n / model.indent_stiffness_n_per_mm
    )
    assert b_p > 0
    assert tip_arc_for_base(model, 0.5 * b_p) == 0.0
    alpha = model.interaction.axial_loss
    assert tip_arc_for_base(model, 100.0) == pytest.approx((100.0 - b_p) * (1 - alpha))
    traj = _insert(model, 10.0)
    assert traj.final.tip_arc_mm == pytest.approx(tip_arc_for_base(model, 10.0))
    # before the puncture the surface is pushed in: the marker ahead moves, no point is cut
    first = int(np.argmax(traj.tip_arc_mm > 0))
    assert first > 0 and traj.markers_mm[first - 1, 4, 1] > MARKERS[4, 1]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_real_time_steps_equal_the_full_lagrange_solve(seed: int) -> None:
    """Random curved plans and depths, every step solved both ways (condensed vs full KKT)."""
    rng = np.random.default_rng(seed)
    rot = rng.uniform(-np.pi, np.pi, 3)
    lens = np.array([10.0, 10.0, 10.0])
    path = NeedlePath.from_plan(T_ENTRY, rot, lens, 1 / 150)
    depth = float(rng.uniform(12.0, 28.0))
    t = np.append(np.arange(0.0, depth / 5.0, 1 / 12), [depth / 5.0, depth / 5.0 + 2.0])
    base = np.minimum(5.0 * t, depth)
    fast, slow = _model(), _model()
    a, b = run(fast, path, t, base), run(slow, path, t, base, solver="reference")
    scale = np.abs(a.markers_mm - fast.markers_mm[None]).max()
    assert scale > 0.01
    np.testing.assert_allclose(a.markers_mm, b.markers_mm, rtol=0, atol=1e-8 * scale)
    np.testing.assert_array_equal(a.final.stick, b.final.stick)
    np.testing.assert_allclose(a.final.tangential_n, b.final.tangential_n, rtol=1e-8, atol=1e-10)


def test_a_stiff_region_deforms_less() -> None:
    """The right of the needle made 10x stiffer: it shears less than the soft left."""
    from needlesteer.scenario import Region

    stiff = TissueModel(
        (40.0, 60.0),
        30.0,
        0.45,
        "strain",
        NAMES,
        MARKERS,
        ENTRY,
        np.array([0.0, 1.0]),
        InteractionParameters(),
        MESH,
        regions=(Region("layer", "box", 300.0, min_mm=(21.0, 0.0), max_mm=(40.0, 60.0)),),
    )
    assert (stiff.modulus_factor > 1).sum() > 20 and (stiff.modulus_factor == 1).sum() > 100
    u = np.linalg.norm(_disp(stiff, _insert(stiff, 30.0))[-1], axis=1)
    near_right, mirror_left = u[0], u[3]
    assert near_right < 0.8 * mirror_left


def test_a_saved_model_reloads_without_solving(tmp_path: Path) -> None:
    first = _model()
    a = _insert(first, 20.0)
    first.save(tmp_path / "cache")
    second = _model()
    solves_at_build = second.compliance.n_solves
    assert second.load(tmp_path / "cache")
    b = _insert(second, 20.0)
    assert second.compliance.n_solves == solves_at_build  # every column came from the file
    np.testing.assert_allclose(b.markers_mm, a.markers_mm, atol=1e-12)
    other = _model(E=60.0)
    assert not other.load(tmp_path / "cache")  # another tissue: none of its own there
    assert not other.load(tmp_path / "absent")


def _insert_and_back(model: TissueModel, depth: float, back_to: float) -> list:
    """States of a straight insertion to ``depth`` and a retraction to ``back_to``."""
    from needlesteer.tissue.model import initial_state, step

    path = _straight_path()
    state = initial_state(model)
    states = []
    bases = np.concatenate(
        [
            np.arange(5 / 12, depth + 1e-9, 5 / 12),
            np.arange(depth - 5 / 12, back_to - 1e-9, -5 / 12),
            [back_to],
        ]
    )
    for b in bases:
        state = step(model, path, state, float(b), 1 / 12)
        states.append(state)
    return states


def test_friction_holds_within_its_limit_and_reverses_on_retraction() -> None:
    inter = InteractionParameters(friction_static_n_per_mm=0.03, friction_kinetic_n_per_mm=0.02)
    model = _model(inter)
    states = _insert_and_back(model, 25.0, 0.0)
    limit = inter.friction_static_n_per_mm * inter.constraint_spacing_mm
    n_in = round(25.0 / (5 / 12))
    for st in states:
        assert np.all(np.abs(st.tangential_n) <= limit * (1 + 1e-3))
    inserting = states[n_in - 1]
    assert np.mean(inserting.tangential_n) > 0  # the needle drags the tissue inward
    retracting = states[n_in + 10]
    assert np.mean(retracting.tangential_n) < 0  # and outward when it comes back
    assert len(states[-1].points_s) == 0  # all released once the needle is out
    assert np.all(states[-1].points_s >= 0)


def test_points_stick_again_when_the_base_starts_after_a_pause() -> None:
    from needlesteer.tissue.model import initial_state, step

    model = _model()
    path = _straight_path()
    state = initial_state(model)
    for b in np.arange(5 / 12, 15.0 + 1e-9, 5 / 12):
        state = step(model, path, state, float(b), 1 / 12)
    for _ in range(6):  # a 3 s pause: the interface relaxes, points go force-controlled
        state = step(model, path, state, state.base_mm, 0.5)
    assert not state.stick.any()
    # the relaxed interface holds the tissue below the limit: a small restart sticks it to the
    # needle again (a larger one, 0.4 mm a camera frame, drags it slipping)
    start = step(model, path, state, state.base_mm + 1e-4, 1e-5)
    assert start.stick.sum() > len(start.stick) // 2
    state = step(model, path, state, state.base_mm + 5 / 12, 1 / 12)
    assert not state.stick[:-2].any()
    assert np.all(
        np.abs(state.tangential_n)
        <= model.interaction.friction_static_n_per_mm
        * model.interaction.constraint_spacing_mm
        * (1 + 1e-3)
    )


def test_projection_onto_the_path_stays_on_it() -> None:
    path = _straight_path(20.0)
    s = path.project(np.array([[20.0, -30.0], [20.0, 500.0]]), np.array([0.5, 24.0]))
    assert s[0] == pytest.approx(0.0) and s[1] == pytest.approx(path.s_mm[-1])


def test_at_rest_the_interface_holds_the_tissue_one_way_without_chatter() -> None:
    # the cutting force goes when the base stops; the tissue springs back toward the entry
    # and friction holds it forward: every point that carries force pulls the same way
    # (an active set that switched points one by one left neighbours pulling at opposite
    # limits, +-0.026 N, on this mesh and path)
    from needlesteer.scenario import load_scenario
    from needlesteer.tissue.model import initial_state, step

    s = load_scenario("paper-phantom")
    s = replace(
        s,
        mesh=MeshSettings(
            element_size_mm=4.0, corridor_half_width_mm=4.0, corridor_element_size_mm=1.0
        ),
    )
    model = TissueModel.from_scenario(s)
    rot = np.diff(np.radians([0.20, 178.86, -0.24]), prepend=0.0)
    path = NeedlePath.from_plan(
        s.entry.pose(), rot, np.array([20.0, 15.0, 12.0]), s.needle.curvature_per_mm
    )
    state = initial_state(model)
    for b in np.arange(0.2, 19.0 + 1e-9, 0.2):
        state = step(model, path, state, float(b))
    state = step(model, path, state, state.base_mm)
    forces = state.tangential_n
    held = np.abs(forces) > 1e-6
    assert held.sum() > 10
    assert np.all(forces[held] > 0), forces


@pytest.mark.slow
def test_the_final_state_is_continuous_in_the_tip_travel() -> None:
    """No jump when the tip reaches the next constraint point: its contact grows in."""
    from needlesteer.tissue.model import initial_state, step

    h = InteractionParameters().constraint_spacing_mm
    finals = []
    # tip ends from 0.3 to 0.7 spacings past a point's station: the point is born inside
    for end in 24.5 * h + np.linspace(-0.2, 0.2, 17) * h:
        model = _model()
        path = _straight_path()
        state = initial_state(model)
        b_end = end / (1 - model.interaction.axial_loss) + model.puncture_base_mm
        # the same number of steps for every end: the step grid moves with it, smoothly
        for b in np.linspace(0.0, b_end, 61)[1:]:
            state = step(model, path, state, float(b), 1 / 12)
        state = step(model, path, state, state.base_mm, 3.0)  # the rest: relaxation
        finals.append(state.markers_mm[:, :2])
    jumps = np.abs(np.diff(np.asarray(finals), axis=0)).max(axis=(1, 2))
    assert jumps.max() <= 4.0 * np.median(jumps) + 1e-6, jumps


def test_at_rest_the_tip_holds_the_tissue_ahead_of_it() -> None:
    """The cutting stops with the base, but the tissue ahead cannot pass through the tip."""
    from needlesteer.tissue.model import initial_state, step

    model = _model()
    path = _straight_path()
    state = initial_state(model)
    for b in np.arange(5 / 12, 35.0 + 1e-9, 5 / 12):
        state = step(model, path, state, float(b), 1 / 12)
    ahead = NAMES.index("ahead")
    pushed = state.markers_mm[ahead, 1] - MARKERS[ahead, 1]
    rest = step(model, path, state, state.base_mm, 1e-6)
    # the tip's hold is a contact force between 0 and the cutting force
    assert 0.0 < rest.pause_tip_n <= model.interaction.cutting_force_n + 1e-9
    held = rest.markers_mm[ahead, 1] - MARKERS[ahead, 1]
    assert 0.6 * pushed < held < pushed  # springs back a little, held by the tip
    later = rest
    for _ in range(6):  # and relaxes with the interface during the pause
        later = step(model, path, later, later.base_mm, 0.5)
    assert later.markers_mm[ahead, 1] - MARKERS[ahead, 1] < held


def test_a_model_shared_with_another_of_the_same_tissue_steps_the_same() -> None:
    """New markers in the same tissue reuse the factorisation and the compliance cache;
    the steps are those of a model built from nothing. Another modulus is not shared."""
    first = _model()
    _insert(first, 40.0)  # fills the cache along the way
    markers = np.array([[21.5, 30.0, 0.0], [20.0, 58.0, 0.0]])

    def build(E: float = 30.0, share: TissueModel | None = None) -> TissueModel:
        return TissueModel(
            (40.0, 60.0),
            E,
            0.45,
            "strain",
            ("a", "b"),
            markers,
            ENTRY,
            np.array([0.0, 1.0]),
            InteractionParameters(),
            MESH,
            share=share,
        )

    shared, alone = build(share=first), build()
    assert shared.elastic is first.elastic and shared.compliance is first.compliance
    assert alone.compliance is not first.compliance
    a, b = _insert(shared, 55.0), _insert(alone, 55.0)
    assert np.abs(a.markers_mm[-1, 0] - markers[0]).max() > 0.2  # the markers moved
    np.testing.assert_allclose(a.markers_mm, b.markers_mm, atol=1e-9)
    assert build(E=40.0, share=first).elastic is not first.elastic
