"""The uncertainty sampler (needlesteer.uncertainty): distributions, correlation, truncation,
the --perturb worlds as one case of it, and its refusals."""

import numpy as np
import pytest

from needlesteer.scenario import load_scenario
from needlesteer.uncertainty import UNCERTAIN, Distribution, Uncertainty, UncertaintyError
from needlesteer.world import PERTURBED, perturbed_world


def test_the_perturbed_worlds_are_the_samplers_uniform_factors_drawn_as_before():
    s = load_scenario("paper-phantom")
    rng, again = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(20):
        world, factors = perturbed_world(s, 0.3, rng)
        expected = [float(again.uniform(0.7, 1.3)) for _ in PERTURBED]  # the old draws
        assert list(factors.values()) == expected and list(factors) == list(PERTURBED)
        assert world.needle.curvature_per_mm == s.needle.curvature_per_mm * expected[0]
        assert world.tissue.youngs_modulus_kpa == s.tissue.youngs_modulus_kpa * expected[1]
        ip, wp = s.interaction, world.interaction
        assert wp.friction_static_n_per_mm == ip.friction_static_n_per_mm * expected[2]
        assert wp.friction_kinetic_n_per_mm == ip.friction_kinetic_n_per_mm * expected[2]
        assert wp.axial_loss == min(0.5, ip.axial_loss * expected[3])


def test_correlated_normals_have_their_means_spreads_and_correlation():
    s = load_scenario("paper-phantom")
    corr = np.array([[1.0, -0.6, 0.0], [-0.6, 1.0, 0.3], [0.0, 0.3, 1.0]])
    u = Uncertainty(
        {
            "curvature": Distribution("normal", 4.8e-4, 5e-5),
            "modulus": Distribution("normal", 30.0, 3.0),
            "friction": Distribution("normal", 1.0, 0.1, relative=True),
        },
        corr,
    )
    rng = np.random.default_rng(0)
    n = 20000
    x = np.array([list(u.draw(s, rng).values()) for _ in range(n)])
    mean, sd = np.array([4.8e-4, 30.0, 1.0]), np.array([5e-5, 3.0, 0.1])
    assert np.all(np.abs(x.mean(axis=0) - mean) < 5.0 * sd / np.sqrt(n))
    assert np.allclose(x.std(axis=0), sd, rtol=0.03)
    assert np.allclose(np.corrcoef(x.T), corr, atol=0.03)


def test_a_draw_beyond_a_parameters_bounds_is_drawn_again():
    s = load_scenario("paper-phantom")
    u = Uncertainty({"poisson": Distribution("normal", 0.49, 0.05)})
    rng = np.random.default_rng(1)
    draws = np.array([u.draw(s, rng)["poisson"] for _ in range(2000)])
    assert draws.max() <= UNCERTAIN["poisson"].upper and draws.min() >= 0.0
    assert (draws > 0.49).mean() < 0.5  # truncated above the mean: fewer draws there


def test_the_same_seed_gives_the_same_worlds():
    s = load_scenario("paper-phantom")
    u = Uncertainty(
        {
            "modulus": Distribution("uniform", 20.0, 40.0),
            "cutting": Distribution("normal", 0.5, 0.1),
        }
    )
    a = [u.world(s, np.random.default_rng(3))[0] for _ in range(2)]
    assert a[0] == a[1]
    drawn = u.draw(s, np.random.default_rng(3))
    assert a[0].tissue.youngs_modulus_kpa == drawn["modulus"]
    assert a[0].interaction.cutting_force_n == drawn["cutting"]


def test_an_absolute_friction_keeps_the_static_to_kinetic_ratio():
    s = load_scenario("paper-phantom")
    u = Uncertainty({"friction": Distribution("uniform", 0.01, 0.01)})
    w, _ = u.world(s, np.random.default_rng(0))
    ip, wp = s.interaction, w.interaction
    assert wp.friction_kinetic_n_per_mm == pytest.approx(0.01)
    assert wp.friction_static_n_per_mm / wp.friction_kinetic_n_per_mm == pytest.approx(
        ip.friction_static_n_per_mm / ip.friction_kinetic_n_per_mm
    )


