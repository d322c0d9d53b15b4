"""``needlesteer reproduce paper``: the paper's experiment, its tables, tracks and figures.

The computation is :func:`needlesteer.reproduce.reproduce_paper` (two dynamic plans, or a
sampling planner's with ``--planner``, and
2 x (draws + 4) tissue simulations); this command writes reproduction.md,
reproduction.json, the marker tracks of the paper's plans in our model and the figures, and
prints one line per experiment.
"""

from __future__ import annotations

import argparse
from typing import Any

from needlesteer.cli.common import (
    EXIT_OK,
    InputError,
    cache,
    figures,
    prepare_out,
    warn_cache,
)
from needlesteer.cli.report import fmt
from needlesteer.cli.sampling_args import check_sampling_arguments, sampling_settings
from needlesteer.progress import Progress

__all__ = ["cmd_reproduce"]


def _json_ready(v: Any) -> Any:
    """Nested dicts and lists with every float as the files hold it (None if not finite)."""
    from needlesteer.json_values import finite_or_none

    if isinstance(v, dict):
        return {k: _json_ready(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_ready(x) for x in v]
    if isinstance(v, float):
        return finite_or_none(v)
    return v


def _draw_figures(rep: Any, args: argparse.Namespace) -> list[str]:
    """fan-N.png, markers-N.png and paths-N.png of both experiments; their paths."""
    from needlesteer.plot import markers_figure, paths_figure, plan_figure

    out = args.out
    written = []
    for name, n in (("paper-phantom", 3), ("paper-phantom-4seg", 4)):
        s = rep.scenarios[name]
        plan_figure(s, rep.plans[name], out / f"fan-{n}.png")
        markers_figure(rep.paper_plans[name]["absolute bevel angles"].run, out / f"markers-{n}.png")
        paths_figure(
            s,
            rep.plans[name],
            rep.own[name].run,
            [e.run for e in rep.perturbed[name]],
            out / f"paths-{n}.png",
        )
        written += [str(out / f"{k}-{n}.png") for k in ("fan", "markers", "paths")]
    return written


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Run ``needlesteer reproduce paper``; the exit code."""
    from needlesteer.io.simulation_file import write_markers_csv
    from needlesteer.output import write_json_atomic, write_text_atomic
    from needlesteer.reproduce import PAPER, reproduce_paper, reproduction_markdown

    sampling = None
    check_sampling_arguments(args)
    if args.planner != "dynamic":
        if args.aim is not None:
            raise InputError(
                f"--aim {args.aim} is the fan's aim: --planner {args.planner} ends on the target"
            )
        sampling = sampling_settings(args)
    names = ["reproduction.md", "reproduction.json", "markers-3rotation.csv"]
    names += ["markers-4rotation.csv"]
    for n in (3, 4):
        names += figures(args, *(f"{k}-{n}.png" for k in ("fan", "markers", "paths")))
    prepare_out(args, names)

    with Progress("reproduce") as bar:
        rep = reproduce_paper(
            draws=args.draws,
            seed=args.seed,
            aim=args.aim or "exact",
            progress=bar.phase,
            cache=cache(args),
            dimension=args.dimension,
            sampling=sampling,
        )
    warn_cache(cache(args))
    out = args.out
    write_json_atomic(out / "reproduction.json", _json_ready(rep.summary))
    write_text_atomic(out / "reproduction.md", reproduction_markdown(rep))
    written = [str(out / "reproduction.md"), str(out / "reproduction.json")]
    for name, n in (("paper-phantom", 3), ("paper-phantom-4seg", 4)):
        path = out / f"markers-{n}rotation.csv"  # the paper's plan in our model
        write_markers_csv(path, rep.paper_plans[name]["absolute bevel angles"].run)
        written.append(str(path))
    if not args.no_figure:
        written += _draw_figures(rep, args)
    for name in PAPER:
        s = rep.summary[name]
        own = s["executed_own_model"]
        pert = s["executed_perturbed"]["target_error_mm"]
        spun = s["plan"].get("duty_cycle")
        line = (
            f"{name:20s} ours: bevel [{fmt(s['plan']['bevel_deg'])}] deg"
            + ("" if spun is None else f", duty cycle [{fmt(spun)}]")
            + ", target error "
            f"{own['target_error_mm']:.3f} mm in our model"
        )
        if pert is not None:
            line += f", median {pert['median']:.3f} mm in {args.draws} perturbed worlds"
        print(line + f"; paper {s['paper']['target_error_mm']:.2f} mm")
    print(f"wrote         {', '.join(written)}")
    return EXIT_OK
