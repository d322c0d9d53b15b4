"""Examples are regression tests: they compute on import and match their stored numbers."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_paper_static_plan(tmp_path: Path) -> None:
    ex = _load("paper_static_plan")
    ref = ex.REFERENCE
    assert ex.result.status == "reached"
    assert ex.result.n_segments == ref["n_segments"]
    assert ex.result.target_error_mm == pytest.approx(ref["target_error_mm"], abs=1e-6)
    assert ex.result.clearance_mm["O5"] == pytest.approx(ref["clearance_O5_mm"], abs=2e-3)
    png = ex.visualize(tmp_path / "plan.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
