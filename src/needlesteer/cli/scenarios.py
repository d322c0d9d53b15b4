"""``needlesteer scenarios``: the built-in scenarios, one line each with its description.

Cost: every built-in scenario file read once.
"""

from __future__ import annotations

import argparse

from needlesteer.cli.common import EXIT_OK
from needlesteer.scenario import builtin_scenarios, load_scenario

__all__ = ["cmd_scenarios"]


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Run ``needlesteer scenarios``; the exit code."""
    for name in builtin_scenarios():
        print(f"{name:22s} {load_scenario(name).description}")
    return EXIT_OK
