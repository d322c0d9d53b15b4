"""Progress on stderr: a bar on a terminal, plain periodic lines in a log, on every long
command."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from test_simulate_cli import _scenario

from needlesteer.cli import main
from needlesteer.progress import PERIOD_ENV, Progress


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_a_line_at_most_every_period() -> None:
    log, clock = io.StringIO(), _Clock()
    p = Progress("simulate", total=100, stream=log, period_s=5.0, clock=clock)
    for i in range(1, 101):
        clock.t = 0.1 * i  # 10 s in all: a line at 5 s and at 10 s
        p.update(i)
    p.close()
    lines = log.getvalue().splitlines()
    assert lines == [
        "needlesteer: simulate: 50/100 steps (50 %), 5 s",
        "needlesteer: simulate: 100/100 steps (100 %), 10 s",
    ]


def test_phases_and_notes_are_said() -> None:
    log, clock = io.StringIO(), _Clock()
    p = Progress("calibrate", unit="simulation", stream=log, period_s=1.0, clock=clock)
    clock.t = 2.0
    p.update(7, "misfit 3.2")
    clock.t = 4.0
    p.phase("the covariance")
    assert log.getvalue().splitlines() == [
        "needlesteer: calibrate: misfit 3.2, 2 s",
        "needlesteer: calibrate: the covariance, 4 s",
    ]


def test_a_terminal_gets_a_bar_that_goes_away() -> None:
    term = _Terminal()
    with Progress("simulate", total=10, stream=term) as p:
        for i in range(1, 11):
            p.update(i)
    text = term.getvalue()
    assert "needlesteer: simulate" in text and "/10 [" in text  # a bar with its count
    assert "\n" not in text  # redrawn in place, not a line per update
    assert text.rstrip(" \r").endswith("\r") or text.endswith("\r")  # wiped at the end


@pytest.mark.parametrize(
    "argv",
    [
        pytest.param(["simulate", "--bevel-deg", "0,180", "--lengths-mm", "20,10"], id="simulate"),
        pytest.param(["plan"], id="plan"),
    ],
)
def test_long_commands_say_what_they_do_in_a_log(
    argv: list[str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(PERIOD_ENV, "0")  # every update: the commands are quick here
    scenario = str(_scenario(tmp_path))
    rc = main([argv[0], scenario, *argv[1:], "--out", str(tmp_path / "o"), "--no-figure"])
    err = capsys.readouterr().err
    assert rc == 0, err
    lines = [line for line in err.splitlines() if line.startswith(f"needlesteer: {argv[0]}:")]
    assert len(lines) >= 2, err
    assert all("\r" not in line for line in lines)
