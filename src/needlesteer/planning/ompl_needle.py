"""The needle as an OMPL control problem: its state space, propagator, validity and goal.

The pieces :func:`~needlesteer.planning.sampling.plan_sampling` hands to OMPL's control
layer (Şucan, Moll and Kavraki 2012), kept apart from the planner so each is tested alone:

- **State**: the tip frame (position in R^3, orientation in SO(3)), the inserted length,
  and the clearance slack of the step that led to it. The orientation is a
  parallel-transport frame: its z is the needle's tangent, and its roll is carried along
  the arcs unchanged, so a bevel angle measured from its y axis means the same thing over a
  whole motion (:func:`transport_step`).
- **Control**: the bevel angle ``phi`` in that frame and, with duty-cycled spinning, the
  spinning share (:mod:`needlesteer.duty_cycle`): an arc of curvature
  ``(1 - duty) kappa`` toward ``phi``. A motion applies one control for whole propagation
  steps of ``step_mm``.
- **Propagator**: the kinematics' closed-form arc, no numerical integration:
  ``T @ Rz(phi) @ Arc(kappa_e, l) @ Rz(-phi)``. Repeated steps of one control compose to
  one arc exactly, so a motion is one segment of the plan.
- **Validity**: the propagator measures each step's swept tip against every obstacle
  (:class:`Sweep`): the smallest distance, less what the obstacle needs (the needle's
  radius, the obstacle's and the margin), at samples no more than ``spacing`` apart (both
  ends included), less half the spacing. Distances are 1-Lipschitz along the arc, so a
  step with slack >= 0 keeps its whole arc clear: the check is conservative, never
  optimistic. The tip must also stay inside the tissue block (at the samples) and within
  the needle's length. Where the point obstacles move with the insertion (an
  :class:`ObstacleTrack` against the tip's arc length: the tissue model's insertion of
  an earlier plan, :mod:`~needlesteer.planning.sampling_tissue`), each sample meets them
  where the track has them at its own depth, and each obstacle's distance is lowered
  further by how far the track moves it within half the spacing of that depth (its
  path length there): a point of the arc between two samples is within half the spacing
  of one, and its obstacle within that path length of the sample's.
- **Goal**: within the tolerance of the target, or a state the target is reachable from by
  one clear arc (:func:`~needlesteer.duty_cycle.arc_to_point`, with spinning; without,
  the first of those arcs at full curvature that the inverse kinematics of two segments
  finds): the connection is remembered and appended to the path (:class:`NeedleGoal`).

Cost: a propagation step is O(K) for K obstacles at its samples (O(Q) per structure of Q
query costs); the goal's distance one closed-form arc and one sweep (with the two-segment
inverse kinematics only where spinning is off and the target is in the cone).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.anatomy import Structure
from needlesteer.duty_cycle import Arc, arc_to_point
from needlesteer.kinematics import inverse_kinematics
from needlesteer.planning.predictor import interpolate_rows
from needlesteer.planning.problem import PlanningProblem
from needlesteer.se3 import FloatArray
from needlesteer.segment import segment_transform

__all__ = [
    "SLACK_BOUND",
    "ControlSettings",
    "NeedleGoal",
    "NeedleSpace",
    "ObstacleTrack",
    "Sweep",
    "control_curvature",
    "control_setup",
    "goal_class",
    "spin_share",
    "transport_step",
    "two_arcs",
]

SLACK_BOUND = 1e6  # the slack component's bounds (it is never sampled with meaning)


def _rz(phi: float) -> FloatArray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def spin_share(u: float) -> float:
    """The spinning share of a control's second coordinate ``u`` (0..1): ``2 u - 1`` above
    a half, 0 below it, so that half of the tree's motions bend at the needle's full
    curvature (uniform shares bend at half of it on average, and the tree steers worse)."""
    return max(0.0, 2.0 * u - 1.0)


def control_curvature(control: Any, kappa: float, duty_cycling: bool) -> float:
    """The curvature (1/mm) a control bends at: the needle's, less its spin share."""
    return kappa * (1.0 - spin_share(control[1])) if duty_cycling else kappa


