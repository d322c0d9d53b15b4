"""Calibration: synthetic round trips (known parameters, Gaussian noise, recovered within
their standard errors, and errors that are honest over many draws), identifiability, and the
observation file format."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from needlesteer.calibration import (
    PARAMETERS,
    calibrate,
    fit_statistics,
    jacobian,
    missing_uncertainty,
    predict,
    recording_scenario,
    uncertainty_stated,
)
from needlesteer.calibration.prediction import measurement_sigmas
from needlesteer.observations import Observations, SummaryEntry, load_observations
from needlesteer.parameters import with_values
from needlesteer.scenario import Scenario, load_scenario
from needlesteer.simulate import TissueRun, simulate_in_tissue

ROTATIONS = np.radians([0.0, 180.0])
BASE = np.array([30.0, 30.0])
TRACKED = ("tip", "O2", "O5", "G")


@pytest.fixture(scope="module")
def small() -> Scenario:
    """The paper phantom on a coarse mesh, inserted fast: a simulation takes ~0.1 s."""
    s = load_scenario("paper-phantom")
    return replace(
        s,
        mesh=replace(
            s.mesh, element_size_mm=4.0, corridor_half_width_mm=4.0, corridor_element_size_mm=2.0
        ),
        interaction=replace(s.interaction, constraint_spacing_mm=2.0),
        insertion=replace(
            s.insertion, speed_mm_s=10.0, pause_after_rotation_s=2.0, hold_at_end_s=3.0
        ),
    )


@pytest.fixture(scope="module")
def truth_run(small: Scenario) -> TissueRun:
    return simulate_in_tissue(small, ROTATIONS, BASE)


def _tracks(run: TissueRun, sigma: float, rng: np.random.Generator) -> Observations:
    """Every third sample of the tip and three markers, with Gaussian noise of ``sigma``."""
    index = {n: k for k, n in enumerate(run.marker_names)}
    sel = np.arange(0, len(run.t_s), 3)
    t, names, xy = [], [], []
    for name in TRACKED:
        series = run.tip_mm[:, :2] if name == "tip" else run.markers_mm[:, index[name], :2]
        t.append(run.t_s[sel])
        names += [name] * len(sel)
        xy.append(series[sel] + rng.normal(0.0, sigma, size=(len(sel), 2)))
    t_all = np.concatenate(t)
    return Observations(
        "synthetic",
        "",
        ROTATIONS,
        BASE,
        sigma_mm=sigma,
        track_t_s=t_all,
        track_marker=tuple(names),
        track_xy_mm=np.vstack(xy),
        track_sigma_mm=np.full(len(t_all), np.nan),
    )


def _start(truth: Scenario, fit: list[str], factor: float) -> Scenario:
    s = truth
    for name in fit:
        p = PARAMETERS[name]
        s = p.put(s, p.get(truth) * factor)
    return s


@pytest.mark.parametrize("sigma", [0.01, 0.05])
@pytest.mark.parametrize(
    "fit", [["curvature"], ["friction"], ["curvature", "friction"]], ids=lambda f: "+".join(f)
)
@pytest.mark.slow
def test_round_trip_recovers_known_parameters(
    small: Scenario, truth_run: TissueRun, fit: list[str], sigma: float
) -> None:
    rng = np.random.default_rng(int(sigma * 1000) + len(fit))
    obs = _tracks(truth_run, sigma, rng)
    cal = calibrate(_start(small, fit, 1.3), obs, fit)
    truth = np.array([PARAMETERS[n].get(small) for n in fit])
    z = (cal.values - truth) / cal.std_errors
    assert np.all(np.abs(z) < 3.0), (cal.values, truth, cal.std_errors)
    assert cal.identifiable and cal.sigma_known
    # the errors scale with the noise, and the misfit is the noise's
    assert cal.chi2 / cal.dof == pytest.approx(1.0, abs=0.3)
    assert np.all(cal.std_errors < 0.2 * np.abs(truth) * sigma / 0.01)
    # the fitted scenario carries the values, under a new name
    assert [PARAMETERS[n].get(cal.calibrated) for n in fit] == pytest.approx(cal.values)
    assert cal.calibrated.name.endswith("-calibrated")
    assert cal.after[0].rms_by_marker()["tip"] < cal.before[0].rms_by_marker()["tip"] or fit == [
        "friction"
    ]


@pytest.mark.slow
def test_standard_errors_are_honest_over_many_draws(small: Scenario, truth_run: TissueRun) -> None:
    fit = ["curvature", "friction"]
    truth = np.array([PARAMETERS[n].get(small) for n in fit])
    z = []
    for seed in range(20):
        obs = _tracks(truth_run, 0.05, np.random.default_rng(100 + seed))
        cal = calibrate(small, obs, fit)
        z.append((cal.values - truth) / cal.std_errors)
    z_all = np.abs(np.concatenate(z))
    # 40 normalised errors: about 68 % within one standard error, none far out
    assert 0.45 <= float(np.mean(z_all < 1.0)) <= 0.9
    assert 0.5 <= float(np.mean(z_all**2)) <= 1.8
    assert z_all.max() < 4.0


@pytest.mark.slow
def test_summary_form_round_trip(small: Scenario, truth_run: TissueRun) -> None:
    """The paper's form: final positions, maximal displacements, the final tip."""
    rng = np.random.default_rng(5)
    sigma = 0.02
    index = {n: k for k, n in enumerate(truth_run.marker_names)}
    summary = {}
    for name in ("O2", "O5", "G"):
        xy = truth_run.markers_mm[:, index[name], :2]
        summary[name] = SummaryEntry(
            xy[-1] + rng.normal(0.0, sigma, 2),
            np.abs(xy - xy[0]).max(axis=0) + rng.normal(0.0, sigma, 2),
        )
    summary["tip"] = SummaryEntry(truth_run.tip_mm[-1, :2] + rng.normal(0.0, sigma, 2))
    obs = Observations("summary", "", ROTATIONS, BASE, sigma_mm=sigma, summary=summary)
    fit = ["curvature", "friction", "axial-loss"]
    cal = calibrate(_start(small, fit, 1.2), obs, fit)
    truth = np.array([PARAMETERS[n].get(small) for n in fit])
    assert np.all(np.abs(cal.values - truth) < 3.0 * cal.std_errors)
    assert cal.identifiable


