"""The test command also lints and type-checks, so neither can rot (STYLE.md, Tools)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, check=False
    )


def test_ruff_lint_is_clean() -> None:
    result = _run("ruff", "check", "src", "tests", "benchmarks", "examples")
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format_is_clean() -> None:
    result = _run("ruff", "format", "--check", "src", "tests", "benchmarks", "examples")
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_strict_is_clean() -> None:
    if shutil.which("mypy") is None and _run("mypy", "--version").returncode != 0:
        pytest.fail("mypy is not installed: pip install '.[test]'")
    result = _run("mypy", "src/needlesteer")
    assert result.returncode == 0, result.stdout + result.stderr


def test_no_test_depends_on_the_machines_speed() -> None:
    """Hypothesis's per-example deadline failed a test on a loaded machine (236 ms > 200 ms):
    no test may judge the machine, so no deadline, in either profile, no clock, and no
    subprocess timeout (a slow machine would fail it)."""
    from hypothesis import settings

    assert settings().deadline is None
    for name in ("repeatable", "explore"):
        assert settings.get_profile(name).deadline is None
    timed = [
        f"{p.name}:{i}"
        for p in sorted((ROOT / "tests").glob("test_*.py"))
        if p.name != "test_quality.py"  # this test names what it looks for
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if any(
            clock in line for clock in ("perf_counter", "time.time(", "time.monotonic(", "timeout=")
        )
    ]
    assert not timed, timed


def test_the_long_tests_are_marked_slow() -> None:
    """``pytest -m 'not slow'`` is the quick loop: the long tests carry the marker."""
    marked = sum(
        p.read_text(encoding="utf-8").count("@pytest.mark.slow")
        for p in (ROOT / "tests").glob("test_*.py")
        if p.name != "test_quality.py"
    )
    assert marked >= 20, marked


def test_every_data_file_is_installed_with_the_package() -> None:
    """A file under ``needlesteer/data`` that no package-data pattern names is left out of
    an installed (non-editable) needlesteer: a built-in scenario would not find it."""
    import fnmatch
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = config["tool"]["setuptools"]["package-data"]["needlesteer"]
    package = ROOT / "src" / "needlesteer"
    files = [
        p.relative_to(package).as_posix() for p in (package / "data").rglob("*") if p.is_file()
    ]
    assert files
    left_out = [f for f in files if not any(fnmatch.fnmatch(f, pat) for pat in patterns)]
    assert not left_out, f"add to [tool.setuptools.package-data]: {left_out}"
