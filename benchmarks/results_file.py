"""Write one benchmark's section of RESULTS.md, leaving the other sections as they are."""

from __future__ import annotations

from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
HEADER = "# Benchmarks\n\nEach section is written by the script it names, with its command.\n"


def update_section(name: str, text: str) -> None:
    """Replace the section between ``<!-- begin name -->`` and ``<!-- end name -->``."""
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    old = RESULTS.read_text(encoding="utf-8") if RESULTS.exists() else HEADER
    if not old.startswith("# Benchmarks"):
        old = HEADER
    block = f"{begin}\n{text.strip()}\n{end}"
    if begin in old and end in old:
        head, rest = old.split(begin, 1)
        _, tail = rest.split(end, 1)
        new = head + block + tail
    else:
        new = old.rstrip() + "\n\n" + block + "\n"
    RESULTS.write_text(new, encoding="utf-8")


def machine_line() -> str:
    """The machine a section was measured on, and the day."""
    import os
    import platform
    import time

    return (
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}, Python {platform.python_version()}; {time.strftime('%Y-%m-%d')}"
    )


def load_note(at_start: float) -> str:
    """The machine's 1-minute load average at a run's start and end (2 is both cores of
    this machine busy: times are then longer; ratios measured in one run are not)."""
    import os

    return f"load average {at_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