@pytest.mark.slow
def test_parameters_that_only_appear_together_are_reported_unidentifiable(
    small: Scenario, truth_run: TissueRun
) -> None:
    # a stiffer tissue pushed by proportionally larger forces deforms the same: the modulus
    # and every force (friction, cutting, puncture) only appear as ratios
    obs = _tracks(truth_run, 0.02, np.random.default_rng(9))
    fit = ["modulus", "friction", "cutting", "puncture"]
    cal = calibrate(small, obs, fit, max_evaluations=40)
    assert not cal.identifiable
    (direction,) = cal.weak_directions
    assert set(direction) == set(fit)
    assert len({np.sign(c) for c in direction.values()}) == 1  # scaled together
    assert cal.collinearity > 15.0


def test_a_simulated_markers_csv_is_a_valid_recording(
    small: Scenario, truth_run: TissueRun, tmp_path: Path
) -> None:
    from needlesteer.io.simulation_file import write_markers_csv

    write_markers_csv(tmp_path / "run.csv", truth_run)
    (tmp_path / "run.toml").write_text(
        'format = "needlesteer-observations"\n'
        "[plan]\nrotations_deg = [0.0, 180.0]\nbase_travel_mm = [30.0, 30.0]\n"
        "speed_mm_s = 10.0\npause_after_rotation_s = 2.0\nhold_at_end_s = 3.0\n"
        "[uncertainty]\nsigma_mm = 0.01\n"
    )
    obs = load_observations(tmp_path / "run.csv")
    assert set(obs.markers) == {"tip", *truth_run.marker_names}
    pred = predict(recording_scenario(small, obs), obs)
    assert pred.residual_mm.shape == (2 * len(obs.track_t_s),)
    # the file rounds to 1e-6 mm: the model reproduces its own recording
    assert np.abs(pred.residual_mm).max() < 1e-5


