"""The needle's path as the tissue model sees it, as a function of arc length.

The needle follows its own path (the kinematics of :mod:`needlesteer.kinematics`): a point of
the shaft that is at arc length s from the entry stays on the path as the needle advances.
The 2D tissue model sees the path's projection onto its XOY plane, the 3D model the 3D
curve itself (out-of-plane bends included); both sample it every 0.1 mm of arc length and
interpolate linearly (chord error under 1e-6 mm for radii over 1 m).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from needlesteer.kinematics import Curvature, positions_at_depths
from needlesteer.se3 import FloatArray

__all__ = ["NeedlePath"]


@dataclass(frozen=True)
class NeedlePath:
    """Path samples: arc length (n,), positions (n, d) and unit tangents (n, d), d = 2 (the
    XOY projection) or 3."""

    s_mm: FloatArray
    points_mm: FloatArray
    tangent: FloatArray

    @property
    def dim(self) -> int:
        """The number of coordinates of the path's points (2 or 3)."""
        return int(self.points_mm.shape[1])

    @classmethod
    def from_plan(
        cls,
        T_world_start: FloatArray,
        rotations_rad: FloatArray,
        lengths_mm: FloatArray,
        kappa: Curvature,
        extra_mm: float = 5.0,
        spacing_mm: float = 0.1,
        dim: int = 2,
    ) -> NeedlePath:
        """The path of a plan, continued straight for ``extra_mm`` past its end; its first
        ``dim`` world coordinates (2: the projection onto XOY, 3: the curve itself).

        Examples
        --------
        A straight needle entering along world +y (body z = y, body y = -z):

        >>> T = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
        >>> xy, t = NeedlePath.from_plan(T, np.zeros(1), np.array([10.0]), 0.0).at(4.0)
        >>> xy.round(9), t.round(9)
        (array([0., 4.]), array([0., 1.]))
        """
        total = float(np.sum(lengths_mm))
        s = np.arange(0.0, total + 1e-9, spacing_mm)
        if s[-1] < total:
            s = np.append(s, total)
        pts = positions_at_depths(T_world_start, rotations_rad, lengths_mm, kappa, s)[:, :dim]
        d = np.gradient(pts, s, axis=0)
        end_dir = d[-1] / max(float(np.linalg.norm(d[-1])), 1e-12)
        ext = total + np.arange(spacing_mm, extra_mm + 1e-9, spacing_mm)
        pts = np.vstack([pts, pts[-1] + (ext - total)[:, None] * end_dir])
        s = np.concatenate([s, ext])
        d = np.gradient(pts, s, axis=0)
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        tangent = d / np.where(norm > 1e-12, norm, 1.0)
        return cls(s_mm=s, points_mm=pts, tangent=tangent)

    @cached_property
    def _table(self) -> tuple[FloatArray, FloatArray]:
        """Positions and tangents side by side (n, 2d), and their slopes per mm (n - 1, 2d)."""
        v = np.hstack([self.points_mm, self.tangent])
        return v, np.diff(v, axis=0) / np.diff(self.s_mm)[:, None]

    def at(self, s_mm: FloatArray | float) -> tuple[FloatArray, FloatArray]:
        """Positions and unit tangents at arc lengths ``s_mm`` (clamped to the samples),
        each of shape ``s_mm.shape + (d,)``.

        Linear interpolation (what ``np.interp`` does), with one search for all the
        columns: the real-time step calls this a few times per step.
        """
        d = self.dim
        s = np.asarray(s_mm, dtype=np.float64)
        # (np.minimum/np.maximum: np.clip's overhead is most of the cost at a few points)
        sv = np.minimum(np.maximum(s.reshape(-1), self.s_mm[0]), self.s_mm[-1])
        i = np.minimum(np.searchsorted(self.s_mm, sv, side="right") - 1, len(self.s_mm) - 2)
        v, slope = self._table
        out = v[i] + slope[i] * (sv - self.s_mm[i])[:, None]
        norm = (
            np.sqrt(out[:, 2] ** 2 + out[:, 3] ** 2)
            if d == 2
            else np.sqrt(np.einsum("ij,ij->i", out[:, d:], out[:, d:]))
        )
        t = out[:, d:] / np.maximum(norm, 1e-12)[:, None]
        return out[:, :d].reshape(*s.shape, d), t.reshape(*s.shape, d)

    def project(self, xy_mm: FloatArray, s_guess: FloatArray) -> FloatArray:
        """Arc lengths of the path points nearest to points (M, d), near ``s_guess`` (M,).

        One Newton step from the guess, kept within the sampled path.
        """
        lo, hi = float(self.s_mm[0]), float(self.s_mm[-1])
        s0 = np.minimum(np.maximum(np.asarray(s_guess, dtype=np.float64), lo), hi)
        p, t = self.at(s0)
        return np.asarray(
            np.minimum(np.maximum(s0 + np.einsum("ij,ij->i", xy_mm - p, t), lo), hi),
            dtype=np.float64,
        )