def transport_step(T: FloatArray, phi: float, kappa: float, length: float) -> FloatArray:
    """The frame after an arc of ``length`` at curvature ``kappa`` toward the bevel angle
    ``phi`` of the parallel-transport frame ``T``: ``T Rz(phi) Arc Rz(-phi)``.

    A half turn toward -x: the tip ends 20 mm across, pointing back, its x axis reversed
    with it (the frame turns about its y axis only, never about its tangent).

    >>> T = transport_step(np.eye(4), np.pi / 2, 0.1, 10 * np.pi)
    >>> np.round(T[:3, 3], 9).tolist(), np.round(T[:3, 0], 9).tolist()
    ([-20.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    """
    return np.asarray(T @ segment_transform(phi, length, kappa) @ _rz(-phi))


@dataclass(frozen=True)
class Sweep:
    """The clearance slack of arcs swept by the tip: what :class:`NeedleSpace` calls valid.

    Attributes
    ----------
    centres_mm : ndarray, shape (K, 3)
        Point obstacles.
    needs_mm : ndarray, shape (K,)
        The distance each needs from the needle's axis: the needle's radius, the
        obstacle's, and the margin.
    structures : tuple of Structure
        Obstacles of real shape, each needing ``structure_need_mm``.
    structure_need_mm : float
    lower_mm, upper_mm : ndarray, shape (3,)
        The tissue block the tip stays in.
    spacing_mm : float
        Largest distance between the samples of an arc.
    track : ObstacleTrack, optional
        The point obstacles move with the insertion (module docstring); None: they stay
        at ``centres_mm``.
    """

    centres_mm: FloatArray
    needs_mm: FloatArray
    structures: tuple[Structure, ...]
    structure_need_mm: float
    lower_mm: FloatArray
    upper_mm: FloatArray
    spacing_mm: float
    track: ObstacleTrack | None = None

    def arc_lengths(self, length: float) -> FloatArray:
        """The samples' arc lengths (N,) along an arc of ``length``, its ends included."""
        n = max(1, math.ceil(length / self.spacing_mm - 1e-9))
        return np.arange(n + 1, dtype=np.float64) * (length / n)

    def points(self, T: FloatArray, phi: float, kappa: float, length: float) -> FloatArray:
        """Samples (N, 3) of the arc, its ends included."""
        return self.points_at(T, phi, kappa, self.arc_lengths(length))

    def arc_slack(
        self, T: FloatArray, phi: float, kappa: float, length: float, depth_mm: float = 0.0
    ) -> float:
        """The slack of an arc from the frame ``T``, begun ``depth_mm`` into the insertion."""
        s = self.arc_lengths(length)
        return self.slack(self.points_at(T, phi, kappa, s), depth_mm + s)

    @staticmethod
    def points_at(T: FloatArray, phi: float, kappa: float, s: FloatArray) -> FloatArray:
        """The arc's points (N, 3) at arc lengths ``s`` (N,)."""
        if kappa > 0.0:  # the arc in its plane: no cancellation (sin^2, not 1 - cos)
            half = np.sin(0.5 * kappa * s)
            side, ahead = 2.0 * half * half / kappa, np.sin(kappa * s) / kappa
        else:
            side, ahead = np.zeros_like(s), s
        # the bend's direction, Rz(phi) y, and the axis, in the world
        bend = T[:3, :3] @ np.array([-math.sin(phi), math.cos(phi), 0.0])
        return np.asarray(T[:3, 3] + side[:, None] * bend + ahead[:, None] * T[:3, 2])

    def slack(self, points: FloatArray, depths_mm: FloatArray | None = None) -> float:
        """The smallest distance over ``points`` to an obstacle, less what it needs, less
        half the spacing (and, with a track, less each obstacle's motion near the point's
        depth: module docstring); or, if smaller, to the block's faces (at the samples: the
        tip enters through one, and leaving the block is not a collision), less 1e-9 mm of
        rounding. With a track, ``depths_mm`` (N,) are the points' tip arc lengths."""
        inside = float(np.min(np.minimum(points - self.lower_mm, self.upper_mm - points)))
        worst = np.inf
        half = 0.5 * self.spacing_mm
        if len(self.centres_mm):
            if self.track is None:
                d = np.sqrt(((points[:, None, :] - self.centres_mm[None]) ** 2).sum(axis=2))
            else:
                if depths_mm is None:
                    raise ValueError("a sweep with a track needs the points' depths")
                centres = self.track.at(depths_mm)
                d = np.sqrt(((points[:, None, :] - centres) ** 2).sum(axis=2))
                d = d - self.track.moves(depths_mm, half)
            worst = float((d - self.needs_mm).min())
        for s in self.structures:
            worst = min(worst, float(s.point_distances(points).min()) - self.structure_need_mm)
        return min(worst - half, inside + 1e-9)


