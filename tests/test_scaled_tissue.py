"""A tissue of another modulus lent by a model already built (needlesteer.tissue.scaled):
the same answers as a model built for it, without a factorisation or a column of its own."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from needlesteer.scenario import load_scenario
from needlesteer.simulate import simulate_in_tissue
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.scaled import ScaledCompliance, ScaledElastic


def _coarse(modulus: float | None = None):
    s = load_scenario("paper-phantom")
    s = replace(
        s,
        mesh=replace(s.mesh, element_size_mm=8.0, corridor_element_size_mm=2.0, order=1),
        interaction=replace(s.interaction, loads="point"),
    )
    if modulus is not None:
        s = replace(s, tissue=replace(s.tissue, youngs_modulus_kpa=modulus))
    return s


def test_a_model_of_another_modulus_is_the_shared_one_scaled_and_answers_as_if_built(
    tmp_path: Path,
) -> None:
    base = TissueModel.from_scenario(_coarse())
    world = _coarse(1.37 * base.youngs_modulus_kpa)
    lent = TissueModel.from_scenario(world, share=base, scaled_share=True)
    assert TissueModel.from_scenario(world, share=base).elastic is not base.elastic  # asked for
    built = TissueModel.from_scenario(world)
    assert isinstance(lent.elastic, ScaledElastic) and isinstance(lent.compliance, ScaledCompliance)
    assert lent.fingerprint == built.fingerprint != base.fingerprint
    assert lent.stiffness_pattern == base.stiffness_pattern
    dofs = built.marker_dofs
    np.testing.assert_allclose(
        lent.compliance.block(dofs, dofs), built.compliance.block(dofs, dofs), rtol=1e-10
    )
    rot, travel = np.radians([0.2, 178.7, -179.1]), np.array([34.0, 33.0, 33.0])
    a = simulate_in_tissue(world, rot, travel, lent)
    b = simulate_in_tissue(world, rot, travel, built)
    # equal but for the rounding, which a near tie of a point's stick or slip can grow (to
    # 5e-8 mm at one step of this insertion on one BLAS, 6e-9 on another; the module says
    # how far a decision taken the other way can go)
    np.testing.assert_allclose(a.markers_mm, b.markers_mm, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.tip_mm, b.tip_mm, rtol=0, atol=1e-8)
    # the field (a full solve) and the stiffness a direct solve uses are the world's
    f = np.zeros(built.elastic.n_dofs)
    f[built.marker_dofs[:2]] = 0.01
    np.testing.assert_allclose(lent.elastic.solve(f), built.elastic.solve(f), rtol=1e-9, atol=1e-14)
    assert abs(lent.elastic.K - built.elastic.K).max() <= 1e-12 * abs(built.elastic.K).max()
    # and the softer or stiffer world moves the markers differently from the base
    c = simulate_in_tissue(_coarse(), rot, travel, base)
    assert np.abs(c.markers_mm - a.markers_mm).max() > 1e-3
    # a lent compliance is never written as the world's cache entry, nor filled from one
    folder = tmp_path / "cache"
    built.save(folder)
    assert lent.load(folder) is False and built.load(folder) is True


def test_another_pattern_is_built_afresh():
    base = TissueModel.from_scenario(_coarse())
    s = _coarse()
    other = replace(s, tissue=replace(s.tissue, poisson_ratio=0.4))
    m = TissueModel.from_scenario(other, share=base, scaled_share=True)
    assert not isinstance(m.elastic, ScaledElastic) and m.elastic is not base.elastic
    with pytest.raises(ValueError, match="must be > 0"):
        ScaledElastic(base.elastic, 0.0)
    with pytest.raises(TypeError, match="restore the base"):
        empty = np.zeros(0, int)
        ScaledCompliance(base.compliance, 2.0).restore(empty, np.zeros((0, 0)), empty)


def test_a_private_share_leaves_the_lender_as_it_was_and_sees_none_of_the_others_work():
    from dataclasses import replace as _replace

    import numpy as _np
    from shared_models import coarse_phantom

    from needlesteer.planning import plan_static
    from needlesteer.simulate import simulate_in_tissue
    from needlesteer.tissue.model import TissueModel

    s = coarse_phantom()
    plan = plan_static(s)
    other = _replace(s, needle=_replace(s.needle, curvature_per_mm=0.8 * s.needle.curvature_per_mm))
    base = _np.diff(TissueModel.from_scenario(s).base_for_tip_arc(plan.insertion_depths_mm),
                    prepend=0.0)  # fmt: skip

    def run(model: TissueModel, world=s):
        return simulate_in_tissue(world, plan.rotations_rad, base, model).markers_mm

    lender = TissueModel.from_scenario(s)
    size = lender.compliance.size
    first = run(TissueModel.from_scenario(s, share=lender, private=True))
    run(TissueModel.from_scenario(other, share=lender, private=True), other)  # another's work
    again = run(TissueModel.from_scenario(s, share=lender, private=True))
    assert lender.compliance.size == size  # the lender computed nothing
    assert _np.array_equal(first, again)  # the same bits, whatever ran in between
