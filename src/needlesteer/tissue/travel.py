"""Base travel and tip arc length: the puncture and the axial loss, both ways.

Before the puncture the base travel indents the surface (``puncture_base_mm`` of it,
where the reaction reaches the puncture force); after it a fraction ``axial_loss`` of
every millimetre of base travel is lost (shaft compression, slack), so the tip's arc
length in the tissue is ``s = (b - b_p)(1 - axial_loss)`` for base travel ``b``.
:func:`tip_arc_for_base` and :func:`base_for_tip_arc` are the relation and its inverse;
O(1) per value once the model's puncture point is known (one condensed solve, cached by
the model).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = ["base_for_tip_arc", "tip_arc_for_base"]


def tip_arc_for_base(model: TissueModel, base_mm: float) -> float:
    """Tip arc length inside the tissue (mm) for a base travel (mm): 0 before the puncture.

    Parameters
    ----------
    model : TissueModel
        Its ``puncture_base_mm`` and ``interaction.axial_loss``.
    base_mm : float
        Base travel from the first contact, mm.
    """
    b_p = model.puncture_base_mm
    return max(0.0, (base_mm - b_p) * (1.0 - model.interaction.axial_loss))


def base_for_tip_arc(model: TissueModel, arc_mm: FloatArray) -> FloatArray:
    """Base travel (mm) that puts the tip at arc length ``arc_mm`` (inverse of the losses).

    For arc 0 it is the puncture point: the base travel spent indenting the surface.

    Parameters
    ----------
    model : TissueModel
    arc_mm : array_like, shape (N,)
        Tip arc lengths in the tissue, mm.

    Returns
    -------
    ndarray, shape (N,)
    """
    arc = np.asarray(arc_mm, dtype=np.float64)
    return np.asarray(model.puncture_base_mm + arc / (1.0 - model.interaction.axial_loss))
