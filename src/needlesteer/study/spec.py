"""A study file (``STUDY.toml``): what a study runs, read and checked before any work.

A study is one of three kinds, each a set of independent tasks
(:mod:`needlesteer.study.tasks`)::

    kind = "planners"            # planners | closed-loop | success
    name = "planner comparison"
    seed = 0                     # every draw of the study comes from it
    scenario = "paper-phantom"   # a built-in name or a TOML file (relative to this file)
    count = 100                  # planners, closed-loop: random scenarios; success: worlds
    tolerance_mm = 1.0           # success: the tip this near the target (default: the
                                 # scenario's tolerance) and no collision

    [worlds]                     # where the plans are executed
    pool = 12                    # planners, closed-loop: distinct worlds, drawn once
    per_scenario = 3             # planners: worlds of the pool each scenario meets
    fraction = 0.3               # curvature, modulus, friction, axial loss each +-30 %

    [uncertainty.modulus]        # in place of fraction: the scenario file's table
    kind = "normal"
    mean = 1.0
    sd = 0.1
    relative = true

    [planners]                   # planners: which, and the sampling planners' seed
    names = ["static", "dynamic", "dynamic, aim cost", "rrt"]
    sampling_seed = 1

    [closed_loop]                # closed-loop: the planner, the camera, the needle's errors
    planner = "dynamic"
    noise_mm = 0.2
    rate_hz = 12
    needle_errors = false

    [success]                    # success: the plan whose probability of success is drawn
    planner = "dynamic"
    level = 0.95

The worlds' distribution is the study's ``[uncertainty]`` table, else ``worlds.fraction``,
else the scenario's own ``[uncertainty]`` table, else +-30 %. Every problem of the file is
reported together, one line each naming the field, its value and what is allowed
(:class:`StudyError`). :attr:`StudySpec.identity` is a hash of everything the results
depend on (the scenario's whole table, the distribution, the package version): a study's
output folder holds the runs of one identity only.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

from needlesteer import __version__
from needlesteer.errors import NeedlesteerInputError
from needlesteer.scenario import Scenario, ScenarioError, load_scenario, scenario_to_dict
from needlesteer.scenario.table import TableReader
from needlesteer.scenario.uncertainty_table import read_uncertainty, uncertainty_table
from needlesteer.uncertainty import Distribution, Uncertainty, UncertaintyError

__all__ = ["KINDS", "PLANNER_NAMES", "StudyError", "StudySpec", "read_study", "study_from_dict"]

StudyKind = Literal["planners", "closed-loop", "success"]
KINDS: tuple[StudyKind, ...] = ("planners", "closed-loop", "success")
"""The kinds of study (module docstring)."""

PLANNER_NAMES = ("static", "dynamic", "dynamic, aim cost", "rrt", "ao-rrt", "robust")
"""The planners a study may run (:data:`needlesteer.study.runner.PLANNERS`)."""

_TOP = [
    "kind",
    "name",
    "seed",
    "scenario",
    "count",
    "tolerance_mm",
    "worlds",
    "uncertainty",
    "planners",
    "closed_loop",
    "success",
]


class StudyError(NeedlesteerInputError):
    """A study file that cannot be run; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class StudySpec:
    """A checked study (module docstring). ``uncertainty`` is the worlds' distribution;
    ``options`` the kind's table as read (planner names, camera, level)."""

    kind: StudyKind
    name: str
    seed: int
    scenario: Scenario
    count: int
    pool: int
    per_scenario: int
    uncertainty: Uncertainty
    options: dict[str, Any]
    tolerance_mm: float

    @property
    def identity(self) -> str:
        """A hash of everything the study's results depend on (module docstring)."""
        table = {
            "kind": self.kind,
            "seed": self.seed,
            "count": self.count,
            "pool": self.pool,
            "per_scenario": self.per_scenario,
            "tolerance_mm": self.tolerance_mm,
            "options": self.options,
            "scenario": scenario_to_dict(self.scenario),
            "uncertainty": _distribution_table(self.uncertainty),
            "version": __version__,
        }
        text = json.dumps(table, sort_keys=True, default=_plain)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(value: Any) -> Any:
    """A numpy value or array as JSON has it."""
    return value.tolist() if hasattr(value, "tolist") else str(value)


def _distribution_table(u: Uncertainty) -> dict[str, Any]:
    table: dict[str, Any] = {n: [d.kind, d.a, d.b, d.relative] for n, d in u.distributions.items()}
    if u.correlation is not None:
        table["correlation"] = _plain(u.correlation)
    return table


