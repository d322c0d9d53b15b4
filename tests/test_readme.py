"""The README: short, its set-up commands verbatim, its links alive, its Python example true."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TEXT = README.read_text(encoding="utf-8")

INSTALL_AND_RUN = "pip install . && needlesteer plan"
INSTALL_AND_TEST = "pip install '.[test]' && pytest"

FENCE = re.compile(r"^```(\w*)\n(.*?)^```$", re.M | re.S)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _blocks(language: str, text: str = TEXT) -> list[str]:
    return [body for lang, body in FENCE.findall(text) if lang == language]


def test_the_readme_is_at_most_10_kb():
    assert len(README.read_bytes()) <= 10240


@pytest.mark.parametrize("command", [INSTALL_AND_RUN, INSTALL_AND_TEST])
def test_the_set_up_commands_are_verbatim_in_a_block_of_their_own(command):
    assert f"```\n{command}\n```" in TEXT


def test_ci_runs_the_readmes_test_command():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert INSTALL_AND_TEST in ci.splitlines()


def test_every_relative_link_points_at_a_file_that_exists():
    targets = [t for t in LINK.findall(TEXT) if not re.match(r"[a-z]+:|#", t)]
    assert targets, "the README links nothing"
    missing = [t for t in targets if not (ROOT / t.split("#")[0]).exists()]
    assert not missing, f"README links to files that do not exist: {missing}"


def test_the_readme_quotes_no_timing():
    timings = re.findall(r"\b\d+(?:\.\d+)? ?(?:ms|s|seconds|minutes)\b", TEXT)
    assert not timings, f"timings belong in benchmarks/RESULTS.md, linked: {timings}"


def test_the_quickstart_python_is_the_same_in_the_docs():
    (code,) = _blocks("python")
    quickstart = (ROOT / "docs" / "getting-started" / "quickstart.md").read_text(encoding="utf-8")
    assert code in _blocks("python", quickstart)


@pytest.mark.slow
def test_the_python_quickstart_runs_and_prints_what_the_readme_says(tmp_path):
    (code,) = _blocks("python")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"  # the golden outputs' setting: the last digit does not move
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 2, out.stdout
    assert lines[0].startswith("reached "), lines[0]
    for line in lines:
        assert f"`{line}`" in TEXT, f"the README does not say it prints {line!r}"
    predicted, executed = (float(line.split()[-2]) for line in lines)
    assert predicted < 0.5  # the paper phantom's tolerance
    assert executed < 0.5
