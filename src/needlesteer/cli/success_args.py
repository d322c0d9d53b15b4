"""``plan --uncertainty N``: the plan's probability of success in N drawn worlds.

The flags (:func:`add_success_arguments`), their checks and the distribution they say
(:func:`uncertainty_from_arguments`: ``--uncertainty-fraction F``, uniform factors within
+-F as ``--perturb``, or ``--uncertainty-from calibration.json``, normals at its fitted
values with its standard errors and correlation, or the scenario's ``[uncertainty]`` table),
and the run (:func:`estimate_and_write`: the estimate by
:func:`needlesteer.success.success_probability`, ``success.json``, one line printed). Cost:
the checks a file read; the run N tissue-model insertions.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from needlesteer.cli.common import InputError

if TYPE_CHECKING:
    from needlesteer.planning import PlanResult
    from needlesteer.progress import Progress
    from needlesteer.scenario import Scenario
    from needlesteer.se3 import FloatArray
    from needlesteer.tissue.model import TissueModel
    from needlesteer.uncertainty import Uncertainty

__all__ = ["add_success_arguments", "estimate_and_write", "uncertainty_from_arguments"]

SUCCESS_FILE = "success.json"


def add_success_arguments(plan: argparse.ArgumentParser) -> None:
    """The probability-of-success flags of ``plan``."""
    from needlesteer.cli.parser import float_in, int_in  # the parser imports this module

    group = plan.add_argument_group("probability of success (--uncertainty N)")
    group.add_argument(
        "--uncertainty",
        type=int_in(1, 100_000, "--uncertainty"),
        metavar="N",
        help="execute the plan in N worlds drawn from the uncertainty and write "
        f"{SUCCESS_FILE}: P(within the tolerance and no collision), its Wilson interval, "
        "the error and clearance distributions and what the failures depend on",
    )
    group.add_argument(
        "--uncertainty-fraction",
        type=float_in(0.0, 0.99, "--uncertainty-fraction"),
        metavar="F",
        help="curvature, modulus, friction and axial loss each by a uniform factor within "
        "+-F, as --perturb (default: the scenario's [uncertainty] table, else 0.3)",
    )
    group.add_argument(
        "--uncertainty-from",
        type=Path,
        metavar="CALIBRATION",
        help="a calibration.json: its fitted parameters, normal at their values with their "
        "standard errors and correlation",
    )
    group.add_argument(
        "--uncertainty-seed",
        type=int_in(0, 2**63 - 1, "--uncertainty-seed"),
        metavar="S",
        help="seed of the drawn worlds (default 0): the same seed, the same success.json",
    )
    from needlesteer.cli.robust_args import add_robust_arguments

    add_robust_arguments(plan)


def uncertainty_from_arguments(args: argparse.Namespace, scenario: Scenario) -> Uncertainty | None:
    """The distribution the flags say (None without ``--uncertainty`` or ``--robust``): a
    calibration's (``--uncertainty-from``), uniform factors (``--uncertainty-fraction``), else the
    scenario's ``[uncertainty]`` table, else factors within +-30 %. Refuses flags that would
    do nothing and a file that is not a calibration, by name."""
    from needlesteer.uncertainty import Uncertainty, UncertaintyError

    given = [
        flag
        for flag, value in (
            ("--uncertainty-fraction", args.uncertainty_fraction),
            ("--uncertainty-from", args.uncertainty_from),
            ("--uncertainty-seed", args.uncertainty_seed),
        )
        if value is not None
    ]
    if args.uncertainty is None and not getattr(args, "robust", False):
        if given:
            raise InputError(
                f"{', '.join(given)} set(s) the drawn worlds: add --uncertainty N or --robust"
            )
        return None
    if args.uncertainty_fraction is not None and args.uncertainty_from is not None:
        raise InputError("--uncertainty-fraction and --uncertainty-from: give one of them")
    if args.uncertainty_from is None:
        own = Uncertainty.from_scenario(scenario)
        if own is not None and args.uncertainty_fraction is None:
            return own  # the scenario's [uncertainty] table
        fraction = 0.3 if args.uncertainty_fraction is None else args.uncertainty_fraction
        return Uncertainty.perturbation(fraction)
    path = args.uncertainty_from
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"--uncertainty-from {path}: cannot read the file ({exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"--uncertainty-from {path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or "parameters" not in data or "correlation" not in data:
        raise InputError(
            f"--uncertainty-from {path}: not a calibration.json (no parameters and "
            "correlation): write one with needlesteer calibrate"
        )
    try:
        return Uncertainty.from_calibration(data)
    except (UncertaintyError, KeyError, TypeError, ValueError) as exc:
        problem = exc.problems[0] if isinstance(exc, UncertaintyError) else repr(exc)
        raise InputError(f"--uncertainty-from {path}: {problem}") from None


def estimate_and_write(
    args: argparse.Namespace,
    scenario: Scenario,
    result: PlanResult,
    model: TissueModel,
    uncertainty: Uncertainty,
    base_travel_mm: FloatArray,
    bar: Progress,
) -> str:
    """The plan's probability of success, written to ``success.json``; its path."""
    from needlesteer.output import write_json_atomic
    from needlesteer.success import success_probability

    n = args.uncertainty
    seed = 0 if args.uncertainty_seed is None else args.uncertainty_seed

    def tick(i: int, total: int) -> None:
        bar.phase(f"executing the plan in drawn worlds, {i}/{total}")

    estimate = success_probability(
        result, scenario, model, uncertainty, n, np.random.default_rng(seed),
        np.asarray(base_travel_mm, dtype=np.float64), progress=tick,
    )  # fmt: skip
    content = _content(estimate, uncertainty, seed)
    path = args.out / SUCCESS_FILE
    write_json_atomic(path, content)
    lo, hi = estimate.interval
    top = estimate.sensitivity()[0]["parameter"] if estimate.outcomes[0].drawn else "-"
    print(
        f"success       P = {estimate.probability:.3f} ({100 * estimate.level:.0f} % Wilson "
        f"{lo:.3f}-{hi:.3f}) in {n} drawn worlds, {estimate.collisions} collision(s); the "
        f"target error depends most on {top}"
    )
    return str(path)


