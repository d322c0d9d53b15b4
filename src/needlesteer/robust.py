"""Robust planning: of several candidate plans, the one most likely to succeed in the worlds
the uncertainty allows (or the most accurate one under a chance constraint on collision).

The nominal planner optimises one model; a plan that ends 0.05 mm from the target there
may end a millimetre off in a world whose needle bends 20 % less. :func:`plan_robust` makes
several candidate plans of the scenario (:data:`CANDIDATES`: the dynamic planner with the
exact aim and with the cost aim, with one segment more, with duty-cycled candidates, and
RRT on OMPL; each a complete plan), predicts each one's outcome in ``draws`` worlds drawn
from the :class:`~needlesteer.uncertainty.Uncertainty` (the same worlds for every
candidate: common random numbers, so that the comparison is not the draw's noise), and
keeps

- ``objective="success"``: the candidate of the highest probability of success (the tip
  within the target's tolerance of the moved target when it stops, every obstacle clear of
  the needle by its own and the needle's radius); ties to the lower mean target error;
- ``objective="chance"``: of the candidates whose probability of collision is at most
  ``max_collision``, the one of the lowest mean target error (none: the least likely to
  collide).

The outcome model. Executing every candidate in every drawn world would cost ``draws``
tissue-model insertions a candidate. Instead each candidate's outcome (the tip-to-target
vector when the tip stops, and each obstacle's least clearance) is expanded around the
nominal world to second order: one insertion in the nominal world, two per uncertain
parameter at one standard deviation either side (central differences: the gradient and
the second derivative along it) and one per pair, both a deviation up (the mixed second
derivatives), so that the quadratic passes through every world it was made from. An
obstacle's distance from the needle's axis has a kink where the needle would pass through
its centre (a distance is the norm of an offset that changes sign); its square does not,
so the quadratic is of the squared distance. In the drawn worlds the outcome is evaluated
for all draws at once. The
expansion is checked against direct executions in ``tests/test_robust.py``; its error is
what stands between the predicted and the executed success rates, which
``benchmarks/planners.py`` measures (the robust planner's perturbed rows).

Cost: the candidates' plans (a few seconds each with the tissue model), then
``1 + 2 p + p (p - 1) / 2`` insertions a candidate for ``p`` parameters (15 for the four
of ``--perturb``; each world lends the planner's factorisation, scaled where it differs in
its modulus alone), and O(draws p) arithmetic. Every plan and world of one search runs on
one private copy of the model's compliance, in a fixed order, so each finds the columns
the earlier ones computed (the paths are near each other) and the search's outcome does
not depend on what ran before it; on the paper phantom's scenarios this halves the time
of a private copy per candidate and world. ``benchmarks/robust.py`` measures a search
against the nominal dynamic plan.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np

from needlesteer.analysis import executed_outcome
from needlesteer.planning import PlanningProblem, PlanResult
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.planning.sampling import SamplingSettings
from needlesteer.planning.sampling_tissue import plan_in_tissue
from needlesteer.simulate import protocol_of, simulate_in_tissue
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.schedule import InsertionProtocol
from needlesteer.uncertainty import UNCERTAIN, Uncertainty

if TYPE_CHECKING:
    from needlesteer.scenario import Scenario
    from needlesteer.se3 import FloatArray

__all__ = [
    "CANDIDATES",
    "CandidateRisk",
    "OutcomeModel",
    "RobustPlan",
    "plan_robust",
    "quick_protocol",
]

Objective = Literal["success", "chance"]

QUICK_STEP_MM = 2.0
"""The base travel per step of the candidates' insertions (the rests sampled every 2 s):
some hundredths of a millimetre from the camera-rate insertion, at a fifth of its steps."""


def quick_protocol(scenario: Scenario) -> InsertionProtocol:
    """The scenario's protocol as the outcome model inserts its worlds: the base every
    :data:`QUICK_STEP_MM`, the rests sampled every 2 s."""
    return replace(protocol_of(scenario), travel="grid", step_mm=QUICK_STEP_MM, rest_sample_s=2.0)


def _dynamic(s: Scenario, model: TissueModel) -> PlanResult:
    return plan_dynamic(s, model=model)


def _cost_aim(s: Scenario, model: TissueModel) -> PlanResult:
    return plan_dynamic(replace(s, planner=replace(s.planner, aim="cost")), model=model)


def _one_more(s: Scenario, model: TissueModel) -> PlanResult:
    n = len(s.insertion.segment_lengths_mm) + 1
    return plan_dynamic(s, model=model, n_segments=n)


def _duty(s: Scenario, model: TissueModel) -> PlanResult:
    return plan_dynamic(s, model=model, duty_cycling=True)


def _rrt(s: Scenario, model: TissueModel) -> PlanResult:
    return plan_in_tissue(s, model, PlanningProblem.from_scenario(s), SamplingSettings(seed=1))[0]


CANDIDATES: dict[str, Callable[[Scenario, TissueModel], PlanResult]] = {
    "dynamic": _dynamic,
    "dynamic, aim cost": _cost_aim,
    "dynamic, one segment more": _one_more,
    "dynamic, duty-cycled": _duty,
    "rrt": _rrt,
}
"""The candidate plans :func:`plan_robust` chooses among, by name."""


@dataclass(frozen=True)
class OutcomeModel:
    """A plan's outcome as a quadratic in the uncertain parameters (module docstring).

    ``y0`` (k,): the nominal outcome (the tip-to-target vector, then each obstacle's least
    clearance less what it needs); ``x0``, ``h`` (p,): the nominal parameters and the steps;
    ``gradient`` (k, p) and ``hessian`` (k, p, p): the first and second derivatives of
    the modelled rows (the tip-to-target vector, then each obstacle's squared distance from
    the needle's axis, module docstring); ``needs`` the distance each obstacle needs.
    """

    names: tuple[str, ...]
    x0: FloatArray
    h: FloatArray
    y0: FloatArray
    gradient: FloatArray
    hessian: FloatArray
    needs: FloatArray
    obstacles: tuple[str, ...]

    def __call__(self, x: FloatArray) -> FloatArray:
        """The outcomes (n, 3 + k) at parameters (n, p) (the draws' numbers): the
        tip-to-target vector, then each obstacle's clearance beyond its need."""
        dx = np.atleast_2d(x) - self.x0
        second = np.einsum("ni,kij,nj->nk", dx, self.hessian, dx)
        y = self.y0 + dx @ self.gradient.T + 0.5 * second
        return np.hstack([y[:, :3], np.sqrt(np.maximum(y[:, 3:], 0.0)) - self.needs])


def _outcome(
    world: Scenario,
    model: TissueModel,
    plan: PlanResult,
    base: FloatArray,
    protocol: InsertionProtocol | None = None,
) -> tuple[FloatArray, tuple[str, ...], FloatArray]:
    """The executed outcome in one world: tip - target at the stop (3), then each
    obstacle's least distance from the needle's axis (in the order of the run's markers);
    and the obstacles' names and the distances they need."""
    run = simulate_in_tissue(
        world, plan.rotations_rad, base, model, duty_cycle=plan.duty_cycle, protocol=protocol
    )
    out = executed_outcome(run, world.anatomy)
    radius = {o.name: o.radius_mm for o in world.obstacles}
    names = tuple(n for n, c in out["clearance_mm"].items() if c is not None)
    dist = np.array([out["clearance_mm"][n] for n in names], dtype=np.float64)
    needs = np.array([radius.get(n, 0.0) + world.needle.radius_mm for n in names])
    tip = np.asarray(out["tip_at_stop_mm"], dtype=np.float64)
    target = np.asarray(out["target_at_stop_mm"], dtype=np.float64)
    return np.concatenate([tip - target, dist]), names, needs


def _spread(u: Uncertainty, name: str) -> float:
    d = u.distributions[name]
    return d.b if d.kind == "normal" else (d.b - d.a) / math.sqrt(12.0)


def _nominal(u: Uncertainty, s: Scenario, name: str) -> float:
    return 1.0 if u.distributions[name].relative else UNCERTAIN[name].get(s)


def outcome_model(
    plan: PlanResult,
    scenario: Scenario,
    model: TissueModel,
    uncertainty: Uncertainty,
    base_travel_mm: FloatArray,
    protocol: InsertionProtocol | None = None,
    private: bool = True,
) -> OutcomeModel:
    """The plan's outcome expanded around the nominal world (module docstring), each world
    inserted as ``protocol`` samples it (default: as
    :func:`~needlesteer.simulate.simulate_in_tissue` does). ``private``: the worlds' new
    compliance columns go to a copy of ``model``'s block (``model`` is left as it was);
    False: to ``model``'s own, for the caller's next use."""
    names = tuple(n for n in uncertainty.names if _spread(uncertainty, n) > 0.0)
    x0 = np.array([_nominal(uncertainty, scenario, n) for n in names])
    h = np.array([_spread(uncertainty, n) for n in names])

    nominal = dict(zip(names, x0.tolist(), strict=True))
    world = uncertainty.apply(scenario, nominal)
    # one compliance block carries every world's columns to the next (scaled where a
    # world's modulus differs): the worlds' paths are near each other, so each needs few
    # new columns. The worlds run in a fixed order, so what a world finds cached is the
    # same in every run
    warm = TissueModel.from_scenario(world, share=model, scaled_share=True, private=private)
    y, obstacles, needs = _outcome(world, warm, plan, base_travel_mm, protocol)
    y0 = np.concatenate([y[:3], y[3:] ** 2])  # squared distances: smooth (docstring)

    def at(point: dict[str, float]) -> FloatArray:
        world = uncertainty.apply(scenario, point)
        wmodel = TissueModel.from_scenario(world, share=warm, scaled_share=True)
        y, _, _ = _outcome(world, wmodel, plan, base_travel_mm, protocol)
        return np.concatenate([y[:3], y[3:] ** 2])

    p = len(names)
    grad = np.zeros((len(y0), p))
    hess = np.zeros((len(y0), p, p))
    up = []
    for i, name in enumerate(names):
        hi = at({**nominal, name: x0[i] + h[i]})
        lo = at({**nominal, name: x0[i] - h[i]})
        up.append(hi)
        grad[:, i] = (hi - lo) / (2.0 * h[i])
        hess[:, i, i] = (hi - 2.0 * y0 + lo) / h[i] ** 2
    for i in range(p):
        for j in range(i + 1, p):
            both = at({**nominal, names[i]: x0[i] + h[i], names[j]: x0[j] + h[j]})
            hess[:, i, j] = hess[:, j, i] = (both - up[i] - up[j] + y0) / (h[i] * h[j])
    return OutcomeModel(names, x0, h, y0, grad, hess, needs, obstacles)


def _private(s: Scenario, model: TissueModel) -> TissueModel:
    return TissueModel.from_scenario(s, share=model, private=True)


@dataclass(frozen=True)
class CandidateRisk:
    """One candidate's predicted risk: the probability of success, of a collision, and the
    mean target error over the drawn worlds, beside its nominal error."""

    name: str
    plan: PlanResult
    success: float
    collision: float
    mean_error_mm: float
    nominal_error_mm: float


@dataclass(frozen=True)
class RobustPlan:
    """:func:`plan_robust`'s answer: the chosen plan (its ``planner`` field the candidate's),
    which candidate it is, and every candidate's risk."""

    plan: PlanResult
    chosen: str
    candidates: tuple[CandidateRisk, ...]
    objective: Objective


def _risk(
    name: str, plan: PlanResult, m: OutcomeModel, x: FloatArray, tolerance_mm: float
) -> CandidateRisk:
    y = m(x) if len(m.names) else m(np.zeros((1, 0)))
    err = np.linalg.norm(y[:, :3], axis=1)
    hit = np.any(y[:, 3:] <= 0.0, axis=1) if y.shape[1] > 3 else np.zeros(len(y), bool)
    ok = (err <= tolerance_mm) & ~hit
    return CandidateRisk(
        name, plan, float(ok.mean()), float(hit.mean()), float(err.mean()),
        float(np.linalg.norm(m.y0[:3])),
    )  # fmt: skip


def _choose(risks: Sequence[CandidateRisk], objective: Objective, max_collision: float) -> int:
    if objective == "success":
        return min(range(len(risks)), key=lambda i: (-risks[i].success, risks[i].mean_error_mm))
    safe = [i for i, r in enumerate(risks) if r.collision <= max_collision]
    if not safe:
        return min(range(len(risks)), key=lambda i: (risks[i].collision, risks[i].mean_error_mm))
    return min(safe, key=lambda i: (risks[i].mean_error_mm, -risks[i].success))


def plan_robust(
    scenario: Scenario,
    model: TissueModel,
    uncertainty: Uncertainty,
    *,
    candidates: Sequence[str] = tuple(CANDIDATES),
    draws: int = 1000,
    seed: int = 0,
    objective: Objective = "success",
    max_collision: float = 0.01,
    tolerance_mm: float | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> RobustPlan:
    """The candidate plan of the best predicted risk (module docstring).

    ``model``: the scenario's tissue model (its factorisation lent to every world; its
    compliance copied, never changed). ``draws`` worlds drawn with ``seed``; a success is
    the tip within ``tolerance_mm`` (default: the target's tolerance) and no collision.
    ``progress(done, total, name)``: called as each candidate begins and once at the end.
    """
    unknown = [c for c in candidates if c not in CANDIDATES]
    if unknown or not candidates:
        raise ValueError(f"candidates {unknown or '(none)'}: allowed {', '.join(CANDIDATES)}")
    if objective not in ("success", "chance"):
        raise ValueError(f"objective {objective!r}: allowed success, chance")
    rng = np.random.default_rng(seed)
    drawn = [uncertainty.draw(scenario, rng) for _ in range(draws)]
    quick = quick_protocol(scenario)
    risks: list[CandidateRisk] = []
    seen: dict[bytes, CandidateRisk] = {}
    # one private copy for the whole search, its columns carried from each candidate and
    # world to the next in a fixed order: deterministic, and few columns solved twice
    work = _private(scenario, model)
    for i, name in enumerate(candidates):
        if progress is not None:
            progress(i, len(candidates), name)
        plan = CANDIDATES[name](scenario, work)
        key = b"".join(
            np.ascontiguousarray(a, dtype=np.float64).tobytes()
            for a in (plan.rotations_rad, plan.lengths_mm, plan.duty_cycles)
        )
        if key in seen:  # the same commands as an earlier candidate: the same risk
            risks.append(replace(seen[key], name=name, plan=plan))
            continue
        base = np.diff(work.base_for_tip_arc(plan.insertion_depths_mm), prepend=0.0)
        m = outcome_model(plan, scenario, work, uncertainty, base, quick, private=False)
        x = np.array([[d[n] for n in m.names] for d in drawn]).reshape(draws, len(m.names))
        tol = scenario.tolerance_mm if tolerance_mm is None else tolerance_mm
        risks.append(_risk(name, plan, m, x, tol))
        seen[key] = risks[-1]
    best = _choose(risks, objective, max_collision)
    if progress is not None:
        progress(len(candidates), len(candidates), risks[best].name)
    return RobustPlan(risks[best].plan, risks[best].name, tuple(risks), objective)