def test_the_shipped_paper_recording_loads_as_a_summary() -> None:
    obs = load_observations("paper-3rotation")
    assert obs.summary["O2"].final_mm == pytest.approx([55.34, 40.91])
    assert obs.summary["O5"].max_displacement_mm == pytest.approx([0.54, 1.30])
    assert obs.summary["tip"].final_mm == pytest.approx([52.03, 97.73])
    assert np.degrees(np.cumsum(obs.rotations_rad)) == pytest.approx([0.20, 178.86, -0.24])
    assert obs.sigma_mm is None and obs.n_values == 14


@pytest.mark.slow
def test_the_calibrate_command_writes_a_scenario_that_simulate_accepts(
    small: Scenario, truth_run: TissueRun, tmp_path: Path
) -> None:
    import json

    from needlesteer.cli import main
    from needlesteer.io.simulation_file import write_markers_csv
    from needlesteer.scenario import save_scenario

    start = _start(small, ["curvature"], 1.25)
    save_scenario(start, tmp_path / "start.toml")
    write_markers_csv(tmp_path / "rec.csv", truth_run)
    (tmp_path / "rec.toml").write_text(
        'format = "needlesteer-observations"\nname = "synthetic"\n'
        "[plan]\nrotations_deg = [0.0, 180.0]\nbase_travel_mm = [30.0, 30.0]\n"
        "speed_mm_s = 10.0\npause_after_rotation_s = 2.0\nhold_at_end_s = 3.0\n"
        "[uncertainty]\nsigma_mm = 0.01\n"
    )
    out = tmp_path / "out"
    argv = ["calibrate", str(tmp_path / "start.toml"), "--observations", str(tmp_path / "rec.csv")]
    rc = main([*argv, "--fit", "curvature", "--out", str(out)])
    assert rc == 0
    content = json.loads((out / "calibration.json").read_text())
    fitted = content["parameters"]["curvature"]
    assert fitted["value"] == pytest.approx(small.needle.curvature_per_mm, rel=1e-3)
    assert fitted["start"] == pytest.approx(1.25 * small.needle.curvature_per_mm)
    assert content["identifiable"] and content["sigma_known"]
    after = content["residuals_after"]["synthetic"]["tip"]["rms_mm"]
    assert after < content["residuals_before"]["synthetic"]["tip"]["rms_mm"]
    assert (out / "calibration.png").stat().st_size > 10_000
    # the calibrated scenario is a scenario: simulate runs on it
    calibrated = load_scenario(out / "calibrated.toml")
    assert calibrated.needle.curvature_per_mm == pytest.approx(fitted["value"], rel=1e-6)
    rc = main(
        [
            "simulate",
            str(out / "calibrated.toml"),
            "--rotations-deg",
            "0,180",
            "--lengths-mm",
            "30,30",
            "--out",
            str(tmp_path / "sim"),
            "--no-figure",
        ]
    )
    assert rc == 0


@pytest.mark.slow
def test_recordings_fitted_together_constrain_more_than_each_alone(
    small: Scenario, truth_run: TissueRun
) -> None:
    other_rot = np.radians([0.0, 90.0])
    other_run = simulate_in_tissue(small, other_rot, BASE)
    rng = np.random.default_rng(21)
    a = _tracks(truth_run, 0.05, rng)
    b = replace(_tracks(other_run, 0.05, rng), name="second", rotations_rad=other_rot)
    fit = ["curvature"]
    start = _start(small, fit, 1.2)
    alone = [calibrate(start, obs, fit).std_errors[0] for obs in (a, b)]
    both = calibrate(start, [a, b], fit)
    assert both.std_errors[0] < min(alone)
    assert abs(both.values[0] - small.needle.curvature_per_mm) < 3 * both.std_errors[0]
    assert [o.name for o in both.recordings] == ["synthetic", "second"]
    assert len(both.after) == 2 and both.dof == a.n_values + b.n_values - 1


# ------------------------------------------------------------------ the fit's parts


