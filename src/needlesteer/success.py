"""The probability of success of a plan: the plan executed in worlds drawn from the uncertainty.

A plan that ends 0.05 mm from the target in its planner's model may end half a millimetre
off in a world whose tissue is stiffer or whose needle bends less. :func:`success_probability`
draws ``n`` worlds from an :class:`~needlesteer.uncertainty.Uncertainty` (all of them
first, from the caller's generator, so that each draw is an independent task a study engine
may run anywhere: :func:`execute_draw`), executes the plan in each with the tissue model at
the scenario's speed (:func:`~needlesteer.simulate.simulate_in_tissue`, its duty-cycled
segments at their curvatures), and counts a success where the tip stops within the target's
tolerance of the moved target and every obstacle keeps clear of the needle's axis by its
own and the needle's radius (a structure of real shape: by the needle's radius;
:func:`~needlesteer.analysis.executed_outcome`).

It reports the rate with its Wilson score interval (:func:`wilson_interval`: it keeps its
stated coverage down to a few draws, where the normal approximation does not), the target
error and clearance distributions, and which parameters the outcome depends on most: for
each, Spearman's rank correlation of its drawn value with the target error, and how far the
failures' values sit from the successes' (the difference of the means in standard
deviations of the whole draw; 0 where all succeed or all fail).

Cost: per draw one tissue-model insertion. A world of another modulus lends the planner's
model's factorisation and a copy of its compliance, scaled (:mod:`needlesteer.tissue.scaled`;
a copy, so that no draw sees another's columns: a draw's outcome depends on the draw alone,
in any order, on any worker); one of another Poisson ratio or modulus pattern builds its own
(assembly, factorisation and the compliance of the plan's elements, some seconds in 2D).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.stats import norm, spearmanr

from needlesteer.analysis import executed_outcome
from needlesteer.simulate import simulate_in_tissue
from needlesteer.tissue.model import TissueModel

if TYPE_CHECKING:
    from needlesteer.planning import PlanResult
    from needlesteer.scenario import Scenario
    from needlesteer.se3 import FloatArray
    from needlesteer.uncertainty import Uncertainty

__all__ = [
    "DrawOutcome",
    "SuccessEstimate",
    "execute_draw",
    "success_probability",
    "wilson_interval",
]


def wilson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson's score interval of a success rate, at confidence ``level``.

    >>> [round(v, 4) for v in wilson_interval(18, 20)]
    [0.699, 0.9721]
    >>> wilson_interval(0, 10)[0], round(wilson_interval(10, 10)[1], 12)
    (0.0, 1.0)
    """
    if n <= 0:
        raise ValueError(f"n = {n}: an interval needs at least one draw")
    if not 0 <= successes <= n:
        raise ValueError(f"{successes} successes out of {n} is not a count of them")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level {level:g} is not allowed: 0 < level < 1")
    z = float(norm.ppf(0.5 + 0.5 * level))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class DrawOutcome:
    """One world's execution: the draw, the target error when the tip stops (mm), the
    least clearance beyond what each obstacle needs (mm; negative: a collision, with the
    obstacle's name), and whether it succeeded."""

    drawn: dict[str, float]
    target_error_mm: float
    clearance_mm: float
    closest: str | None
    success: bool


@dataclass(frozen=True)
class SuccessEstimate:
    """:func:`success_probability`'s answer (see the module docstring)."""

    outcomes: tuple[DrawOutcome, ...]
    level: float
    tolerance_mm: float

    @property
    def n(self) -> int:
        """Worlds executed."""
        return len(self.outcomes)

    @property
    def successes(self) -> int:
        """Worlds where the plan succeeded."""
        return sum(o.success for o in self.outcomes)

    @property
    def collisions(self) -> int:
        """Worlds where an obstacle came within its need."""
        return sum(o.clearance_mm <= 0.0 for o in self.outcomes)

    @property
    def probability(self) -> float:
        """The success rate."""
        return self.successes / self.n

    @property
    def interval(self) -> tuple[float, float]:
        """Wilson's interval of the rate at :attr:`level`."""
        return wilson_interval(self.successes, self.n, self.level)

    def sensitivity(self) -> list[dict[str, Any]]:
        """Per parameter, most telling first: Spearman's correlation of its value with
        the target error, and the failures' shift from the successes (module docstring)."""
        names = list(self.outcomes[0].drawn) if self.outcomes else []
        errors = np.array([o.target_error_mm for o in self.outcomes])
        ok = np.array([o.success for o in self.outcomes])
        rows = []
        for name in names:
            x = np.array([o.drawn[name] for o in self.outcomes])
            rho = 0.0
            if np.ptp(x) > 0.0 and np.ptp(errors) > 0.0:
                rho = float(spearmanr(x, errors).statistic)
            shift = 0.0
            if 0 < ok.sum() < len(ok) and x.std() > 0.0:
                shift = float((x[~ok].mean() - x[ok].mean()) / x.std())
            rows.append({"parameter": name, "error_rank_correlation": rho, "failure_shift": shift})
        return sorted(
            rows,
            key=lambda r: -max(abs(r["error_rank_correlation"]), abs(r["failure_shift"])),
        )


