"""needlesteer: plan and simulate bevel-tip flexible needle insertion into deforming soft tissue.

The core is a set of pure functions over numpy arrays (:mod:`needlesteer.se3`,
:mod:`needlesteer.kinematics`, :mod:`needlesteer.cost`), frozen values
(:class:`~needlesteer.scenario.Scenario`, :class:`~needlesteer.planning.PlanResult`) and
planners (:mod:`needlesteer.planning`). Units: mm, s, N; radians inside the code, degrees
only in files and on the command line.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("needlesteer")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