class ObstacleTrack:
    """Point obstacles that move with the insertion: where they are at each tip arc length,
    and how far they move near it.

    Parameters
    ----------
    depth_mm : array_like, shape (S,)
        Tip arc length of each state, non-decreasing: a depth repeats where the markers
        move while the tip stays (the indentation before the puncture, a rest).
    obstacles_mm : array_like, shape (S, K, 3)
        The obstacles at each state; linear in depth between states.

    Examples
    --------
    An obstacle that moves 1 mm across while the tip goes from 10 to 12 mm deep:

    >>> t = ObstacleTrack([0.0, 10.0, 12.0], [[[5.0, 0, 0]], [[5.0, 0, 0]], [[6.0, 0, 0]]])
    >>> t.at(np.array([11.0])).tolist(), t.moves(np.array([11.0]), 0.5).tolist()
    ([[[5.5, 0.0, 0.0]]], [[0.5]])
    """

    def __init__(self, depth_mm: ArrayLike, obstacles_mm: ArrayLike):
        self.depth_mm = np.array(depth_mm, dtype=np.float64)
        self.obstacles_mm = np.array(obstacles_mm, dtype=np.float64)
        steps = np.linalg.norm(np.diff(self.obstacles_mm, axis=0), axis=2)
        # each obstacle's path length along the states: its motion between two depths
        self.travelled_mm = np.concatenate([np.zeros((1, steps.shape[1])), np.cumsum(steps, 0)])

    def at(self, depths_mm: FloatArray) -> FloatArray:
        """The obstacles (N, K, 3) at tip arc lengths (N,) (at a repeated depth, its last
        state; held beyond the ends)."""
        return interpolate_rows(depths_mm, self.depth_mm, self.obstacles_mm)

    def moves(self, depths_mm: FloatArray, half_mm: float) -> FloatArray:
        """How far (N, K) each obstacle moves while the tip is within ``half_mm`` of each
        depth (N,), the states of a repeated depth inside that window included."""
        lo = np.asarray(depths_mm, dtype=np.float64) - half_mm
        q, c = self.depth_mm, self.travelled_mm
        end = interpolate_rows(lo + 2.0 * half_mm, q, c)  # a repeated depth's last state
        if len(q) == 1:
            return np.zeros_like(end)
        # the window's start at a repeated depth's first state: the earlier sample wins
        i = np.clip(np.searchsorted(q, lo, side="left") - 1, 0, len(q) - 2)
        span = q[i + 1] - q[i]
        w = np.where(span > 0.0, np.clip((lo - q[i]) / np.where(span > 0, span, 1.0), 0, 1), 0.0)
        start = c[i] + (c[i + 1] - c[i]) * w[:, None]
        return np.asarray(end - start, dtype=np.float64)