def _calibration() -> dict:
    return {
        "parameters": [
            {"name": "curvature", "value": 4.8e-4, "std_error": 2e-5},
            {"name": "friction", "value": 0.02, "std_error": 0.004},
            {"name": "cutting", "value": 0.48, "std_error": None},
        ],
        "correlation": [[1.0, 0.5, None], [0.5, 1.0, None], [None, None, 1.0]],
    }


def test_a_calibration_gives_normals_at_its_values_with_its_errors_and_correlation():
    s = load_scenario("paper-phantom")
    u = Uncertainty.from_calibration(_calibration(), ["curvature", "friction"])
    assert u.distributions["curvature"] == Distribution("normal", 4.8e-4, 2e-5)
    rng = np.random.default_rng(2)
    x = np.array([list(u.draw(s, rng).values()) for _ in range(5000)])
    assert np.corrcoef(x.T)[0, 1] == pytest.approx(0.5, abs=0.05)
    with pytest.raises(UncertaintyError, match="did not determine cutting"):
        Uncertainty.from_calibration(_calibration())
    with pytest.raises(UncertaintyError, match="modulus not in the calibration"):
        Uncertainty.from_calibration(_calibration(), ["modulus"])


@pytest.mark.parametrize(
    ("distributions", "correlation", "says"),
    [
        ({"modulus": Distribution("normal", 30.0, -1.0)}, None, "sd -1 is negative"),
        ({"stiffness": Distribution("normal", 30.0, 1.0)}, None, "'stiffness' is not a parameter"),
        ({"modulus": Distribution("uniform", 40.0, 20.0)}, None, "low 40 is above high 20"),
        ({"modulus": Distribution("normal", float("nan"), 1.0)}, None, "must be finite"),
        (
            {"modulus": Distribution("normal", 30, 1), "cutting": Distribution("normal", 1, 1)},
            [[1.0, 1.5], [1.5, 1.0]],
            "outside \\[-1, 1\\]",
        ),
        (
            {"modulus": Distribution("normal", 30, 1), "cutting": Distribution("normal", 1, 1)},
            [[1.0, 0.2], [0.3, 1.0]],
            "symmetric",
        ),
        (
            {"modulus": Distribution("normal", 30, 1), "cutting": Distribution("uniform", 0, 1)},
            [[1.0, 0.2], [0.2, 1.0]],
            "only normal parameters may be",
        ),
        (
            {
                "modulus": Distribution("normal", 30, 1),
                "cutting": Distribution("normal", 1, 1),
                "curvature": Distribution("normal", 1e-3, 1e-4),
            },
            [[1.0, 0.9, -0.9], [0.9, 1.0, 0.9], [-0.9, 0.9, 1.0]],
            "not positive semi-definite",
        ),
    ],
)
def test_a_bad_uncertainty_says_what_is_wrong(distributions, correlation, says):
    with pytest.raises(UncertaintyError, match=says):
        Uncertainty(distributions, None if correlation is None else np.array(correlation))