def _content(estimate: Any, uncertainty: Uncertainty, seed: int) -> dict[str, Any]:
    """success.json: the estimate, its interval, the distributions, every draw."""
    from needlesteer.json_values import finite_or_none

    errors = np.array([o.target_error_mm for o in estimate.outcomes])
    clear = np.array([o.clearance_mm for o in estimate.outcomes])

    def spread(a: np.ndarray) -> dict[str, Any]:
        finite = a[np.isfinite(a)]
        if not len(finite):
            return {"median": None, "p10": None, "p90": None, "max": None}
        return {
            k: finite_or_none(float(v))
            for k, v in (
                ("median", np.median(finite)),
                ("p10", np.percentile(finite, 10)),
                ("p90", np.percentile(finite, 90)),
                ("max", finite.max()),
            )
        }

    lo, hi = estimate.interval
    return {
        "n": estimate.n,
        "seed": seed,
        "success": "target within the tolerance when the tip stops, and every obstacle "
        "clear of the needle's axis by its own and the needle's radius",
        "tolerance_mm": estimate.tolerance_mm,
        "successes": estimate.successes,
        "collisions": estimate.collisions,
        "probability": estimate.probability,
        "interval": {"method": "wilson", "level": estimate.level, "low": lo, "high": hi},
        "target_error_mm": spread(errors),
        "clearance_beyond_need_mm": spread(clear),
        "sensitivity": [
            {k: finite_or_none(v) if isinstance(v, float) else v for k, v in row.items()}
            for row in estimate.sensitivity()
        ],
        "uncertainty": {
            name: {"kind": d.kind, "a": d.a, "b": d.b, "relative": d.relative}
            for name, d in uncertainty.distributions.items()
        },
        "correlation": None
        if uncertainty.correlation is None
        else np.asarray(uncertainty.correlation, dtype=float).tolist(),
        "draws": [
            {
                "drawn": o.drawn,
                "target_error_mm": finite_or_none(o.target_error_mm),
                "clearance_beyond_need_mm": finite_or_none(o.clearance_mm),
                "closest": o.closest,
                "success": o.success,
            }
            for o in estimate.outcomes
        ],
    }
