"""The paper's experiment (section 4), reproduced on the calibrated phantom.

For the 3- and 4-segment scenarios: the dynamic plan (or, with ``planner``, a sampling
planner's in the tissue as the model moves it: :mod:`~needlesteer.planning.sampling_tissue`,
its duty-cycled segments executed at their own curvatures), executed in the planner's own model
(consistency) and in ``draws`` perturbed worlds (curvature, modulus, friction and axial
loss each within +-30 %: the honest comparison with the paper's experiments); the paper's
own published plans (Phi_3D, Phi_4D) executed in our model under both readings of their
numbers (absolute bevel angles, SPEC.md's reading, and relative turns); and the 3-rotation
marker data of SPEC.md next to the model's. The numbers to compare with are the paper's
Table 3 (:data:`PAPER`).

Cost: two dynamic plans, and one tissue simulation per execution (2 x (draws + 4): the
plan in its own model, ``draws`` perturbed worlds, the paper's plan under both readings and
the static plan); a perturbed world's tissue is the planner's model scaled to its modulus
(:mod:`needlesteer.tissue.scaled`: no factorisation or compliance column of its own); the
two phantoms' compliance is read from the cache when there is one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from needlesteer.analysis import executed_outcome
from needlesteer.observations import load_observations
from needlesteer.planning import PlanningProblem, PlanResult, plan_static
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.planning.sampling import SamplingSettings
from needlesteer.planning.sampling_tissue import plan_in_tissue
from needlesteer.scenario import AIMS, Aim, Scenario, load_scenario
from needlesteer.se3 import FloatArray
from needlesteer.simulate import TissueRun, simulate_in_tissue
from needlesteer.tissue.cache import ComplianceCache
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.travel import base_for_tip_arc
from needlesteer.world import perturbed_world

__all__ = ["PAPER", "Execution", "Reproduction", "in_dimension", "reproduce_paper"]

PAPER: dict[str, dict[str, Any]] = {
    "paper-phantom": {
        "bevel_deg": [0.20, 178.86, -0.24],
        "base_travel_mm": [34.0, 33.0, 33.0],
        "target_error_mm": 1.13,
        "clearance_mm": {"O2": 2.05, "O5": 1.16},
    },
    "paper-phantom-4seg": {
        "bevel_deg": [0.00, 175.70, -0.18, 0.12],
        "base_travel_mm": [25.0, 25.0, 25.0, 25.0],
        "target_error_mm": 1.09,
        "clearance_mm": {"O2": 2.15, "O5": 1.20},
    },
}
"""The paper's Table 3 (experiments) and its published plans, SPEC.md."""


@dataclass(frozen=True)
class Execution:
    """One plan inserted into one world."""

    label: str
    run: TissueRun
    outcome: dict[str, Any]


@dataclass(frozen=True)
class Reproduction:
    """Everything :func:`reproduce_paper` computed, per scenario name."""

    scenarios: dict[str, Scenario]
    plans: dict[str, PlanResult]
    static_plans: dict[str, PlanResult]
    own: dict[str, Execution]
    perturbed: dict[str, list[Execution]]
    factors: dict[str, list[dict[str, float]]]
    paper_plans: dict[str, dict[str, Execution]]
    summary: dict[str, Any]


def _execute(
    scenario: Scenario,
    rotations: FloatArray,
    base: FloatArray,
    model: TissueModel | None,
    duty_cycle: FloatArray | None = None,
) -> tuple[TissueRun, dict[str, Any]]:
    run = simulate_in_tissue(scenario, rotations, base, model, duty_cycle=duty_cycle)
    return run, executed_outcome(run)


