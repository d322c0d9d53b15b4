"""The 3D tissue model: the same real-time step as in 2D on tetrahedra, checked against the
full sparse KKT solve, the mirror symmetry of a straight insertion, and the motion out of
the needle's plane that the 2D model cannot show."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.params import InteractionParameters, MeshSettings
from needlesteer.tissue.state import TissueState

SIZE = (20.0, 30.0, 16.0)
ENTRY = np.array([10.0, 0.0, 8.0])
#: needle frame at the entry: body z = world +y, body y = world -z (bevel 0 bends toward -z)
T_ENTRY = np.array([[1.0, 0, 0, 10], [0, 0, 1, 0], [0, -1, 0, 8], [0, 0, 0, 1]])


def _model(
    markers: np.ndarray, size: tuple[float, float, float] = SIZE, fine: float = 1.0
) -> TissueModel:
    """A coarse 3D model of the block ``size`` (x and z centred on the entry), fine near
    the needle; a weak interaction, so that the tissue's response stays small."""
    ms = MeshSettings(
        element_size_mm=4.0,
        corridor_half_width_mm=2.0,
        corridor_element_size_mm=fine,
        mesher="structured",
        dimension=3,
    )
    ip = InteractionParameters(
        friction_static_n_per_mm=0.004,
        friction_kinetic_n_per_mm=0.004,
        cutting_force_n=0.004,
        puncture_force_n=0.01,
    )
    names = tuple(f"m{i}" for i in range(len(markers)))
    return TissueModel(
        size, 30.0, 0.45, "strain", names, markers, ENTRY, np.array([0.0, 1.0, 0.0]), ip, ms
    )


def _insert(
    model: TissueModel,
    rotations: np.ndarray,
    lengths: np.ndarray,
    kappa: float,
    depth: float = 12.0,
    **kw: str,
) -> list[TissueState]:
    """Indent, insert ``depth`` mm, rest 2 s, retract 3 mm: every kind of step."""
    path = model.needle_path(T_ENTRY, rotations, lengths, kappa)
    state = model.initial_state()
    states = []
    b0 = model.puncture_base_mm
    schedule = [(b0 * 0.5, 0.0), *((b0 + b, 0.0) for b in np.arange(1.0, depth + 0.5, 1.0))]
    schedule += [(b0 + depth, 1.0), (b0 + depth, 1.0), (b0 + depth - 1.5, 0.0)]
    schedule += [(b0 + depth - 3.0, 0.0)]
    for base, dt in schedule:
        state = model.step(path, state, base, dt, **kw)  # type: ignore[arg-type]
        states.append(state)
    return states


