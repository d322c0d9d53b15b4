"""The documentation site: it builds strictly, and its file-format tables match the code.

The scenario and plan file tables are generated when the site is built
(``docs/hooks/file_formats.py``), from what the code writes, with a meaning per key kept in
the hook. These tests check, without building the site, that every key the code writes is
documented and that no documented key has gone; the slow test builds the whole site with
``mkdocs build --strict``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from needlesteer.scenario import load_scenario, scenario_from_dict, scenario_to_dict

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _hook() -> ModuleType:
    path = DOCS / "hooks" / "file_formats.py"
    spec = importlib.util.spec_from_file_location("needlesteer_docs_file_formats", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _table_keys(markdown: str) -> list[str]:
    """The first column's `key`s of a generated table (the header row left out)."""
    return re.findall(r"^\| `([^`]+)` \|", markdown, flags=re.M)


def _dotted(table: dict[str, Any], prefix: str = "") -> set[str]:
    """Every key of a scenario table, dotted; ``obstacles[].name`` for arrays of tables."""
    keys: set[str] = set()
    for key, value in table.items():
        name = prefix + key
        if isinstance(value, dict):
            keys |= _dotted(value, name + ".")
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for item in value:
                keys |= _dotted(item, name + "[].")
        elif not (isinstance(value, list) and not value and key in ("obstacles", "regions")):
            keys.add(name)
    return keys


def test_the_scenario_table_lists_every_key_the_code_writes_and_no_other():
    builtin = scenario_to_dict(load_scenario("paper-phantom"))
    regions = [
        {
            "shape": "circle",
            "youngs_modulus_kpa": 60.0,
            "centre_mm": [30.0, 60.0],
            "radius_mm": 5.0,
        },
        {"shape": "box", "youngs_modulus_kpa": 45.0, "min_mm": [0.0, 120.0], "max_mm": [80, 150]},
    ]
    mesh3d = {
        **builtin["mesh"],
        "dimension": 3,
        "element_size_mm": 10.0,
        "roller_faces": ["z_max"],
        "sparse_solver": "cholmod",
    }
    interaction = {**builtin["interaction"], "loads": "distributed"}
    with_regions = scenario_to_dict(
        scenario_from_dict(
            {
                **builtin,
                "frame": "LPS",
                "obstacles": [{**builtin["obstacles"][0], "margin_mm": 3.0}],
                "regions": regions,
                "mesh": mesh3d,
                "interaction": interaction,
                "needle": {**builtin["needle"], "bevel_offset_deg": 2.0, "torsion_lag": 0.05},
                "entry": {**builtin["entry"], "region_mm": [[-6.0, 6.0], [-2.0, 2.0]]},
                "target": {
                    **builtin["target"],
                    "alternatives_mm": [builtin["target"]["position_mm"]],
                    "alternative_tolerances_mm": [0.5],
                },
                # one structure of each kind (their files are not read here)
                "structures": [
                    {
                        "kind": "tube",
                        "points_mm": [[40, 50, 5], [50, 52, 5]],
                        "radius_mm": 1.0,
                        "margin_mm": 2.0,
                    },
                    {"kind": "surface", "file": "organ.stl", "frame": "LPS"},
                    {"kind": "label", "file": "case.nrrd", "label": 4},
                ],
            }
        )
    )
    documented = _table_keys(_hook().scenario_table())
    assert len(documented) == len(set(documented))
    assert _dotted(builtin) <= set(documented)  # the built-in scenario's keys
    # and those of regions and of the 3D model, nothing else
    assert set(documented) == _dotted(with_regions)
    assert {
        "mesh.dimension",
        "mesh.mesher",
        "mesh.roller_faces",
    } <= set(documented) - _dotted(builtin)
    assert "interaction.loads" in _dotted(builtin)  # the built-ins spread their loads
    assert "tissue.youngs_modulus_kpa" in documented


def test_the_plan_table_lists_every_top_level_key_of_a_plan_and_no_other(tmp_path, capsys):
    from needlesteer.cli import main

    code = main(
        ["plan", "--planner", "static", "--no-figure", "--no-cache", "--out", str(tmp_path)]
    )
    assert code == 0
    capsys.readouterr()
    plan = json.loads((tmp_path / "plan.json").read_text())
    documented = _table_keys(_hook().plan_table(plan))
    assert documented == list(plan)


def test_a_key_added_to_the_code_but_not_to_the_docs_fails_the_build(monkeypatch):
    hook = _hook()
    monkeypatch.delitem(hook.SCENARIO_KEYS, "tissue.poisson_ratio")
    with pytest.raises(hook.PluginError, match=r"not documented: tissue\.poisson_ratio"):
        hook.scenario_table()
    plan = {key: 0 for key in hook.PLAN_KEYS} | {"new_key": 1}
    with pytest.raises(hook.PluginError, match="not documented: new_key"):
        hook.plan_table(plan)


def test_a_documented_key_the_code_no_longer_writes_fails_the_build(monkeypatch):
    hook = _hook()
    monkeypatch.setitem(hook.SCENARIO_KEYS, "tissue.colour", ("gone", "-"))
    with pytest.raises(hook.PluginError, match=r"no longer written: tissue\.colour"):
        hook.scenario_table()


@pytest.mark.parametrize("page", ["reference/scenario-file.md", "reference/plan-file.md"])
def test_the_format_pages_keep_their_markers(page):
    name, _ = _hook().GENERATORS[page]
    assert f"<!-- generated: {name} -->" in (DOCS / page).read_text(encoding="utf-8")


def test_the_public_api_table_lists_every_public_name():
    import needlesteer

    listed = re.findall(r"^\| \[`(\w+)`\]", _hook().public_api_table(), flags=re.M)
    assert sorted(listed) == sorted(needlesteer._API)


@pytest.mark.slow
def test_the_site_builds_strictly(tmp_path):
    if importlib.util.find_spec("mkdocs") is None:
        pytest.fail("mkdocs is not installed: pip install '.[test]'")
    site = tmp_path / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, f"mkdocs build --strict failed:\n{out.stdout}\n{out.stderr}"
    scenario_page = (site / "reference" / "scenario-file" / "index.html").read_text()
    assert "tissue.youngs_modulus_kpa" in scenario_page
    assert "generated:" not in scenario_page
    assert "tip_arc_depths_mm" in (site / "reference" / "plan-file" / "index.html").read_text()
    benchmarks = (site / "reference" / "benchmarks" / "index.html").read_text()
    assert "Closed loop vs open loop" in benchmarks  # shown from benchmarks/RESULTS.md
    api = (site / "reference" / "api" / "needlesteer" / "index.html").read_text()
    assert 'id="needlesteer.load_scenario"' in api