def read_study(path: Path) -> StudySpec:
    """Read and check a study file.

    Raises
    ------
    StudyError
        An unreadable file, malformed TOML, or any field that is not allowed (all at once,
        each line beginning with the file's name).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise StudyError([f"{path}: cannot be read: {exc.strerror or exc}"]) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise StudyError([f"{path}: not valid TOML: {exc}"]) from None
    try:
        return study_from_dict(data, path.parent)
    except StudyError as exc:
        raise StudyError([f"{path}: {p}" for p in exc.problems]) from None


def study_from_dict(data: dict[str, Any], folder: Path = Path(".")) -> StudySpec:
    """A study from its table (as :func:`read_study` reads it); a scenario file named in
    it is found relative to ``folder``."""
    problems: list[str] = []
    top = TableReader(data, "", problems, _TOP)
    kind = cast(StudyKind, top.string("kind", "the kind of study", choices=KINDS))
    name = top.string("name", "the study's name", default=kind or "study")
    seed = int(_nan0(top.number("seed", "the study's seed", default=0, ge=0, integer=True)))
    count = int(_nan0(top.number("count", "scenarios or worlds", ge=1, integer=True)))
    scenario = _scenario(
        top.string("scenario", "a scenario", default="paper-phantom"), folder, problems
    )
    worlds = TableReader(
        data.get("worlds", {}), "worlds", problems, ["pool", "per_scenario", "fraction"]
    )
    pool = int(_nan0(worlds.number("pool", "distinct worlds", default=12, ge=1, integer=True)))
    per = int(
        _nan0(worlds.number("per_scenario", "worlds per scenario", default=3, ge=1, integer=True))
    )
    if kind == "planners" and per > pool:
        worlds.problem("worlds.per_scenario", per, f"must be <= worlds.pool ({pool})")
    fraction = -1.0  # not given
    if "fraction" in worlds.data:
        fraction = _nan0(worlds.number("fraction", "the worlds' +- fraction", ge=0.0, lt=1.0))
    worlds.finish()
    options = _options(kind, data, problems)
    uncertainty = _uncertainty(data, fraction, scenario, problems)
    own = scenario.tolerance_mm if scenario is not None else 1.0
    tolerance = top.number("tolerance_mm", "a success's target error", default=own, gt=0.0)
    top.finish()
    if problems or scenario is None or uncertainty is None:
        raise StudyError(problems or ["study: nothing to run"])
    return StudySpec(kind, name, seed, scenario, count, pool, per, uncertainty, options, tolerance)


def _nan0(x: float) -> float:
    return 0.0 if x != x else x


def _scenario(ref: str, folder: Path, problems: list[str]) -> Scenario | None:
    if not ref:
        return None
    path = folder / ref
    try:
        return load_scenario(path if path.exists() else ref)
    except ScenarioError as exc:
        problems += [f"scenario: {line}" for line in exc.problems]
        return None


def _uncertainty(
    data: dict[str, Any], fraction: float, scenario: Scenario | None, problems: list[str]
) -> Uncertainty | None:
    """The worlds' distribution (module docstring's order of precedence)."""
    try:
        if "uncertainty" in data:
            if fraction >= 0.0:
                problems.append("worlds.fraction and [uncertainty] are both given: keep one")
            before = len(problems)
            params = read_uncertainty(data["uncertainty"], problems)
            if not params and len(problems) == before:
                problems.append("[uncertainty] names no parameter")
                return None
            return Uncertainty({p.name: Distribution(p.kind, p.a, p.b, p.relative) for p in params})
        if fraction >= 0.0:
            return Uncertainty.perturbation(fraction)
        own = Uncertainty.from_scenario(scenario) if scenario is not None else None
        return own or Uncertainty.perturbation(0.3)
    except UncertaintyError as exc:
        problems += exc.problems
        return None


def _options(kind: str, data: dict[str, Any], problems: list[str]) -> dict[str, Any]:
    """The kind's own table, checked; tables of another kind are refused."""
    for other in ("planners", "closed_loop", "success"):
        if other in data and other.replace("_", "-") != kind:
            problems.append(f"[{other}] is not a table of a {kind or 'this'} study")
    if kind == "planners":
        t = TableReader(data.get("planners", {}), "planners", problems, ["names", "sampling_seed"])
        names = t.data.get("names", ["static", "dynamic", "dynamic, aim cost", "rrt"])
        bad = [n for n in names if n not in PLANNER_NAMES] if isinstance(names, list) else names
        if not isinstance(names, list) or bad or not names or len(set(names)) < len(names):
            t.problem(
                "planners.names",
                bad or names,
                f"must be a list of distinct planners from {', '.join(PLANNER_NAMES)}",
            )
        seed = t.number(
            "sampling_seed", "the sampling planners' seed", default=1, ge=0, integer=True
        )
        t.finish()
        return {
            "names": list(names) if isinstance(names, list) else [],
            "sampling_seed": int(_nan0(seed)),
        }
    if kind == "closed-loop":
        t = TableReader(
            data.get("closed_loop", {}),
            "closed_loop",
            problems,
            ["planner", "noise_mm", "rate_hz", "needle_errors"],
        )
        out = {
            "planner": t.string(
                "planner", "the planner", default="dynamic", choices=("dynamic", "rrt")
            ),
            "noise_mm": t.number("noise_mm", "the camera's noise", default=0.2, ge=0.0),
            "rate_hz": t.number("rate_hz", "the camera's rate", default=12.0, gt=0.0),
            "needle_errors": _flag(t, "needle_errors"),
        }
        t.finish()
        return out
    if kind == "success":
        t = TableReader(data.get("success", {}), "success", problems, ["planner", "level"])
        out = {
            "planner": t.string(
                "planner",
                "the planner",
                default="dynamic",
                choices=tuple(p for p in PLANNER_NAMES if p != "robust"),
            ),
            "level": t.number("level", "the interval's level", default=0.95, gt=0.0, lt=1.0),
        }
        t.finish()
        return out
    return {}


def _flag(t: TableReader, key: str) -> bool:
    value = t.data.get(key, False)
    if not isinstance(value, bool):
        t.problem(t.name(key), value, "must be true or false")
        return False
    return value


def uncertainty_of(spec: StudySpec) -> dict[str, Any]:
    """The worlds' distribution as a scenario's ``[uncertainty]`` table (for the record)."""
    from needlesteer.scenario.values import UncertainParameter

    return uncertainty_table(
        tuple(
            UncertainParameter(n, d.kind, d.a, d.b, d.relative)
            for n, d in spec.uncertainty.distributions.items()
        )
    )
