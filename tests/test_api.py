"""The public API: ``import needlesteer as ns`` gives what a notebook needs, by lazy import."""

from __future__ import annotations

import subprocess
import sys

import pytest

import needlesteer as ns


@pytest.mark.parametrize("name", sorted(set(ns.__all__) - {"__version__"}))
def test_every_public_name_resolves_and_is_documented(name):
    value = getattr(ns, name)
    assert value is getattr(ns, name)  # kept after the first import
    assert (value.__doc__ or "").strip(), f"needlesteer.{name} has no docstring"
    assert name in dir(ns)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'plan_everything'"):
        _ = ns.plan_everything


def test_importing_the_package_loads_no_numerical_library():
    code = (
        "import sys, needlesteer\n"
        "heavy = [m for m in ('scipy', 'matplotlib', 'skfem', 'numpy') if m in sys.modules]\n"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_the_issues_one_liner_plans_dynamically():
    plan = ns.plan_dynamic(ns.load_scenario("paper-phantom"))
    assert plan.planner == "dynamic"
    assert plan.status == "reached"
    assert plan.target_error_mm < ns.load_scenario("paper-phantom").tolerance_mm


def test_all_lists_exactly_the_lazy_names():
    assert set(ns.__all__) == {"__version__", *ns._API}
