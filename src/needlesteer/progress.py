"""Progress of the command line's long work, on stderr.

On a terminal a tqdm bar (redrawn in place, gone when the work ends); anywhere else (a log
file, CI, a pipe) plain lines ``needlesteer: TASK: ...``, one at most every
``NEEDLESTEER_PROGRESS_SECONDS`` seconds (default 5; 0 prints every update), so that a log
shows the work is alive without filling up. Only the CLI uses this module: the library
reports progress through callbacks and never prints.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

__all__ = ["PERIOD_ENV", "Progress"]

PERIOD_ENV = "NEEDLESTEER_PROGRESS_SECONDS"
_DEFAULT_PERIOD_S = 5.0


def _period_s() -> float:
    text = os.environ.get(PERIOD_ENV, "").strip()
    try:
        value = float(text) if text else _DEFAULT_PERIOD_S
    except ValueError:
        return _DEFAULT_PERIOD_S
    return value if math.isfinite(value) and value >= 0 else _DEFAULT_PERIOD_S


class Progress:
    """The progress of one task: ``update(done, note)`` with a known ``total``, or
    ``phase(text)`` for work in named stages; ``close()`` at the end (or use ``with``).

    Parameters
    ----------
    task : str
        What is being done, e.g. ``simulate``.
    total : int, optional
        The count ``done`` goes to, when there is one.
    unit : str
        What is counted (``step``, ``simulation``).
    stream : text file, optional
        Default ``sys.stderr``.
    clock : callable, optional
        Seconds, monotonic (a test's clock).

    Examples
    --------
    >>> import io
    >>> log = io.StringIO()
    >>> with Progress("simulate", total=4, stream=log, period_s=0.0) as p:
    ...     for i in range(1, 5):
    ...         p.update(i)
    >>> log.getvalue().splitlines()[-1].startswith("needlesteer: simulate: 4/4 steps (100 %)")
    True
    """

    def __init__(
        self,
        task: str,
        total: int | None = None,
        unit: str = "step",
        stream: TextIO | None = None,
        period_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.task = task
        self.total = total
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.period_s = _period_s() if period_s is None else period_s
        self.clock = clock
        self._start = self._last = clock()
        self._done = 0
        self._note = ""
        self._bar: Any = None
        if _is_terminal(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(
                total=total,
                desc=f"needlesteer: {task}",
                unit=unit,
                file=self.stream,
                leave=False,
                dynamic_ncols=True,
            )

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, done: int, note: str = "", total: int | None = None) -> None:
        """``done`` of ``total`` units are done (``total`` given here if it was not known at
        the start); ``note``: a word on the state."""
        self._done, self._note = done, note
        if total is not None and total != self.total:
            self.total = total
            if self._bar is not None:
                self._bar.total = total
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(done - self._bar.n)
            return
        self._line()

    def phase(self, text: str) -> None:
        """The task has moved on to ``text``."""
        self._note = text
        if self._bar is not None:
            self._bar.set_description_str(f"needlesteer: {self.task}: {text}")
            return
        self._line()

    def close(self) -> None:
        """End the bar (on a terminal)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def _line(self) -> None:
        now = self.clock()
        if now - self._last < self.period_s:
            return
        self._last = now
        parts = []
        if self.total:
            pct = 100.0 * self._done / self.total
            parts.append(f"{self._done}/{self.total} {self.unit}s ({pct:.0f} %)")
        if self._note:
            parts.append(self._note)
        parts.append(f"{now - self._start:.0f} s")
        print(f"needlesteer: {self.task}: {', '.join(parts)}", file=self.stream, flush=True)


def _is_terminal(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
