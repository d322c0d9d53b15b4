"""The ``needlesteer`` command line. ``main(argv=None) -> int``; one subcommand, one library call.

Exit codes: 0 a plan that reaches the target, 1 a result that does not (infeasible target,
collision: the plan file still says why), 2 bad input (one line per problem, no traceback),
130 interrupted, 141 stdout closed early.

The argument tree is :mod:`needlesteer.cli.parser`; each command is a module (``plan``,
``simulate``, ``calibrate``, ``closed_loop``, ``reach`` with ``evaluate``, ``reproduce``,
``scenarios``, ``study``, ``cache``) whose ``cmd_<name>(args) -> int`` reads the flags, calls
the library and writes the files; :mod:`needlesteer.cli.report` prints the tables and
:mod:`needlesteer.cli.common` holds what they share. ``python -m needlesteer.cli`` runs
:func:`main`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable, Sequence

from needlesteer.cli.cache import cmd_cache
from needlesteer.cli.calibrate import cmd_calibrate
from needlesteer.cli.closed_loop import cmd_closed_loop
from needlesteer.cli.common import (
    EXIT_BROKEN_PIPE,
    EXIT_INPUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RESULT,
    InputError,
)
from needlesteer.cli.parser import build_parser, join_negative_lists
from needlesteer.cli.plan import cmd_plan
from needlesteer.cli.reach import cmd_evaluate, cmd_reach
from needlesteer.cli.reproduce import cmd_reproduce
from needlesteer.cli.scenarios import cmd_scenarios
from needlesteer.cli.simulate import cmd_simulate
from needlesteer.cli.study import cmd_study

__all__ = [
    "COMMANDS",
    "EXIT_BROKEN_PIPE",
    "EXIT_INPUT",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_RESULT",
    "main",
]

COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "plan": cmd_plan,
    "evaluate": cmd_evaluate,
    "reach": cmd_reach,
    "simulate": cmd_simulate,
    "calibrate": cmd_calibrate,
    "reproduce": cmd_reproduce,
    "closed-loop": cmd_closed_loop,
    "scenarios": cmd_scenarios,
    "study": cmd_study,
    "cache": cmd_cache,
}
"""The command each subcommand name runs."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    parser = build_parser()
    argv = join_negative_lists(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error already printed
        return int(exc.code) if isinstance(exc.code, int) else EXIT_INPUT
    try:
        return COMMANDS[args.command](args)
    except InputError as exc:
        for line in exc.lines:
            print(f"needlesteer: error: {line}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # stdout closed early (| head): the files are written; be quiet
        with contextlib.suppress(OSError, AttributeError, ValueError):  # no real stdout
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # a file that cannot be written: a full disk, no permission
        where = f" {exc.filename}" if exc.filename else ""
        print(f"needlesteer: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:  # every file is written whole or not at all: nothing to undo
        print("\nneedlesteer: error: interrupted; no file was left half-written", file=sys.stderr)
        return EXIT_INTERRUPTED