def execute_draw(
    plan: PlanResult,
    scenario: Scenario,
    model: TissueModel,
    uncertainty: Uncertainty,
    drawn: dict[str, float],
    base_travel_mm: FloatArray,
) -> DrawOutcome:
    """The plan executed in one drawn world (a pure function of its arguments: the same
    draw gives the same outcome wherever it runs)."""
    world = uncertainty.apply(scenario, drawn)
    wmodel = TissueModel.from_scenario(world, share=model, scaled_share=True, private=True)
    run = simulate_in_tissue(
        world, plan.rotations_rad, base_travel_mm, wmodel, duty_cycle=plan.duty_cycle
    )
    out = executed_outcome(run, world.anatomy)
    need = {o.name: o.radius_mm + world.needle.radius_mm for o in world.obstacles}
    beyond = {
        name: c - need.get(name, world.needle.radius_mm)
        for name, c in out["clearance_mm"].items()
        if c is not None
    }
    closest = min(beyond, key=lambda k: beyond[k]) if beyond else None
    clearance = beyond[closest] if closest is not None else math.inf
    error = out["target_error_mm"]
    error = math.inf if error is None else float(error)
    ok = error <= scenario.tolerance_mm and clearance > 0.0
    return DrawOutcome(dict(drawn), error, float(clearance), closest, bool(ok))


def success_probability(
    plan: PlanResult,
    scenario: Scenario,
    model: TissueModel,
    uncertainty: Uncertainty,
    n: int,
    rng: np.random.Generator,
    base_travel_mm: FloatArray | None = None,
    level: float = 0.95,
    progress: Callable[[int, int], None] | None = None,
) -> SuccessEstimate:
    """The plan's probability of success in ``n`` worlds drawn from ``uncertainty`` (see
    the module docstring). ``base_travel_mm`` (n_segments,): each segment's base travel
    (the planner's, through its model's puncture and axial loss; default: from ``model``).

    Examples
    --------
    Three worlds within +-10 % of a coarse paper phantom, its static plan commanded through
    the model's losses:

    >>> from dataclasses import replace
    >>> from needlesteer.planning import plan_static
    >>> from needlesteer.scenario import load_scenario
    >>> from needlesteer.uncertainty import Uncertainty
    >>> s = load_scenario("paper-phantom")
    >>> s = replace(s, mesh=replace(s.mesh, element_size_mm=8.0, corridor_element_size_mm=2.0,
    ...                             order=1), interaction=replace(s.interaction, loads="point"))
    >>> est = success_probability(plan_static(s), s, TissueModel.from_scenario(s),
    ...                           Uncertainty.perturbation(0.1), 3, np.random.default_rng(0))
    >>> est.n, 0.0 <= est.interval[0] <= est.probability <= est.interval[1] <= 1.0
    (3, True)
    """
    if n < 1:
        raise ValueError(f"n = {n}: at least one world")
    if base_travel_mm is None:
        base_travel_mm = np.diff(model.base_for_tip_arc(plan.insertion_depths_mm), prepend=0.0)
    draws = [uncertainty.draw(scenario, rng) for _ in range(n)]  # all first: tasks apart
    outcomes = []
    for i, drawn in enumerate(draws):
        outcomes.append(execute_draw(plan, scenario, model, uncertainty, drawn, base_travel_mm))
        if progress is not None:
            progress(i + 1, n)
    return SuccessEstimate(tuple(outcomes), level, scenario.tolerance_mm)
