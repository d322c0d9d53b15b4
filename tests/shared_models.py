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


def coarse_short_scenario() -> Scenario:
    """The paper phantom cut short for the closed loop's tests: two segments to a target
    40 mm deep, no obstacles, a coarse P1 mesh."""
    base = load_scenario("paper-phantom")
    return replace(
        base,
        mesh=replace(base.mesh, element_size_mm=8.0, corridor_element_size_mm=4.0, order=1),
        target=replace(base.target, position_mm=(52.66, 40.0, 5.08)),
        obstacles=(),
        insertion=replace(base.insertion, segment_lengths_mm=(20.0, 20.0)),
    )
