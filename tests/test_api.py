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


def test_no_public_name_is_also_a_submodule():
    """Importing ``needlesteer.X`` sets the attribute X to the module: a lazy name X would
    then be the module, not the function (``ns.simulate`` was, once ``needlesteer.plot``
    had been imported)."""
    import importlib.util

    shadowed = [n for n in ns._API if importlib.util.find_spec(f"needlesteer.{n}") is not None]
    assert not shadowed


def test_a_public_name_survives_the_import_of_every_module():
    import needlesteer.calibration
    import needlesteer.plot
    import needlesteer.simulate  # noqa: F401

    assert callable(ns.calibrate) and ns.calibrate.__name__ == "calibrate"
    assert ns.simulate_in_tissue.__name__ == "simulate_in_tissue"
