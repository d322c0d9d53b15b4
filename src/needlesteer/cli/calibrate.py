"""``needlesteer calibrate``: fit scenario parameters to recorded insertions.

Every recording is read and checked against the scenario (markers, depths, the fit's
ranges) before the fit, all problems together; the fit is
:func:`needlesteer.calibration.calibrate` (bounded least squares, one tissue simulation a
recording an evaluation, at most ``--max-evaluations``), written as calibrated.toml and
calibration.json (:mod:`needlesteer.io.calibration_file`) and calibration.png.
"""

from __future__ import annotations

import argparse
from typing import Any

from needlesteer.cli.common import (
    DEFAULT_SCENARIO,
    EXIT_OK,
    InputError,
    cache,
    figures,
    input_error,
    load,
    prepare_out,
    warn,
)
from needlesteer.cli.report import print_calibration, print_json
from needlesteer.execute import ExecutionError, check_path_in_tissue
from needlesteer.progress import Progress
from needlesteer.scenario import Scenario

__all__ = ["cmd_calibrate"]


def _recordings(args: argparse.Namespace) -> list[Any]:
    """Every --observations file read; the problems of all of them together."""
    from needlesteer.observations import ObservationError, load_observations

    recordings = []
    problems: list[str] = []
    for name in args.observations:
        try:
            recordings.append(load_observations(name))
        except ObservationError as exc:
            problems += exc.problems
    if problems:
        raise InputError(*problems)
    return recordings


def _fit_names(args: argparse.Namespace) -> list[str]:
    """The --fit parameters, each one the calibration knows."""
    from needlesteer.calibration import PARAMETERS

    fit = [v.strip() for v in args.fit.split(",") if v.strip()]
    unknown = [v for v in fit if v not in PARAMETERS]
    if unknown or not fit:
        raise InputError(
            f"--fit {args.fit!r}: unknown parameter {', '.join(unknown) or '(none)'} "
            f"(allowed: {', '.join(PARAMETERS)})"
        )
    return fit


def _check_fit(scenario: Scenario, recordings: list[Any], fit: list[str]) -> None:
    """The recordings against the scenario, their uncertainty, the data enough for the fit
    and its starting values inside the ranges; every problem together."""
    from needlesteer.calibration import PARAMETERS, missing_uncertainty, uncertainty_stated

    problems: list[str] = []
    markers = (scenario.target.name, *(o.name for o in scenario.obstacles))
    for obs in recordings:
        problems += obs.check_against(markers, scenario.needle.length_mm, scenario.tissue.size_mm)
        problem = missing_uncertainty(obs)
        problems += [problem] if problem else []
    if len({uncertainty_stated(obs) for obs in recordings}) > 1:
        problems.append(
            "some recordings state their uncertainty ([uncertainty] sigma_mm) and others "
            "do not: state it in all of them"
        )
    n_values = sum(obs.n_values for obs in recordings)
    if n_values <= len(fit):
        problems.append(
            f"{' + '.join(o.name for o in recordings)} has {n_values} measured coordinates: "
            f"fitting {len(fit)} parameters needs more"
        )
    for name in fit:
        p = PARAMETERS[name]
        v = p.get(scenario)
        if not p.lower <= v <= p.upper:
            problems.append(
                f"{p.field} = {v:g} is outside the range the fit allows "
                f"({p.lower:g}..{p.upper:g}): start from a value inside it"
            )
    if problems:
        raise InputError(*problems)
    for obs in recordings:
        try:
            check_path_in_tissue(scenario, obs.rotations_rad, obs.base_lengths_mm)
        except ExecutionError as exc:
            raise input_error(exc) from None


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Run ``needlesteer calibrate``; the exit code."""
    from needlesteer.calibration import calibrate
    from needlesteer.io.calibration_file import calibration_to_dict, write_calibration
    from needlesteer.scenario import save_scenario
    from needlesteer.tissue import MeshError

    recordings = _recordings(args)
    scenario = load(args.scenario or recordings[0].scenario or DEFAULT_SCENARIO)
    fit = _fit_names(args)
    _check_fit(scenario, recordings, fit)
    prepare_out(args, ["calibrated.toml", "calibration.json", *figures(args, "calibration.png")])
    with Progress("calibrate", unit="simulation") as bar:
        try:
            cal = calibrate(
                scenario,
                recordings,
                fit,
                progress=lambda done, chi2: bar.update(done, f"misfit {chi2:.4g}"),
                max_evaluations=args.max_evaluations,
                cache=cache(args),
            )
        except MeshError as exc:
            raise InputError(str(exc)) from None
    content = calibration_to_dict(cal, scenario.name)
    for warning in content["warnings"]:
        warn(warning)
    out = args.out
    save_scenario(cal.calibrated, out / "calibrated.toml")
    write_calibration(out / "calibration.json", content)
    written = [str(out / "calibrated.toml"), str(out / "calibration.json")]
    if not args.no_figure:
        from needlesteer.plot import calibration_figure

        calibration_figure(cal, out / "calibration.png")
        written.append(str(out / "calibration.png"))
    if args.format == "json":
        print_json({**content, "files": written})
        return EXIT_OK
    print_calibration(scenario, recordings, cal, content, written)
    return EXIT_OK
