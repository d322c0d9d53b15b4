"""Tissue models shared by the tests of one session.

Building a phantom's model is cheap (its mesh); its stiffness factorisation and its
compliance columns are not. ``shared_model(s)`` gives a new model of scenario ``s`` that
shares both with the first model the session built of the same tissue (the library's own
``share=``: the markers and the interaction are ``s``'s, the stiffness and columns are the
same bits either way), so the paper phantom is factorised once per session, not once per
test.
"""

from __future__ import annotations

from needlesteer.scenario import Scenario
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
