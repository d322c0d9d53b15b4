"""Tissue models shared by the tests of one session.

Building a phantom's model is cheap (its mesh); its stiffness factorisation and its
compliance columns are not. ``shared_model(s)`` gives a new model of scenario ``s`` that
shares both with the first model the session built of the same tissue (the library's own
``share=``: the markers and the interaction are ``s``'s, the stiffness and columns are the
same bits either way), so the paper phantom is factorised once per session, not once per
test.
"""

from __future__ import annotations

from dataclasses import replace

from needlesteer.scenario import Scenario, load_scenario
from needlesteer.tissue.model import TissueModel

_BASES: dict[str, TissueModel] = {}


def shared_model(s: Scenario) -> TissueModel:
    """A model of ``s`` sharing its factorisation and compliance with the session's."""
    key = repr((s.tissue, s.mesh, s.regions, s.entry.start_mm, s.entry.direction))
    base = _BASES.get(key)
    model = TissueModel.from_scenario(s, share=base)
    if base is None or model.elastic is not base.elastic:
        _BASES[key] = model
    return model


POINT_LOAD_CALIBRATION = {
    "loads": "point",
    "friction_static_n_per_mm": 0.0236,
    "friction_kinetic_n_per_mm": 0.0236,
    "cutting_force_n": 0.422,
    "axial_loss": 0.0101,
    "relaxation_fraction": 0.296,
}
"""The built-in phantom's interaction values before 2026-12-18 (point loads, chi2 0.622),
for tests written around a case those values make (with the curvature 4.55e-4 /mm)."""


def coarse_phantom() -> Scenario:
    """The paper phantom on a coarse P1 mesh (8 mm, 2 mm in the corridor) with point loads:
    the quick model the success, robust, study and shared-compliance tests run in."""
    s = load_scenario("paper-phantom")
    return replace(
        s,
        mesh=replace(s.mesh, element_size_mm=8.0, corridor_element_size_mm=2.0, order=1),
        interaction=replace(s.interaction, loads="point"),
    )


def coarse_short_scenario() -> Scenario:
    """The paper phantom cut short for the closed loop's tests: two segments to a target
    40 mm deep, no obstacles, a coarse P1 mesh, and the paper's point loads with the
    values the tests were written with (the point-load calibration). On 4 mm elements a
    distributed load's patch is 2 mm long, and the target, 0.3 mm from the needle's line,
    sits inside the cut's patch and is pushed 3 to 6 mm: the controller's tests want a
    target the planner reaches with two segments, the same whatever the built-in's
    calibration."""
    base = load_scenario("paper-phantom")
    return replace(
        base,
        needle=replace(base.needle, curvature_per_mm=4.55e-4),
        interaction=replace(base.interaction, **POINT_LOAD_CALIBRATION),
        mesh=replace(base.mesh, element_size_mm=8.0, corridor_element_size_mm=4.0, order=1),
        target=replace(base.target, position_mm=(52.66, 40.0, 5.08)),
        obstacles=(),
        insertion=replace(base.insertion, segment_lengths_mm=(20.0, 20.0)),
    )