def test_fit_statistics_of_a_linear_model_are_the_textbook_ones() -> None:
    """For r = J x - y the covariance is (J^T J)^-1 (sigma known), or times chi2 / (n - p)."""
    rng = np.random.default_rng(2)
    J = rng.normal(size=(30, 2)) * [1.0, 50.0]  # columns of very different scale
    params = (PARAMETERS["curvature"], PARAMETERS["friction"])
    cov = np.linalg.inv(J.T @ J)
    known = fit_statistics(J, params, chi2=12.0, n_residuals=30, sigma_known=True)
    np.testing.assert_allclose(known.std_errors, np.sqrt(np.diag(cov)), rtol=1e-10)
    corr = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    np.testing.assert_allclose(known.correlation, corr, rtol=1e-10, atol=1e-14)
    assert known.weak_directions == []
    unknown = fit_statistics(J, params, chi2=12.0, n_residuals=30, sigma_known=False)
    np.testing.assert_allclose(unknown.std_errors, known.std_errors * np.sqrt(12.0 / 28))
    # two columns that are the same direction: not identifiable, no finite errors
    both = fit_statistics(np.stack([J[:, 0], 3.0 * J[:, 0]], axis=1), params, 1.0, 30, True)
    assert len(both.weak_directions) == 1 and set(both.weak_directions[0]) == {
        "curvature",
        "friction",
    }
    assert np.all(np.isinf(both.std_errors))


class _Stepped:
    """A residual with a jump at z0 = 1 in its first (track) entry, smooth in its second."""

    tracks = np.array([True, False])

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return np.array([2.0 * z[0] + (5.0 if z[0] > 1.0 else 0.0), 3.0 * z[0] ** 2])


def test_the_jacobian_keeps_the_side_without_the_event_for_tracks_only() -> None:
    lo, hi = np.array([0.0]), np.array([10.0])
    J = jacobian(_Stepped(), np.array([1.0]), lo, hi, 1e-3)  # type: ignore[arg-type]
    assert J.shape == (2, 1)
    assert J[0, 0] == pytest.approx(2.0)  # the backward side, not the jump over h
    assert J[1, 0] == pytest.approx(6.0, rel=1e-9)  # summary: central difference
    at_bound = jacobian(_Stepped(), np.array([0.0]), lo, hi, 1e-3)  # type: ignore[arg-type]
    assert at_bound[1, 0] == pytest.approx(3e-3, rel=1e-6)  # one-sided, forward


def test_friction_moves_static_and_kinetic_together() -> None:
    s = load_scenario("paper-phantom")
    s = replace(s, interaction=replace(s.interaction, friction_static_n_per_mm=0.05))
    ratio = 0.05 / s.interaction.friction_kinetic_n_per_mm
    moved = with_values(s, (PARAMETERS["friction"], PARAMETERS["cutting"]), np.array([0.01, 0.7]))
    assert moved.interaction.friction_kinetic_n_per_mm == 0.01
    assert moved.interaction.friction_static_n_per_mm == pytest.approx(0.01 * ratio)
    assert moved.interaction.cutting_force_n == 0.7
    assert (PARAMETERS["axial-loss"].lower, PARAMETERS["axial-loss"].upper) == (0.0, 0.5)


def test_recording_scenario_rests_until_the_last_measurement() -> None:
    s = load_scenario("paper-phantom")
    obs = Observations(
        "r",
        "",
        ROTATIONS,
        BASE,
        speed_mm_s=10.0,
        pause_after_rotation_s=1.0,
        track_t_s=np.array([0.0, 40.0]),
        track_marker=("tip", "tip"),
        track_xy_mm=np.zeros((2, 2)),
        track_sigma_mm=np.full(2, np.nan),
    )
    timed = recording_scenario(s, obs)
    assert (timed.insertion.speed_mm_s, timed.insertion.pause_after_rotation_s) == (10.0, 1.0)
    assert timed.insertion.hold_at_end_s == pytest.approx(40.0 - (2 * 1.0 + 60.0 / 10.0))
    track, summary, known = measurement_sigmas(obs)
    assert np.all(np.isnan(track)) and len(summary) == 0 and not known
    assert not uncertainty_stated(obs) and missing_uncertainty(obs) is None
