"""The simulated plant of the closed loop: the world's tissue and needle, and its camera.

:class:`World` is a tissue model of the world's parameters (curvature, modulus, friction,
axial loss: :mod:`needlesteer.world`) with a needle whose tip turns less than the base
(torsion lag: the tip turns ``(1 - lag) phi``) and whose bevel is off by a constant angle
(:class:`NeedleErrors`). It is advanced by base travel and time, one tissue-model step
(:func:`needlesteer.tissue.model.step`) per call; the needle's path is rebuilt only when it
turns. :class:`Camera` reports the tip and the markers as :class:`Frame` records at its
rate with Gaussian noise (sigma per coordinate), dropped frames and a latency in frames
(:class:`ObservationSettings`); it draws ``3 + 3 m + 1`` numbers a frame for m markers,
in that order, from its generator.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from needlesteer.kinematics import positions_at_depths
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel, initial_state, step
from needlesteer.tissue.path import NeedlePath

__all__ = ["Camera", "Frame", "NeedleErrors", "ObservationSettings", "World"]


@dataclass(frozen=True)
class NeedleErrors:
    """How the world's needle differs from the commanded one.

    Attributes
    ----------
    torsion_lag : float
        Fraction of every commanded turn the tip misses (the tip turns ``(1 - lag) phi``).
    bevel_error_deg : float
        Constant offset of the tip's bevel angle from the base's, degrees.
    """

    torsion_lag: float = 0.0
    bevel_error_deg: float = 0.0


@dataclass(frozen=True)
class ObservationSettings:
    """The imaging: frame rate (Hz), noise (mm per coordinate), dropped frames, latency.

    Attributes
    ----------
    rate_hz : float
        Frames a second.
    noise_mm : float
        Standard deviation of the Gaussian noise on every coordinate, mm.
    drop_fraction : float
        Probability that a frame is lost.
    latency_frames : int
        Frames between taking a frame and delivering it.
    """

    rate_hz: float = 12.0
    noise_mm: float = 0.2
    drop_fraction: float = 0.0
    latency_frames: int = 0


@dataclass(frozen=True)
class Frame:
    """One observation: the tip and the markers (target first), with the base travel.

    ``base_mm`` is what the robot's encoder read when the frame was taken, ``moving``
    whether the base was inserting then. ``tip_mm`` (3,) is None and marker rows of
    ``markers_mm`` (m, 3) are NaN where the tracker did not see them. Positions in mm.
    """

    t_s: float
    base_mm: float
    tip_mm: FloatArray | None
    markers_mm: FloatArray
    moving: bool = True


class World:
    """The plant: the world's tissue and needle, advanced by base travel and time.

    Parameters
    ----------
    scenario : Scenario
        The world's scenario (its parameters are the truth).
    model : TissueModel, optional
        The world's tissue model (built when not given).
    errors : NeedleErrors
        How the world's needle differs from the commanded one; by default the world
        needle's own (its ``bevel_offset_deg`` and ``torsion_lag``, 0 unless drawn).
    """

    def __init__(
        self,
        scenario: Scenario,
        model: TissueModel | None = None,
        errors: NeedleErrors | None = None,
    ):
        self.scenario = scenario
        self.model = model if model is not None else TissueModel.from_scenario(scenario)
        needle = scenario.needle
        self.errors = errors or NeedleErrors(needle.torsion_lag, needle.bevel_offset_deg)
        self.T0 = scenario.entry.pose()
        self.kappa = scenario.needle.curvature_per_mm
        self.state = initial_state(self.model)
        self.base_mm = 0.0
        self._turns: list[float] = []  # the tip's turns
        self._starts: list[float] = []  # tip arc where each segment starts
        self._spins: list[float] = []  # each segment's spinning share
        self._path: NeedlePath | None = None

    def turn(self, commanded_rad: float, spin: float = 0.0) -> None:
        """Turn the base; the tip turns by less, and its bevel is off by a constant. The
        segment from here is spun over the share ``spin`` of its length: it bends at
        ``(1 - spin)`` times the world's curvature toward the bevel's angle
        (:mod:`needlesteer.duty_cycle`; the spin's turns forward and back cancel, so the
        torsion lag leaves the segment's angle as it leaves an unspun one's)."""
        actual = (1.0 - self.errors.torsion_lag) * commanded_rad
        if not self._turns:
            actual += np.radians(self.errors.bevel_error_deg)
        self._turns.append(float(actual))
        self._starts.append(self.state.tip_arc_mm)
        self._spins.append(float(spin))
        self._path = None

    def _segments(self) -> tuple[FloatArray, FloatArray, float | FloatArray]:
        starts = np.asarray(self._starts)
        ends = np.append(starts[1:], self.scenario.needle.length_mm)
        bends = self.kappa * (1.0 - np.asarray(self._spins)) if any(self._spins) else self.kappa
        return np.asarray(self._turns), np.maximum(ends - starts, 1e-9), bends

    def path(self) -> NeedlePath:
        """The needle's path: executed segments, the current one open to the needle's end."""
        if self._path is None:
            turns, arcs, bends = self._segments()
            self._path = self.model.needle_path(self.T0, turns, arcs, bends)
        return self._path

    def advance(self, base_mm: float, dt_s: float = 0.0) -> None:
        """Move the base to ``base_mm`` (mm), or rest ``dt_s`` (s) when it does not move.

        One tissue-model step: the plant's only way forward.
        """
        self.state = step(self.model, self.path(), self.state, float(base_mm), float(dt_s))
        self.base_mm = float(base_mm)

    def tip_mm(self) -> FloatArray:
        """The tip's position now (true), (3,) in mm."""
        turns, arcs, bends = self._segments()
        s = min(self.state.tip_arc_mm, float(arcs.sum()))
        return positions_at_depths(self.T0, turns, arcs, bends, np.array([s]))[0]

    def markers_mm(self) -> FloatArray:
        """The markers now (true), (m, 3) in mm, target first."""
        return np.asarray(self.state.markers_mm, dtype=np.float64).copy()


class Camera:
    """Frames of a world: Gaussian noise, dropped frames and a latency (in frames).

    Parameters
    ----------
    settings : ObservationSettings
    rng : numpy.random.Generator
        The noise and the dropped frames are drawn from it.
    """

    def __init__(self, settings: ObservationSettings, rng: np.random.Generator):
        self.settings = settings
        self.rng = rng
        self._queue: deque[Frame | None] = deque()

    def look(self, world: World, t_s: float, moving: bool) -> Frame | None:
        """The frame the tracker delivers now (taken ``latency_frames`` ago), or None."""
        st = self.settings
        truth = world.markers_mm()
        tip = world.tip_mm() + self.rng.normal(0.0, st.noise_mm, 3)
        markers = truth + self.rng.normal(0.0, st.noise_mm, truth.shape)
        dropped = self.rng.uniform() < st.drop_fraction
        frame = Frame(t_s, world.base_mm, tip, markers, moving)
        self._queue.append(None if dropped else frame)
        if len(self._queue) <= st.latency_frames:
            return None
        return self._queue.popleft()
