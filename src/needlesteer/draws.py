"""Random planning scenarios in a phantom: the test bed of the planner benchmarks.

:func:`random_scenario` keeps a base scenario's tissue, needle, entry, interaction and
planner settings, and draws a new target and new obstacles:

- the target at an axial depth uniform in ``depth_mm`` (60-130 mm) along the entry axis,
  off the axis by a radial offset uniform in [0, 0.8] of the single arc's reach at that
  depth (``r_max = (1 - sqrt(1 - (kappa a)^2)) / kappa``, :mod:`needlesteer.reachability`),
  in a direction uniform over the turn; kept when the inverse kinematics reaches it from
  the entry (redrawn otherwise);
- 2-6 point obstacles, half near the straight line from the entry to the target (at
  depths from 15 mm to 15 mm short of the target, 1-4 mm off the line), half near the
  target's approach (8-25 mm short of it, 1-3 mm off the line); none within 3 mm of the
  target, and all inside the tissue block.

Every draw is validated as a scenario, so what it returns plans and simulates like a file.
Randomness is explicit: the caller passes a ``numpy.random.Generator``, and the same
generator state gives the same scenario. Cost: per target try one reachability solve
(:func:`needlesteer.reachability.reachability`, four starts), at most 200 tries; the
obstacles are drawn by rejection, O(count) expected tries.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from needlesteer.reachability import outer_offset_mm, reachability
from needlesteer.scenario import Scenario, scenario_from_dict, scenario_to_dict

__all__ = ["random_scenario"]

_MAX_TRIES = 200


def _unit_normals(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) that make a right-handed frame with the unit ``axis`` (3,)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def random_scenario(
    base: Scenario,
    rng: np.random.Generator,
    *,
    name: str = "random",
    depth_mm: tuple[float, float] = (60.0, 130.0),
    obstacles: tuple[int, int] = (2, 6),
) -> Scenario:
    """A scenario like ``base`` with a drawn target and obstacles; see the module docstring.

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> s = random_scenario(load_scenario("paper-phantom"), np.random.default_rng(0))
    >>> 2 <= len(s.obstacles) <= 6
    True
    """
    T0 = base.entry.pose()
    start, axis = T0[:3, 3], T0[:3, 2]
    u, v = _unit_normals(axis)
    kappa = base.needle.curvature_per_mm
    lo, hi = np.zeros(3), np.asarray(base.tissue.size_mm, dtype=np.float64)
    lengths = np.asarray(base.insertion.segment_lengths_mm, dtype=np.float64)
    for _ in range(_MAX_TRIES):
        a = float(rng.uniform(*depth_mm))
        r = float(rng.uniform(0.0, 0.8)) * outer_offset_mm(kappa, a)
        phi = float(rng.uniform(0.0, 2.0 * np.pi))
        target = start + a * axis + r * (np.cos(phi) * u + np.sin(phi) * v)
        if not np.all((target > lo) & (target < hi)):
            continue
        scaled = lengths * a / lengths.sum() * 1.05
        reach = reachability(
            T0, target, kappa, scaled, base.needle.length_mm, base.tolerance_mm, n_starts=4
        )
        if reach.reachable:
            break
    else:  # pragma: no cover - a base scenario whose entry reaches nothing at these depths
        raise ValueError(f"no reachable target at depths {depth_mm} mm from {base.name!r}")
    line = target - start
    length = float(np.linalg.norm(line))
    direction = line / length
    nu, nv = _unit_normals(direction)
    count = int(rng.integers(obstacles[0], obstacles[1] + 1))
    placed: list[np.ndarray] = []
    while len(placed) < count:
        near_target = len(placed) % 2 == 1
        if near_target:
            along = length - float(rng.uniform(8.0, 25.0))
            off = float(rng.uniform(1.0, 3.0))
        else:
            along = float(rng.uniform(15.0, max(15.0, length - 15.0)))
            off = float(rng.uniform(1.0, 4.0))
        psi = float(rng.uniform(0.0, 2.0 * np.pi))
        p = start + along * direction + off * (np.cos(psi) * nu + np.sin(psi) * nv)
        if np.all((p > lo) & (p < hi)) and np.linalg.norm(p - target) >= 3.0:
            placed.append(p)
    data: dict[str, Any] = scenario_to_dict(base)
    data["name"] = name
    data["description"] = f"{name}: a random target and obstacles in {base.name}"
    data["target"] = {**data["target"], "position_mm": [float(c) for c in target]}
    data["obstacles"] = [
        {"name": f"O{i + 1}", "position_mm": [float(c) for c in p], "radius_mm": 0.0}
        for i, p in enumerate(placed)
    ]
    return scenario_from_dict(data, source=name)
