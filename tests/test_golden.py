"""Behaviour kept: the golden outputs saved before the redesign, reproduced to 1e-9 relative.

The golden files (``tests/golden/``) were written by ``python tests/golden_cases.py`` from the
code before the redesign; a refactor or a speed-up must leave every number in them unchanged.
"""

from __future__ import annotations

import pytest
from golden_cases import API_CASES, CLI_CASES, compute, differences, golden


@pytest.mark.slow
@pytest.mark.parametrize("name", [*CLI_CASES, *API_CASES])
def test_golden_outputs_are_reproduced(name, tmp_path):
    new = compute(name, tmp_path)
    old = golden(name)
    assert sorted(new) == sorted(old), "a different set of output files"
    diffs = [d for f in old for d in differences(new[f], old[f], f)]
    assert not diffs, f"{len(diffs)} differences, first: " + "; ".join(diffs[:5])


def test_the_comparison_finds_a_change():
    old = {"a": [1.0, 2.0, {"b": 3.0, "s": "x"}]}
    assert differences(old, old) == []
    assert differences({"a": [1.0, 2.0 * (1 + 1e-12), {"b": 3.0, "s": "x"}]}, old) == []
    assert differences({"a": [1.0, 2.0 * (1 + 1e-8), {"b": 3.0, "s": "x"}]}, old)
    assert differences({"a": [1.0, 2.0, {"b": 3.0, "s": "y"}]}, old)
    assert differences({"a": [1.0, 2.0]}, old)
    assert differences({"a": [1.0, 2.0, {"b": 3.0}]}, old)
