"""The marks every figure shares: the colours of target, obstacles and path, and the dashed
circle of radius d0 (the cost's safety distance) drawn around each obstacle.

The circles are one :class:`~matplotlib.collections.EllipseCollection` in data units, so
where a panel stretches x they are ellipses, and an animation moves them all with one
``set_offsets``: O(K) for K obstacles, nothing precomputed.
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import EllipseCollection

from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

__all__ = ["OBSTACLE", "PATH", "TARGET", "obstacle_circles", "own_markers", "safety_radii"]

TARGET = "#27ae60"
"""The target's colour."""

OBSTACLE = "#c0392b"
"""The obstacles' colour."""

PATH = "#1f4e9c"
"""The planned path's colour."""


def own_markers(names: tuple[str, ...] | list[str]) -> list[int]:
    """The indices of a run's markers that are the scenario's own (the target and the
    point obstacles), not the points that track its structures (``@NAME:k``)."""
    from needlesteer.anatomy.moving import is_tracking

    return [k for k, n in enumerate(names) if not is_tracking(n)]


def safety_radii(scenario: Scenario, count: int | None = None) -> FloatArray:
    """Each obstacle's radius plus its safety margin d0 (K,), mm: where it starts to repel.
    For ``count`` markers that are not the scenario's K obstacles (a run of another
    scenario), the cost's d0 for each."""
    if count is not None and count != len(scenario.obstacles):
        return np.full(count, scenario.cost.d0_mm)
    return scenario.obstacle_radii_mm + scenario.obstacle_margins_mm


def obstacle_circles(ax: Axes, xy_mm: FloatArray, d0_mm: float | FloatArray) -> EllipseCollection:
    """A dashed circle of radius d0 around each obstacle (one radius, or one per obstacle:
    :func:`safety_radii`), as one collection, with a stand-in for the legend.

    Parameters
    ----------
    ax : Axes
    xy_mm : ndarray, shape (K, 2)
        The obstacles' centres, mm.
    d0_mm : float or ndarray, shape (K,)
        The circles' radius, mm.

    Returns
    -------
    EllipseCollection
        The circles; move them with ``set_offsets``.

    Examples
    --------
    >>> from needlesteer.plot.canvas import new_figure
    >>> ax = new_figure(2.0, 2.0, 50).subplots()
    >>> circles = obstacle_circles(ax, np.array([[1.0, 2.0], [3.0, 4.0]]), 0.5)
    >>> circles.get_widths().tolist()  # the diameters, mm
    [1.0, 1.0]
    """
    xy = np.asarray(xy_mm, dtype=float).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(d0_mm, dtype=float), (len(xy),))
    circles = EllipseCollection(
        2.0 * radii,
        2.0 * radii,
        np.zeros(len(xy)),
        units="xy",
        offsets=xy,
        offset_transform=ax.transData,
        facecolors="none",
        edgecolors=OBSTACLE,
        linestyles="--",
        linewidths=0.6,
        zorder=2,
    )
    ax.add_collection(circles, autolim=False)
    if len(xy):
        ax.plot(
            [],
            [],
            "o",
            ms=9,
            mfc="none",
            mec=OBSTACLE,
            mew=0.6,
            label=(
                f"d0 = {radii[0]:g} mm around each obstacle"
                if np.all(radii == radii[0])
                else "each obstacle's safety margin"
            ),
        )
    return circles
