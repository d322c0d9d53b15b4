"""The common base of the errors that mean "your input is wrong", not "needlesteer is broken".

A scenario file, an observation file, a mesh or a plan file that cannot be used raises a
subclass of :class:`NeedlesteerInputError`; each carries ``problems`` (a mesh error: its
message), one line per problem, each naming
the field, the value and what is allowed. The command line prints those lines and exits with
its input-error code; a library caller can catch the one base class.
"""

from __future__ import annotations

__all__ = ["NeedlesteerInputError"]


class NeedlesteerInputError(ValueError):
    """A user's mistake, reported by the CLI as one line per problem with its usual exit code.

    Subclasses set ``problems`` (one line per problem) and pass the joined lines to
    :class:`ValueError`, so ``str(error)`` reads the same as the CLI's lines.

    Examples
    --------
    >>> from needlesteer.io.plan_file import PlanFileError
    >>> from needlesteer.observations import ObservationError
    >>> from needlesteer.scenario import ScenarioError
    >>> from needlesteer.tissue.mesh import MeshError
    >>> all(issubclass(e, NeedlesteerInputError)
    ...     for e in (PlanFileError, ObservationError, ScenarioError, MeshError))
    True
    """