def _spread(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {
        "median": float(np.median(a)),
        "p10": float(np.percentile(a, 10)),
        "p90": float(np.percentile(a, 90)),
        "min": float(a.min()),
        "max": float(a.max()),
    }


def _experiment_summary(
    ref: dict[str, Any],
    result: PlanResult,
    base: FloatArray,
    outcome: dict[str, Any],
    runs: list[Execution],
    static_outcome: dict[str, Any],
    readings: dict[str, Execution],
) -> dict[str, Any]:
    """One experiment's summary: the paper's numbers, our plan, its executions."""
    errors = [e.outcome["target_error_mm"] for e in runs]
    spun = {} if result.duty_cycle is None else {"duty_cycle": result.duty_cycles.round(4).tolist()}
    return {
        "paper": ref,
        "plan": {
            "planner": result.planner,
            **spun,
            "bevel_deg": np.degrees(result.bevel_rad).round(2).tolist(),
            "rotations_deg": np.degrees(result.rotations_rad).round(2).tolist(),
            "base_travel_mm": np.round(base, 3).tolist(),
            "status": result.status,
            "planned_target_error_mm": round(result.target_error_mm, 4),
            "planned_clearance_mm": {k: round(v, 3) for k, v in result.clearance_mm.items()},
        },
        "executed_own_model": outcome,
        "executed_perturbed": {
            "target_error_mm": _spread(errors) if errors else None,
            "clearance_mm": {
                k: _spread([e.outcome["clearance_mm"][k] for e in runs]) for k in ("O2", "O5")
            }
            if runs
            else None,
            "within_1_mm": float(np.mean(np.asarray(errors) <= 1.0)) if errors else None,
        },
        "static_plan_executed_own_model": static_outcome,
        "paper_plan_in_our_model": {k: v.outcome for k, v in readings.items()},
    }


def _markers_3rotation(paper_run: TissueRun) -> dict[str, Any]:
    """The 3-rotation marker data next to the model running the paper's plan."""
    obs = load_observations("paper-3rotation")
    markers = {}
    for mname, entry in obs.summary.items():
        if mname == "tip":
            model_final = paper_run.tip_mm[-1, :2]
            peak = None
        else:
            k = paper_run.marker_names.index(mname)
            xy = paper_run.markers_mm[:, k, :2]
            model_final = xy[-1]
            peak = np.abs(xy - xy[0]).max(axis=0)
        markers[mname] = {
            "measured_final_mm": None if entry.final_mm is None else entry.final_mm.tolist(),
            "model_final_mm": np.round(model_final, 3).tolist(),
            "measured_max_mm": None
            if entry.max_displacement_mm is None
            else entry.max_displacement_mm.tolist(),
            "model_max_mm": None if peak is None else np.round(peak, 3).tolist(),
        }
    return markers


def in_dimension(s: Scenario, dimension: int) -> Scenario:
    """One of the paper's scenarios in the 2D model (as it is) or in the 3D one: with the
    mesh, the needle-tissue interaction and the needle of the built-in
    ``paper-phantom-3d``, the phantom calibrated in 3D.

    >>> in_dimension(load_scenario("paper-phantom-4seg"), 3).mesh.dimension
    3
    """
    if dimension == 2:
        return s
    ref = load_scenario("paper-phantom-3d")
    return replace(s, mesh=ref.mesh, interaction=ref.interaction, needle=ref.needle)


def reproduce_paper(
    draws: int = 50,
    seed: int = 0,
    fraction: float = 0.3,
    aim: Aim = "exact",
    progress: Callable[[str], None] | None = None,
    cache: ComplianceCache | None = None,
    dimension: int = 2,
    sampling: SamplingSettings | None = None,
) -> Reproduction:
    """Plan, execute and compare the paper's two experiments; see the module docstring.

    ``aim``: the planner's aim (``planner.aim``): ``exact``, as the paper, or ``cost``.
    ``cache``: where the two phantoms' compliance is read from and written to.
    ``dimension``: the tissue model, 2D or 3D (:func:`in_dimension`).
    ``sampling``: plan with this sampling planner (RRT or AO-RRT, in the tissue as the
    model moves it) instead of the dynamic fan; ``aim`` is then the fan's and unused.
    """
    say = progress or (lambda _: None)
    rng = np.random.default_rng(seed)
    scenarios, plans, statics, own, perturbed, factors, paper_plans = {}, {}, {}, {}, {}, {}, {}
    summary: dict[str, Any] = {"draws": draws, "seed": seed, "fraction": fraction, "aim": aim}
    if sampling is not None:
        summary["planner"] = sampling.planner
        summary["planner_seed"] = sampling.seed
    if dimension == 3:  # (a 2D reproduction's file is as it was)
        summary["dimension"] = 3
    for name, ref in PAPER.items():
        s = in_dimension(load_scenario(name), dimension)
        s = replace(s, planner=replace(s.planner, aim=aim))
        scenarios[name] = s
        model = TissueModel.from_scenario(s, cache=cache)
        if sampling is None:
            say(f"{name}: dynamic plan")
            result = plan_dynamic(s, model=model)
        else:
            say(f"{name}: {sampling.planner} plan")
            result = plan_in_tissue(s, model, PlanningProblem.from_scenario(s), sampling)[0]
        plans[name] = result
        statics[name] = plan_static(s)
        base = np.diff(base_for_tip_arc(model, result.insertion_depths_mm), prepend=0.0)
        run, outcome = _execute(s, result.rotations_rad, base, model, result.duty_cycle)
        own[name] = Execution("own model", run, outcome)
        if cache is not None:
            cache.store(model.fingerprint, model.compliance)
        runs, draws_factors = [], []
        for i in range(draws):
            say(f"{name}: perturbed world {i + 1}/{draws}")
            world, f = perturbed_world(s, fraction, rng)
            # the world's tissue: the planner's model scaled to its modulus
            wmodel = TissueModel.from_scenario(world, share=model, scaled_share=True)
            run_w, out_w = _execute(world, result.rotations_rad, base, wmodel, result.duty_cycle)
            runs.append(Execution(f"perturbed {i + 1}", run_w, out_w))
            draws_factors.append(f)
        perturbed[name], factors[name] = runs, draws_factors
        # the paper's own plan in our model, both readings of its numbers
        readings = {}
        phi = np.radians(ref["bevel_deg"])
        travel = np.asarray(ref["base_travel_mm"], dtype=np.float64)
        for label, rot in (
            ("absolute bevel angles", np.diff(phi, prepend=0.0)),
            ("relative turns", phi),
        ):
            run_p, out_p = _execute(s, rot, travel, model)
            readings[label] = Execution(label, run_p, out_p)
        paper_plans[name] = readings
        static_outcome = _execute(
            s,
            statics[name].rotations_rad,
            np.diff(statics[name].insertion_depths_mm, prepend=0.0),
            model,
        )[1]
        summary[name] = _experiment_summary(
            ref, result, base, outcome, runs, static_outcome, readings
        )
    # the 3-rotation marker data against the model running the paper's plan
    paper_run = paper_plans["paper-phantom"]["absolute bevel angles"].run
    summary["markers_3rotation"] = _markers_3rotation(paper_run)
    return Reproduction(scenarios, plans, statics, own, perturbed, factors, paper_plans, summary)


def _experiment_lines(name: str, s: dict[str, Any]) -> list[str]:
    """The tables of one experiment in ``reproduction.md``; ``s`` is its summary."""
    paper, plan = s["paper"], s["plan"]
    own = s["executed_own_model"]
    pert = s["executed_perturbed"]
    n = len(paper["bevel_deg"])
    lines = [
        f"## {n} segments ({name})",
        "",
        "| | ours | paper |",
        "|---|---|---|",
        f"| bevel angles (deg, absolute) | {', '.join(f'{v:.2f}' for v in plan['bevel_deg'])}"
        f" | {', '.join(f'{v:.2f}' for v in paper['bevel_deg'])} |",
        f"| base travel (mm) | {', '.join(f'{v:.2f}' for v in plan['base_travel_mm'])} | "
        f"{', '.join(f'{v:.0f}' for v in paper['base_travel_mm'])} |",
        *(
            [f"| duty cycle (spinning share) | {', '.join(f'{v:.2f}' for v in duty)} | 0 |"]
            if (duty := plan.get("duty_cycle")) is not None
            else []
        ),
        f"| target error, executed in our model (mm) | {own['target_error_mm']:.3f} | "
        f"{paper['target_error_mm']:.2f} (experiment) |",
    ]
    if pert["target_error_mm"] is not None:
        te = pert["target_error_mm"]
        lines.append(
            f"| target error, perturbed worlds: median (10-90 %) | {te['median']:.3f} "
            f"({te['p10']:.3f}-{te['p90']:.3f}) | {paper['target_error_mm']:.2f} |"
        )
    for k in ("O2", "O5"):
        row = f"| clearance {k}, our model (mm) | {own['clearance_mm'][k]:.3f} | "
        lines.append(row + f"{paper['clearance_mm'][k]:.2f} |")
        if pert["clearance_mm"] is not None:
            c = pert["clearance_mm"][k]
            lines.append(
                f"| clearance {k}, perturbed worlds: median (10-90 %) | {c['median']:.3f} "
                f"({c['p10']:.3f}-{c['p90']:.3f}) | {paper['clearance_mm'][k]:.2f} |"
            )
    static = s["static_plan_executed_own_model"]
    lines += [
        "| static plan (it knows no tissue: base travel = its arc lengths), executed in "
        f"our model: target error (mm) | "
        f"{static['target_error_mm']:.3f} | |",
        "",
        "The paper's own plan executed in our model:",
        "",
        "| reading of the published angles | target error (mm) | tip when it stops (mm) |",
        "|---|---|---|",
    ]
    for label, out in s["paper_plan_in_our_model"].items():
        lines.append(
            f"| {label} | {out['target_error_mm']:.3f} | "
            f"{', '.join(f'{v:.2f}' for v in out['tip_at_stop_mm'][:2])} |"
        )
    lines.append("")
    return lines


def _planner_words(summary: dict[str, Any]) -> str:
    """Whose plans the reproduction shows."""
    if "planner" not in summary:
        return "dynamic plans"
    return (
        f"{summary['planner']} plans (OMPL, seed {summary['planner_seed']}, duty-cycled "
        "spinning where chosen; searched again where the tissue model moves the markers)"
    )


def reproduction_markdown(rep: Reproduction) -> str:
    """``reproduction.md``: the tables, with what each number means."""
    model = "3D" if rep.summary.get("dimension") == 3 else "2D"
    lines = [
        "# The paper's experiment, reproduced",
        "",
        f"The seed paper's section 4 on the calibrated phantom ({model} tissue model): our "
        f"{_planner_words(rep.summary)}, executed in "
        "the planner's own tissue model (that shows consistency only) and in "
        f"{rep.summary['draws']} perturbed worlds (curvature, modulus, friction and axial "
        f"loss each within +-{100 * rep.summary['fraction']:.0f} %, seed "
        f"{rep.summary['seed']}: the honest comparison with the paper's experiments). "
        "Clearance: the needle axis to the obstacle's centre, where the tissue moved it. "
        + (
            f"Planner aim: {rep.summary['aim']} ({AIMS[rep.summary['aim']]})."
            if "planner" not in rep.summary
            else ""
        ),
        "",
    ]
    for name in PAPER:
        lines += _experiment_lines(name, rep.summary[name])
    lines += [
        "## Markers of the 3-rotation experiment (the paper's plan in our model)",
        "",
        "| marker | final, measured | final, model | max dx, dy measured | max dx, dy model |",
        "|---|---|---|---|---|",
    ]
    for m, e in rep.summary["markers_3rotation"].items():

        def show(v: Any) -> str:
            return "-" if v is None else ", ".join(f"{x:.2f}" for x in v)

        lines.append(
            f"| {m} | {show(e['measured_final_mm'])} | {show(e['model_final_mm'])} | "
            f"{show(e['measured_max_mm'])} | {show(e['model_max_mm'])} |"
        )
    lines += [
        "",
        "Figures: `fan-3.png`, `fan-4.png` (the candidate fan and the chosen path, Figure 9), "
        "`markers-3.png`, `markers-4.png` (marker displacements over time for the paper's "
        "plans in our model, Figures 13 and 14; the tracks are `markers-3rotation.csv` and "
        "`markers-4rotation.csv`), `paths-3.png`, `paths-4.png` (planned and executed paths "
        "with the moved obstacles and target, Figure 15).",
        "",
    ]
    return "\n".join(lines)