def test_the_3d_real_time_step_equals_the_full_sparse_solve_on_an_out_of_plane_plan() -> None:
    markers = np.array([[11.0, 5.0, 9.0], [9.0, 8.0, 6.5], [10.5, 10.0, 8.0]])
    model = _model(markers, (20.0, 12.0, 16.0), 1.5)
    # bevel turned a quarter at 4 mm: the needle bends toward -z, then toward +x
    args = (np.array([0.0, np.pi / 2]), np.array([4.0, 6.0]), 0.03)
    fast = _insert(model, *args, depth=8.0)
    reference = _insert(model, *args, depth=8.0, solver="reference")
    scale = max(np.abs(s.markers_mm - markers).max() for s in fast)
    assert scale > 1e-3  # the tissue really moves
    for a, b in zip(fast, reference, strict=True):
        np.testing.assert_allclose(a.markers_mm, b.markers_mm, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(a.tangential_n, b.tangential_n, atol=1e-8)
        np.testing.assert_array_equal(a.stick, b.stick)
    assert len(fast[-5].points_s) >= 7 and fast[-1].tip_arc_mm < fast[-5].tip_arc_mm
    assert not fast[-5].stick.all()  # friction slips somewhere: the QP's both branches


def test_a_straight_insertion_on_the_symmetry_planes_gives_a_mirror_symmetric_field() -> None:
    # markers in mirror pairs about x = 10 and about z = 8
    base = np.array([[12.5, 6.0, 9.5], [11.0, 12.0, 10.5], [13.0, 18.0, 8.5]])
    mx, mz = base.copy(), base.copy()
    mx[:, 0] = 20.0 - mx[:, 0]
    mz[:, 2] = 16.0 - mz[:, 2]
    model = _model(np.vstack([base, mx, mz]))
    final = _insert(model, np.zeros(1), np.array([20.0]), 0.0)[-5]
    u = final.markers_mm - model.markers_mm
    ub, ux, uz = u[:3], u[3:6], u[6:]
    assert np.abs(ub).max() > 1e-3
    np.testing.assert_allclose(ux, ub * [-1.0, 1.0, 1.0], atol=1e-10)
    np.testing.assert_allclose(uz, ub * [1.0, 1.0, -1.0], atol=1e-10)


def test_the_tissue_moves_out_of_the_needle_plane_in_3d() -> None:
    markers = np.array([[10.0, 10.0, 10.0], [10.0, 10.0, 6.0]])  # above and below the needle
    model = _model(markers)
    straight = _insert(model, np.zeros(1), np.array([20.0]), 0.0)[-5]
    bent = _insert(model, np.zeros(1), np.array([20.0]), 0.03)[-5]  # bends toward -z
    u_straight = straight.markers_mm - markers
    u_bent = bent.markers_mm - markers
    # a straight needle pushes the two markers apart symmetrically in z ...
    assert u_straight[0, 2] == pytest.approx(-u_straight[1, 2], abs=1e-10)
    # ... a needle bending toward -z carries both toward -z: motion out of the plane z = 8
    assert u_bent[0, 2] - u_straight[0, 2] < -1e-3
    assert u_bent[1, 2] - u_straight[1, 2] < -1e-3


def _phantom_3d(folder: Path, mesher: str, corridor_mm: float, **changes: object) -> Path:
    """The paper's phantom as a coarse 3D scenario file, with a weak interaction: the 2D
    phantom's forces on single points of a coarse 3D mesh tear it (the loads are not yet
    spread over the needle's size)."""
    from needlesteer.scenario import load_scenario, scenario_to_dict

    table = scenario_to_dict(load_scenario("paper-phantom"))
    table["mesh"] = {
        **table["mesh"],
        "dimension": 3,
        "mesher": mesher,
        "element_size_mm": 20.0 if mesher == "structured" else 12.0,
        "corridor_half_width_mm": 2.0 if mesher == "structured" else 3.0,
        "corridor_element_size_mm": corridor_mm,
    }
    table["interaction"] = {
        **table["interaction"],
        "friction_static_n_per_mm": 0.004,
        "friction_kinetic_n_per_mm": 0.004,
        "cutting_force_n": 0.004,
        "puncture_force_n": 0.01,
    }
    for key, value in changes.items():
        section, field = key.split("__")
        table[section][field] = value
    source = folder / "phantom3d.toml"
    source.write_text(tomli_w.dumps(table))
    return source


def test_simulate_runs_a_3d_scenario_and_writes_its_tetrahedra_and_a_section(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import meshio

    from needlesteer.cli import main

    # the target off the needle's plane z = 5
    source = _phantom_3d(tmp_path, "structured", 2.0, target__position_mm=[53.0, 12.0, 6.0])
    out = tmp_path / "out"
    args = ["simulate", str(source), "--bevel-deg", "0,90", "--lengths-mm", "5,5"]
    code = main([*args, "--no-cache", "--out", str(out), "--format", "json"])
    assert code == 0
    content = json.loads(capsys.readouterr().out)
    field = meshio.read(out / "field.vtu")
    assert [c.type for c in field.cells] == ["tetra"]
    u = field.point_data["displacement_mm"]
    assert np.isfinite(u).all() and np.abs(u[:, 2]).max() > 1e-4  # motion in z
    assert (out / "field.png").stat().st_size > 10_000
    assert content["tip_arc_mm"] > 8.0 and content["tip_final_mm"][2] != 5.0  # bent out of z = 5


def test_the_dynamic_planner_plans_in_the_3d_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from needlesteer.cli import main

    source = _phantom_3d(tmp_path, "gmsh", 3.0)
    out = tmp_path / "plan"
    code = main(["plan", str(source), "--no-figure", "--no-cache", "--out", str(out)])
    assert code == 0
    capsys.readouterr()
    plan = json.loads((out / "plan.json").read_text())
    assert plan["status"] == "reached"
    assert plan["target_error_mm"] < 0.5
    # the planner aimed at where the 3D model moves the target, z included (the 2D model
    # keeps the target's z at rest, 5.08 mm); the tip ends there, within the tolerance
    target, tip = np.asarray(plan["target_final_mm"]), np.asarray(plan["tip_final_mm"])
    assert abs(target[2] - 5.08) > 1e-3
    assert np.linalg.norm(tip - target) == pytest.approx(plan["target_error_mm"], abs=1e-5)


def test_a_3d_model_reloaded_from_the_persisted_cache_steps_without_factorising(
    tmp_path: Path,
) -> None:
    from needlesteer.tissue.cache import ComplianceCache

    markers = np.array([[11.0, 8.0, 9.0], [9.0, 12.0, 6.5]])
    first = _model(markers, (20.0, 16.0, 16.0), 1.5)
    plan = (np.zeros(1), np.array([10.0]), 0.02)
    first.prefetch(first.needle_path(T_ENTRY, *plan))
    states = _insert(first, *plan, depth=8.0)
    first.save(tmp_path)
    again = TissueModel(
        (20.0, 16.0, 16.0), 30.0, 0.45, "strain", first.marker_names, markers, ENTRY,
        np.array([0.0, 1.0, 0.0]), first.interaction, first.mesh_settings,
        cache=ComplianceCache(tmp_path),
    )  # fmt: skip
    assert again.fingerprint == first.fingerprint
    # the same calls replay the file's history: every column from the file, in its order
    again.prefetch(again.needle_path(T_ENTRY, *plan))
    repeat = _insert(again, *plan, depth=8.0)
    assert not again.elastic.factorised  # every column came from the file
    assert again.compliance.history == first.compliance.history
    for a, b in zip(states, repeat, strict=True):
        np.testing.assert_array_equal(a.markers_mm, b.markers_mm)


def test_a_roller_face_holds_only_its_normal_displacement(tmp_path: Path) -> None:
    from needlesteer.scenario import load_scenario, scenario_to_dict
    from needlesteer.scenario.read import scenario_from_dict

    source = _phantom_3d(tmp_path, "structured", 2.0, mesh__roller_faces=["z_min", "z_max"])
    s = load_scenario(source)
    assert s.mesh.roller_faces == ("z_min", "z_max")
    assert scenario_to_dict(s)["mesh"]["roller_faces"] == ["z_min", "z_max"]
    model = TissueModel.from_scenario(s)
    basis = model.elastic.basis
    floor = basis.get_dofs(lambda x: np.abs(x[2]) < 1e-9)
    fixed = set(model.elastic.fixed.tolist())
    assert set(floor.all(["u^3"]).tolist()) <= fixed  # held normal to the face ...
    inner = floor.all(["u^1"])[np.isin(floor.all(["u^1"]), model.elastic.free)]
    assert len(inner) > 0  # ... and free to slide along it (off the held sides)
    plain = TissueModel.from_scenario(scenario_from_dict({**scenario_to_dict(s), "mesh": {
        **scenario_to_dict(s)["mesh"], "roller_faces": []}}))  # fmt: skip
    assert plain.fingerprint != model.fingerprint


#: a 10 mm thick block, the needle 3 mm above its face z = 0; markers beside the shaft
#: (between the needle and that face, on the other side, to the side) and ahead of the tip
SLAB_MARKERS = np.array(
    [[10.0, 8.0, 1.0], [10.0, 8.0, 5.0], [12.0, 8.0, 3.0], [10.0, 20.0, 3.0], [10.0, 26.0, 3.0]]
)


def _slab_insertion(
    fixed: tuple[str, ...], rollers: tuple[str, ...], loads: str
) -> tuple[np.ndarray, np.ndarray, float]:
    """Insert 21.5 mm straight: the tip's arcs (T,), the markers' motion (T, K, 3) and how
    far any constraint point ever got ahead of the tip, mm."""
    ms = MeshSettings(
        element_size_mm=3.0,
        corridor_half_width_mm=2.0,
        corridor_element_size_mm=1.5,
        mesher="structured",
        dimension=3,
        fixed_edges=fixed,  # type: ignore[arg-type]
        roller_faces=rollers,  # type: ignore[arg-type]
    )
    ip = InteractionParameters(
        friction_static_n_per_mm=0.02,
        friction_kinetic_n_per_mm=0.02,
        cutting_force_n=0.2,
        puncture_force_n=0.01,
        loads=loads,  # type: ignore[arg-type]
    )
    names = tuple(f"m{i}" for i in range(len(SLAB_MARKERS)))
    entry, direction = np.array([10.0, 0.0, 3.0]), np.array([0.0, 1.0, 0.0])
    model = TissueModel(
        (20.0, 30.0, 10.0), 30.0, 0.45, "strain", names, SLAB_MARKERS, entry, direction, ip, ms
    )
    T = T_ENTRY.copy()
    T[2, 3] = 3.0
    path = model.needle_path(T, np.zeros(1), np.array([25.0]), 0.0)
    state, b0 = model.initial_state(), model.puncture_base_mm
    tips, motion, ahead = [], [], -np.inf
    for b in np.arange(0.5, 22.0, 0.5):
        state = model.step(path, state, b0 + b)
        tips.append(state.tip_arc_mm)
        motion.append(state.markers_mm - SLAB_MARKERS)
        ahead = max(ahead, float(state.points_s.max(initial=0.0)) - state.tip_arc_mm)
    return np.array(tips), np.array(motion), ahead


@pytest.fixture(scope="module")
def slab_runs() -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    held = ("x_min", "x_max", "y_max")
    return {
        "rollers": _slab_insertion(held, ("z_min", "z_max"), "distributed"),
        "free": _slab_insertion((*held, "z_max"), (), "distributed"),
        "free, point loads": _slab_insertion((*held, "z_max"), (), "point"),
    }


@pytest.mark.slow
def test_markers_near_a_free_face_move_more_than_in_plane_strain(slab_runs: dict) -> None:
    # rollers on both z faces hold the slab in plane strain; freeing the near face lets
    # the tissue between the needle and it follow the shaft further (measured: +4.5 %)
    strain, free = slab_runs["rollers"][1][-1], slab_runs["free"][1][-1]
    assert free[0, 1] > 1.02 * strain[0, 1] > 0.1  # 1 mm under the free face
    # the face's freedom matters most next to it
    assert free[0, 1] / strain[0, 1] > free[1, 1] / strain[1, 1]


@pytest.mark.slow
def test_nothing_is_pushed_ahead_of_the_tip_with_distributed_loads(slab_runs: dict) -> None:
    tips, motion, ahead = slab_runs["free"]
    assert ahead <= 0.0  # no constraint point ever leaves the shaft ahead of the tip
    # the marker 20 mm in moves little while the tip is more than 6 mm short of it
    u = np.linalg.norm(motion[:, 3], axis=1)
    assert u[tips <= 14.0].max() < 0.35 * u.max()  # measured 0.24
    # point loads do not resolve the cut: the tip's point load throws points ahead of it
    # (measured 5.8 mm) and drags the marker 2.4 times as far
    _, motion_p, ahead_p = slab_runs["free, point loads"]
    assert ahead_p > 1.0
    assert np.linalg.norm(motion_p[:, 3], axis=1).max() > 2.0 * u.max()


@pytest.mark.slow
def test_the_built_in_3d_phantom_fits_the_3_rotation_data_it_was_calibrated_on() -> None:
    from needlesteer.calibration.prediction import predict, recording_scenario
    from needlesteer.observations import load_observations
    from needlesteer.scenario import load_scenario

    obs = load_observations("paper-3rotation")
    s = load_scenario("paper-phantom-3d")
    assert s.mesh.dimension == 3 and s.interaction.loads == "distributed"
    p = predict(recording_scenario(s, obs), obs)
    r = p.values - p.observed
    assert float(r @ r) < 1.0  # 0.80 at the calibration (the 2D phantom: 0.47)
    final = {(m, a): v for (m, q, a), v in zip(p.labels, r, strict=True) if q == "final"}
    assert abs(final[("O2", "y")]) < 0.2 and abs(final[("G", "y")]) < 0.5