class NeedleSpace:
    """The needle's OMPL state space and the conversions between its states and frames.

    ``ob`` is :mod:`ompl.base` (imported by the caller: OMPL is needed only to plan with
    it). Subspaces: position (weight 1), orientation (weight ``turn_weight_mm`` per radian
    of SO(3) distance), inserted length (weight ``length_weight``: 0, or 1 where the
    length is the cost, :func:`~needlesteer.planning.sampling.plan_sampling`'s AO-RRT),
    slack (weight 0).
    """

    def __init__(
        self,
        ob: Any,
        lower_mm: FloatArray,
        upper_mm: FloatArray,
        needle_length_mm: float,
        turn_weight_mm: float,
        length_weight: float,
    ) -> None:
        position = ob.RealVectorStateSpace(3)
        bounds = ob.RealVectorBounds(3)
        for i in range(3):
            bounds.setLow(i, float(lower_mm[i]))
            bounds.setHigh(i, float(upper_mm[i]))
        position.setBounds(bounds)
        self.space = ob.CompoundStateSpace()
        self.space.addSubspace(position, 1.0)
        self.space.addSubspace(ob.SO3StateSpace(), turn_weight_mm)
        for high, weight in ((needle_length_mm, length_weight), (SLACK_BOUND, 0.0)):
            line = ob.RealVectorStateSpace(1)
            b = ob.RealVectorBounds(1)
            b.setLow(-SLACK_BOUND if high == SLACK_BOUND else 0.0)
            b.setHigh(high)
            line.setBounds(b)
            self.space.addSubspace(line, weight)

    @staticmethod
    def frame(state: Any) -> FloatArray:
        """The (4, 4) frame of a state (its quaternion normalised: OMPL's SO(3) sampler
        and copies keep it unit only to rounding)."""
        p, q = state[0], state[1]
        x, y, z, w = q.x, q.y, q.z, q.w
        n = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / n, y / n, z / n, w / n
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), p[0]],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), p[1]],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), p[2]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )

    @staticmethod
    def set_frame(state: Any, T: FloatArray) -> None:
        """Write the frame ``T`` into a state (its rotation as a unit quaternion)."""
        p = state[0]
        p[0], p[1], p[2] = float(T[0, 3]), float(T[1, 3]), float(T[2, 3])
        x, y, z, w = _quaternion(T[:3, :3])
        q = state[1]
        q.x, q.y, q.z, q.w = x, y, z, w

    @staticmethod
    def key(state: Any) -> tuple[float, ...]:
        """A state's position and length, exactly: the goal remembers connections by it."""
        p = state[0]
        return (p[0], p[1], p[2], state[2][0])


def _quaternion(R: FloatArray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method: the largest pivot)."""
    t = float(R[0, 0] + R[1, 1] + R[2, 2])
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
    v = [0.0, 0.0, 0.0]
    v[i] = s / 4
    v[j] = (R[j, i] + R[i, j]) / s
    v[k] = (R[k, i] + R[i, k]) / s
    return (v[0], v[1], v[2], (R[k, j] - R[j, k]) / s)


@functools.cache
def goal_class(ob: Any) -> type:
    """:class:`NeedleGoal` on OMPL's sampleable goal region (made once OMPL is imported)."""

    class _Goal(ob.GoalSampleableRegion):  # type: ignore[misc]
        def __init__(self, si: Any, needle: NeedleGoal, tolerance_mm: float) -> None:
            super().__init__(si)
            self.needle = needle  # nanobind classes take one base: the goal is held
            self.setThreshold(tolerance_mm)

        def distanceGoal(self, state: Any) -> float:  # noqa: N802 (OMPL's name)
            return self.needle.distance(state)

        def sampleGoal(self, state: Any) -> None:  # noqa: N802
            self.getSpaceInformation().copyState(state, self.needle.target_state)

        def maxSampleCount(self) -> int:  # noqa: N802
            return 1

    return _Goal


class NeedleGoal:
    """The target, and the states it is reachable from by a clear connection.

    ``connect(state)`` gives the connecting arcs from a state (None: none); a state with
    one has distance 0 (satisfied), the others their tip's distance to the target.
    ``connections`` maps :meth:`NeedleSpace.key` of each satisfied state to its arcs.
    """

    def __init__(
        self,
        connect: Callable[[Any], Arc | tuple[Arc, ...] | None],
        target_state: Any,
        target_mm: FloatArray,
    ) -> None:
        self.connect = connect
        self.target_state = target_state
        self.target_mm = target_mm
        self.connections: dict[tuple[float, ...], tuple[Arc, ...]] = {}

    def distance(self, state: Any) -> float:
        """The goal distance OMPL minimises (0 once a connection exists)."""
        p = state[0]
        d = math.dist((p[0], p[1], p[2]), self.target_mm.tolist())
        key = NeedleSpace.key(state)
        if key in self.connections:
            return 0.0
        arcs = self.connect(state)
        if arcs is None:
            return d
        self.connections[key] = arcs if isinstance(arcs, tuple) else (arcs,)
        return 0.0


