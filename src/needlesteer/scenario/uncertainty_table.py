"""A scenario's ``[uncertainty]`` table: the distributions of its uncertain parameters.

Each parameter is a subtable named as :data:`UNCERTAIN_NAMES` (the calibration's
``--fit`` names and ``poisson``)::

    [uncertainty.modulus]
    kind = "uniform"        # or "normal"
    low = 0.7               # uniform: low and high; normal: mean and sd (>= 0)
    high = 1.3
    relative = true         # of a factor on the scenario's value (default false: the value)

:mod:`needlesteer.uncertainty` draws from it (``Uncertainty.from_scenario``). Cost: one
pass over the table.
"""

from __future__ import annotations

import math
from typing import Any, cast

from needlesteer.scenario.table import TableReader
from needlesteer.scenario.values import UncertainKind, UncertainParameter

__all__ = ["UNCERTAIN_NAMES", "read_uncertainty", "uncertainty_table"]

UNCERTAIN_NAMES = (
    "curvature",
    "friction",
    "cutting",
    "puncture",
    "axial-loss",
    "relaxation",
    "relaxation-time",
    "modulus",
    "poisson",
    "bevel-offset",
    "torsion-lag",
)
"""The parameters an ``[uncertainty]`` table may name (those of
:data:`needlesteer.uncertainty.UNCERTAIN`)."""

_KEYS = {"uniform": ("low", "high"), "normal": ("mean", "sd")}


def read_uncertainty(data: Any, problems: list[str]) -> tuple[UncertainParameter, ...]:
    """The ``[uncertainty]`` table's parameters, in its order; problems appended by name."""
    top = TableReader(data, "uncertainty", problems, list(UNCERTAIN_NAMES))
    out = []
    for name, table in top.data.items():
        if name not in UNCERTAIN_NAMES:
            continue  # reported by finish()
        sec = TableReader(
            table,
            f"uncertainty.{name}",
            problems,
            ["kind", "low", "high", "mean", "sd", "relative"],
        )
        kind = sec.string("kind", "the distribution", choices=tuple(_KEYS))
        relative = sec.data.get("relative", False)
        if not isinstance(relative, bool):
            sec.problem(sec.name("relative"), relative, "must be true or false")
            relative = False
        if not kind:
            sec.finish()
            continue
        first, second = _KEYS[kind]
        for other in (k for k in ("low", "high", "mean", "sd") if k not in (first, second)):
            if other in sec.data:
                sec.problem(
                    sec.name(other),
                    sec.data[other],
                    f"is not a key of a {kind} distribution ({first} and {second})",
                )
                sec.reported.add(other)
        a = sec.number(first, f"the distribution's {first}")
        b = sec.number(second, f"the distribution's {second}", ge=0.0 if kind == "normal" else None)
        if kind == "uniform" and a > b:
            sec.problem(sec.name("low"), a, f"must be <= high ({b:g})")
            a = math.nan
        sec.finish()
        if math.isfinite(a) and math.isfinite(b):
            out.append(UncertainParameter(name, cast(UncertainKind, kind), a, b, relative))
    top.finish()
    return tuple(out)


def uncertainty_table(parameters: tuple[UncertainParameter, ...]) -> dict[str, Any]:
    """The ``[uncertainty]`` table of the parameters (the inverse of :func:`read_uncertainty`)."""
    out: dict[str, Any] = {}
    for p in parameters:
        first, second = _KEYS[p.kind]
        out[p.name] = {"kind": p.kind, first: p.a, second: p.b, "relative": p.relative}
    return out
