"""What every command of the CLI shares: exit codes, the input-error type, output folders,
the tissue model built with the cache flags.

The CLI's own error, :class:`InputError`, carries the lines it prints (``needlesteer:
error: ...``, exit :data:`EXIT_INPUT`); a library :class:`~needlesteer.errors.
NeedlesteerInputError` becomes one with :func:`input_error`. The output folder is made, and
a command's files that exist in it refused, before any work (:func:`prepare_out`). The
tissue cache is opened once a run (:func:`cache`); its warnings go to stderr. Cost: a few
file-system calls; building a model is :meth:`~needlesteer.tissue.model.TissueModel.
from_scenario` (a factorisation, or a cache read).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from needlesteer.errors import NeedlesteerInputError
from needlesteer.scenario import Scenario, ScenarioError, load_scenario

if TYPE_CHECKING:
    from needlesteer.tissue.cache import ComplianceCache
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "DEFAULT_FIT",
    "DEFAULT_SCENARIO",
    "EXIT_BROKEN_PIPE",
    "EXIT_INPUT",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_RESULT",
    "SIMULATION_FIGURES",
    "SIMULATION_FILES",
    "InputError",
    "OutputFormat",
    "Planner",
    "build_model",
    "cache",
    "figures",
    "input_error",
    "keep_cache",
    "load",
    "make_folder",
    "prepare_out",
    "warn",
    "warn_cache",
]

EXIT_OK, EXIT_RESULT, EXIT_INPUT = 0, 1, 2
"""A result that reaches the target; one that does not (the files say why); bad input."""
EXIT_INTERRUPTED = 130  # the shell's convention for SIGINT
EXIT_BROKEN_PIPE = 141  # and for SIGPIPE: the reader of stdout went away
DEFAULT_SCENARIO = "paper-phantom"
DEFAULT_FIT = ("curvature", "friction", "cutting", "axial-loss", "relaxation")

OutputFormat = Literal["table", "json"]
"""What a command prints (``--format``); the files are always written."""
Planner = Literal["dynamic", "static", "rrt", "ao-rrt"]
"""``plan --planner``: the fan aiming where the tissue model moves things, or holding the
tissue still; or a sampling planner on OMPL (RRT, AO-RRT), checked in the tissue model."""
SamplingTissue = Literal["model", "still"]
"""``plan --tissue`` of a sampling planner: check and re-aim its plan by its full insertion
in the tissue model, or hold the tissue still."""

SIMULATION_FILES = ("markers.csv", "simulation.json", "field.vtu")
SIMULATION_FIGURES = ("markers.png", "field.png")


class InputError(Exception):
    """A user's mistake: printed as one line per problem, exit 2."""

    def __init__(self, *lines: str):
        self.lines = lines


def input_error(exc: NeedlesteerInputError, prefix: str = "") -> InputError:
    """The CLI's error for a library's input error: its problems, each after ``prefix``."""
    problems = getattr(exc, "problems", None) or [str(exc)]
    return InputError(*(f"{prefix}{line}" for line in problems))


def warn(line: str) -> None:
    """``needlesteer: warning: <line>`` on stderr."""
    print(f"needlesteer: warning: {line}", file=sys.stderr)


def load(name: str) -> Scenario:
    """A built-in scenario or a TOML file, its problems as an :class:`InputError`."""
    try:
        return load_scenario(name)
    except ScenarioError as exc:
        raise InputError(*exc.problems) from None


def make_folder(folder: Path, flag: str) -> None:
    """Make ``folder`` (a flag's value) and its parents; a file there is an input error."""
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{flag} {str(folder)!r} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(
            f"{flag} {str(folder)!r}: cannot create the folder ({exc.strerror})"
        ) from None


def prepare_out(args: argparse.Namespace, names: Sequence[str]) -> None:
    """The output folder, made; refused before any work if it holds one of ``names`` and
    --overwrite was not given."""
    from needlesteer.output import OutputExistsError, check_replaceable

    out = args.out
    try:
        check_replaceable(out, names, args.overwrite)
    except OutputExistsError as exc:
        raise InputError(f"--out {exc}") from None
    make_folder(out, "--out")


def figures(args: argparse.Namespace, *names: str) -> list[str]:
    """``names``, or none with --no-figure."""
    return [] if args.no_figure else list(names)


def cache(args: argparse.Namespace) -> ComplianceCache | None:
    """The persistent tissue cache the command reads and writes, or None (--no-cache)."""
    from needlesteer.tissue.cache import ComplianceCache, default_cache_dir

    if getattr(args, "no_cache", False):
        return None
    if getattr(args, "_cache", None) is None:
        folder = getattr(args, "cache", None)
        if folder is not None:
            make_folder(folder, "--cache")
        folder = folder or default_cache_dir()
        if folder.exists() and not folder.is_dir():
            print(
                f"needlesteer: warning: the tissue cache {folder} is a file, not a folder: "
                "no cache this run",
                file=sys.stderr,
            )
            args.no_cache = True
            return None
        args._cache = ComplianceCache(folder)
    found: ComplianceCache = args._cache
    return found


def build_model(
    scenario: Scenario, args: argparse.Namespace, share: TissueModel | None = None
) -> TissueModel:
    """The scenario's tissue model, its compliance read from the cache when there is one."""
    from needlesteer.tissue import MeshError
    from needlesteer.tissue.model import TissueModel

    opened = cache(args)
    try:
        model = TissueModel.from_scenario(scenario, share=share, cache=opened)
    except MeshError as exc:
        raise InputError(str(exc)) from None
    warn_cache(opened)
    return model


def keep_cache(args: argparse.Namespace, *models: Any) -> None:
    """Write the models' compliance back to the cache (when they added columns)."""
    opened = cache(args)
    if opened is None:
        return
    for model in models:
        if model is not None:
            opened.store(model.fingerprint, model.compliance)
    warn_cache(opened)


def warn_cache(opened: ComplianceCache | None) -> None:
    """The cache's warnings on stderr, then forgotten."""
    if opened is not None:
        for line in opened.warnings:
            warn(line)
        opened.warnings.clear()