def two_arcs(
    T: FloatArray, target_mm: FloatArray, kappa: float, remaining_mm: float
) -> tuple[Arc, Arc] | None:
    """Two arcs at full curvature ``kappa`` from the parallel-transport frame ``T`` to the
    target (the inverse kinematics of two segments, the first from a few lengths), as
    bevel angles in ``T``; None when none is found within ``remaining_mm`` (damped least
    squares alone: the trust-region fallback costs ten times more here, where most targets
    are in the two arcs' dead zone and no solve can succeed)."""
    one = arc_to_point(T, target_mm, kappa)
    if one is None or one.length_mm > remaining_mm:
        return None
    for share in (0.5, 0.25, 0.75):
        first = share * one.length_mm
        sol = inverse_kinematics(
            T,
            target_mm,
            [first, one.length_mm - first],
            kappa,
            [one.phi_rad, math.pi],
            last_length_bounds_mm=(0.0, remaining_mm - first),
            tol_mm=1e-7,
            fallback=False,
        )
        if sol.reachable:
            a = Arc(float(sol.rotations_rad[0]), kappa, first)
            b = Arc(
                float(sol.rotations_rad[0] + sol.rotations_rad[1]), kappa, float(sol.lengths_mm[1])
            )
            return a, b
    return None


@dataclass(frozen=True)
class ControlSettings:
    """How the tree grows: spinning in the controls, the propagation step (mm) and the
    longest motion (steps), the metric's mm per radian, the share of goal samples."""

    duty_cycling: bool
    step_mm: float
    max_steps: int
    turn_weight_mm: float
    goal_bias: float


def control_setup(
    ob: Any,
    oc: Any,
    problem: PlanningProblem,
    sweep: Sweep,
    cap_mm: float,
    connect: Callable[[Any], Arc | tuple[Arc, ...] | None],
    c: ControlSettings,
    length_cost: bool = False,
) -> tuple[Any, NeedleGoal]:
    """OMPL's control problem of the needle (module docstring) with an RRT planner: the
    ``SimpleSetup`` and the goal. States are valid within ``cap_mm`` of insertion; with
    ``length_cost`` (AO-RRT), within it counting the straight distance still to go."""
    kappa, target = problem.kappa, np.asarray(problem.target_mm, dtype=np.float64)
    space = NeedleSpace(
        ob, sweep.lower_mm, sweep.upper_mm, cap_mm, c.turn_weight_mm, 1.0 if length_cost else 0.0
    )
    dims = 2 if c.duty_cycling else 1
    controls = oc.RealVectorControlSpace(space.space, dims)
    bounds = ob.RealVectorBounds(dims)
    bounds.setLow(0, -math.pi)
    bounds.setHigh(0, math.pi)
    if c.duty_cycling:
        bounds.setLow(1, 0.0)
        bounds.setHigh(1, 1.0)
    controls.setBounds(bounds)
    setup = oc.SimpleSetup(controls)
    si = setup.getSpaceInformation()

    def propagate(state: Any, control: Any, duration: float, result: Any) -> None:
        T = NeedleSpace.frame(state)
        phi = control[0]
        bend = control_curvature(control, kappa, c.duty_cycling)
        slack = sweep.arc_slack(T, phi, bend, duration, state[2][0])
        NeedleSpace.set_frame(result, transport_step(T, phi, bend, duration))
        result[2][0] = state[2][0] + duration
        result[3][0] = slack

    def valid(state: Any) -> bool:
        p = state[0]
        ahead = math.dist((p[0], p[1], p[2]), target.tolist()) if length_cost else 0.0
        return bool(state[3][0] >= 0.0 and state[2][0] + ahead <= cap_mm)

    setup.setStatePropagator(propagate)
    setup.setStateValidityChecker(valid)
    si.setPropagationStepSize(c.step_mm)
    si.setMinMaxControlDuration(1, c.max_steps)
    setup.setStartState(_state(space, problem.T_world_start, SLACK_BOUND))
    T_goal = problem.T_world_start.copy()
    T_goal[:3, 3] = target
    goal = NeedleGoal(connect, _state(space, T_goal, 0.0), target)
    setup.setGoal(goal_class(ob)(si, goal, problem.tolerance_mm))
    planner = oc.RRT(si)
    planner.setGoalBias(c.goal_bias)
    setup.setPlanner(planner)
    return setup, goal


def _state(space: NeedleSpace, T: FloatArray, slack: float) -> Any:
    state = space.space.allocState()
    NeedleSpace.set_frame(state, T)
    state[2][0], state[3][0] = 0.0, slack
    return state
