"""Numbers as needlesteer's JSON files hold them: rounded to 1e-6, ``null`` when not finite.

Rounding to a fixed number of decimals (mm, deg, s) makes the same input give the same file
on any machine; JSON has no infinity or NaN, so a non-finite value is written as ``null``
(next to a status field that says why, e.g. ``cost_status = "collision"``). Cost: one pass
over the values.

This module imports only numpy: any layer that hands out file-ready numbers may use it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["DIGITS", "finite_or_none", "rounded"]

DIGITS = 6
"""Decimals kept in the files (1e-6 mm, deg, s)."""


def finite_or_none(x: float) -> float | None:
    """A finite number rounded for the file, or None for inf/NaN.

    >>> finite_or_none(1.23456789), finite_or_none(float("inf"))
    (1.234568, None)
    """
    x = float(x)
    return round(x, DIGITS) if math.isfinite(x) else None


def rounded(a: Any) -> Any:
    """Nested lists of rounded numbers (None for non-finite values).

    >>> rounded([[0.1234567, float("nan")], [2.0, -1e-9]])
    [[0.123457, None], [2.0, -0.0]]
    """
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0:
        return finite_or_none(float(arr))
    return [rounded(v) for v in arr]