def test_a_scenario_states_its_uncertainty_and_keeps_it_in_its_table():
    from needlesteer.scenario import ScenarioError, scenario_from_dict, scenario_to_dict
    from needlesteer.scenario.uncertainty_table import UNCERTAIN_NAMES

    assert tuple(UNCERTAIN) == UNCERTAIN_NAMES  # the file's names are the sampler's
    d = scenario_to_dict(load_scenario("paper-phantom"))
    assert "uncertainty" not in d  # written only when there is one
    d["uncertainty"] = {
        "modulus": {"kind": "uniform", "low": 0.8, "high": 1.2, "relative": True},
        "curvature": {"kind": "normal", "mean": 4.8e-4, "sd": 3e-5},
    }
    s = scenario_from_dict(d)
    assert scenario_from_dict(scenario_to_dict(s)) == s
    u = Uncertainty.from_scenario(s)
    assert u is not None and u.names == ("modulus", "curvature")
    assert u.distributions["modulus"] == Distribution("uniform", 0.8, 1.2, relative=True)
    world, drawn = u.world(s, np.random.default_rng(0))
    assert world.tissue.youngs_modulus_kpa == s.tissue.youngs_modulus_kpa * drawn["modulus"]
    assert Uncertainty.from_scenario(load_scenario("paper-phantom")) is None
    bad = {
        "stiffness": {"kind": "normal", "mean": 1.0, "sd": 0.1},
        "modulus": {"kind": "normal", "mean": 30.0, "sd": -2.0},
        "curvature": {"kind": "uniform", "low": 2e-3, "high": 1e-3},
        "friction": {"kind": "normal", "low": 0.1, "sd": 0.1, "mean": 0.02},
        "cutting": {"kind": "beta", "mean": 0.5, "sd": 0.1},
    }
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict({**d, "uncertainty": bad}, "s.toml")
    said = "\n".join(err.value.problems)
    for part in (
        "uncertainty.stiffness is not a known key",
        "uncertainty.modulus.sd = -2.0 is not allowed: must be >= 0",
        "uncertainty.curvature.low = 0.002 is not allowed: must be <= high (0.001)",
        "uncertainty.friction.low = 0.1 is not allowed: is not a key of a normal distribution",
        "uncertainty.cutting.kind = 'beta' is not allowed: must be one of uniform, normal",
    ):
        assert part in said, part


def test_the_needles_bevel_offset_and_torsion_lag_are_drawn_as_values_and_executed():
    from dataclasses import replace

    from needlesteer.scenario import load_scenario, scenario_from_dict, scenario_to_dict

    s = load_scenario("paper-phantom")
    u = Uncertainty(
        {
            "bevel-offset": Distribution("normal", 0.0, 3.0),
            "torsion-lag": Distribution("uniform", 0.0, 0.1),
        }
    )
    world, drawn = u.world(s, np.random.default_rng(2))
    assert world.needle.bevel_offset_deg == drawn["bevel-offset"] != 0.0
    assert world.needle.torsion_lag == drawn["torsion-lag"]
    turns = world.needle.tip_turns(np.radians([10.0, 180.0]))
    lag, offset = drawn["torsion-lag"], drawn["bevel-offset"]
    assert np.allclose(np.degrees(turns), [(1 - lag) * 10.0 + offset, (1 - lag) * 180.0])
    again = scenario_from_dict(scenario_to_dict(world))  # the file keeps them
    assert again.needle == world.needle
    assert "bevel_offset_deg" not in scenario_to_dict(s)["needle"]  # 0: not written
    with pytest.raises(UncertaintyError, match="relative is not allowed"):
        Uncertainty({"torsion-lag": Distribution("uniform", 0.9, 1.1, relative=True)})
    assert replace(s.needle).tip_turns(np.array([0.5])) == pytest.approx([0.5])


def test_a_world_needles_errors_are_executed_as_the_tips_turns():
    from dataclasses import replace

    from shared_models import coarse_phantom

    from needlesteer.simulate import simulate_in_tissue
    from needlesteer.tissue.model import TissueModel

    s = coarse_phantom()
    world = replace(s, needle=replace(s.needle, bevel_offset_deg=4.0, torsion_lag=0.08))
    rotations, base = np.radians([-10.0, 150.0, 170.0]), np.array([34.0, 33.0, 33.0])
    erred = simulate_in_tissue(world, rotations, base, TissueModel.from_scenario(world))
    turns = (1 - 0.08) * rotations + np.radians([4.0, 0.0, 0.0])
    direct = simulate_in_tissue(s, turns, base, TissueModel.from_scenario(s))
    assert np.array_equal(erred.tip_mm, direct.tip_mm)
    assert np.array_equal(erred.markers_mm, direct.markers_mm)
