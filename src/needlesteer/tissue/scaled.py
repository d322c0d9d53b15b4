"""A tissue of another modulus from a model already built: its stiffness is a multiple of it.

In linear elasticity at a fixed Poisson ratio both Lamé parameters are proportional to
Young's modulus E, so the stiffness of the same mesh, supports and modulus pattern is
``K(E) = (E / E0) K(E0)`` and every compliance ``K^-1`` is ``s = E0 / E`` times the
other's. A world that differs from the planner's model only in its modulus (a
``--perturb`` draw, an uncertainty study) therefore needs no assembly, no factorisation and
no compliance column of its own: :class:`ScaledElastic` and :class:`ScaledCompliance`
answer with the shared model's, multiplied by ``s``: exact but for the rounding (one
multiplication, where a model built afresh rounds its own factorisation differently). The
rounding is not always all: an insertion's friction decides at every contact point whether
it sticks or slips, and a decision taken the other way at the margin moves the result by
some 1e-5 mm (measured: a plan's target error 3.322077 against 3.322085 mm in one world,
``tests/test_success.py``). The shared model's columns are computed once, for every world.

Cost: a multiplication of each block the step asks for; no memory of its own beyond the
stiffness when a direct solve asks for it (``K`` scaled by ``1 / s``, built on first use).
"""

from __future__ import annotations

import hashlib
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from needlesteer.tissue.compliance import Compliance
from needlesteer.tissue.factor import resolve_solver
from needlesteer.tissue.fe import ElasticModel

if TYPE_CHECKING:
    from needlesteer.se3 import FloatArray
    from needlesteer.tissue.probes import PointLoad, PointProbes

__all__ = ["ScaledCompliance", "ScaledElastic", "stiffness", "stiffness_key"]


def stiffness(
    model: Any, lam: float, mu: float, share: Any, scaled_share: bool, private: bool = False
) -> tuple[Any, ElasticModel, Compliance, bool]:
    """A tissue model's mesh, elastic model and compliance, and whether they were built:
    lent by ``share`` where it is a model of the same tissue (or, with ``scaled_share``, of
    another modulus alone: both scaled, see the module), else built on its mesh (the
    compliance empty, for the caller to fill from a cache). ``private``: the compliance
    lent is a copy of ``share``'s (:meth:`Compliance.copy`)."""
    same = share is not None and (
        share.stiffness_pattern == model.stiffness_pattern
        if scaled_share
        else share.fingerprint == model.fingerprint
    )
    if same:
        s = share.youngs_modulus_kpa / model.youngs_modulus_kpa
        compliance = share.compliance.copy() if private else share.compliance
        if s == 1.0:
            return share.mesh, share.elastic, compliance, False
        lent = ScaledElastic(share.elastic, s), ScaledCompliance(compliance, s)
        return share.mesh, *lent, False
    ms = model.mesh_settings
    elastic = ElasticModel(
        model.mesh,
        lam,
        mu,
        ms.fixed_edges,
        ms.order,
        model.modulus_factor,
        ms.roller_faces,
        ms.sparse_solver,
    )
    return model.mesh, elastic, Compliance(elastic, np.zeros(0, dtype=np.int64)), True


def stiffness_key(model: Any, modulus: tuple[float, ...]) -> str:
    """A hash of everything a tissue model's stiffness depends on (mesh, modulus pattern,
    material, order, supports), with the ``modulus`` given (none: the pattern alone)."""
    h = hashlib.sha256()
    for a in (model.mesh.p, model.mesh.t, model.modulus_factor):
        h.update(np.ascontiguousarray(a).tobytes())
    ms = model.mesh_settings
    h.update(repr((*modulus, model._material, ms.order, tuple(ms.fixed_edges))).encode())
    if ms.roller_faces:  # (so that a model without rollers keeps its key)
        h.update(repr(("rollers", *ms.roller_faces)).encode())
    # the factorisation's columns differ from another's in the last digits; CHOLMOD's
    # models keep the keys they had before there was a choice
    solver = resolve_solver(ms.sparse_solver, model.mesh.p.shape[0])
    if solver != "cholmod":
        h.update(repr(("solver", solver)).encode())
    return h.hexdigest()


class ScaledElastic(ElasticModel):
    """The elastic model of ``base``'s tissue with every compliance ``scale`` times its own
    (its modulus ``1 / scale`` times), sharing its mesh, basis, supports and factorisation.

    Parameters
    ----------
    base : ElasticModel
    scale : float
        The compliance factor, ``E_base / E`` (> 0).
    """

    def __init__(self, base: ElasticModel, scale: float):
        if not scale > 0.0:
            raise ValueError(f"a compliance scale of {scale!r}: it must be > 0")
        # the geometry and its lazy caches as they are now (the point location caches are
        # rebuilt on first use where the base had not built them); no stiffness of its own
        shared = {k: v for k, v in base.__dict__.items() if k not in ("K", "_factor")}
        self.__dict__.update(shared)
        self.base = base
        self.scale = float(scale)
        lam, mu, factor = base._lame
        self._lame = (lam / self.scale, mu / self.scale, factor)

    @cached_property
    def K(self) -> sp.csr_matrix:  # noqa: N802 (the stiffness is K in every text)
        """The stiffness (N, N): the base's over the scale."""
        return sp.csr_matrix(self.base.K * (1.0 / self.scale))

    @property
    def factorised(self) -> bool:
        """True once the base's stiffness has been factorised."""
        return self.base.factorised

    def _solve_free(self, rhs: FloatArray) -> FloatArray:
        """K_ff^-1 rhs: the base's solve, times the scale."""
        return self.base._solve_free(rhs) * self.scale


class ScaledCompliance(Compliance):
    """``base``'s compliance block, every answer ``scale`` times its own (see the module).

    Columns it lacks are computed by the base (and kept there for every world that shares
    it).
    """

    cacheable = False
    """Its block is another model's scaled, not what a cold run of its own model computes
    (to rounding only): it is never written as this model's cache entry."""

    def __init__(self, base: Compliance, scale: float):
        self.base = base
        self.scale = float(scale)
        self.model = base.model

    @property
    def size(self) -> int:
        """Number of dofs in the cached block (the base's)."""
        return self.base.size

    @property
    def n_solves(self) -> int:  # type: ignore[override]
        """Column solves so far (the base's)."""
        return self.base.n_solves

    def ensure(self, dofs: np.ndarray) -> None:
        """Add the dofs the base does not cache yet."""
        self.base.ensure(dofs)

    def copy(self) -> ScaledCompliance:
        """The same scale of a copy of the base's block."""
        return ScaledCompliance(self.base.copy(), self.scale)

    @property
    def history(self) -> tuple[int, ...]:
        """The base's history."""
        return self.base.history

    def held(self) -> tuple[np.ndarray, np.ndarray]:
        """The base's dofs and history."""
        return self.base.held()

    def export(self) -> tuple[np.ndarray, FloatArray, np.ndarray]:
        """The cached dofs, this tissue's block (the base's, scaled) and the history."""
        dofs, block, history = self.base.export()
        return dofs, block * self.scale, history

    def restore(
        self, dofs: np.ndarray, block: FloatArray, history: np.ndarray, copy: bool = True
    ) -> bool:
        """Refused: a scaled compliance holds nothing of its own."""
        raise TypeError("a scaled compliance is its base's: restore the base instead")

    def cross_points(self, a: PointProbes, *bs: PointProbes) -> FloatArray:
        """Dense ``P_a K^-1 P_b^T`` for each b (the base's, scaled)."""
        return self.base.cross_points(a, *bs) * self.scale

    def self_block(self, a: PointProbes) -> FloatArray:
        """Dense ``P_a K^-1 P_a^T`` (the base's, scaled)."""
        return self.base.self_block(a) * self.scale

    def displacement(self, a: PointProbes, dofs: np.ndarray, load: FloatArray) -> FloatArray:
        """Displacement (Pa, d) at points under a load (the base's, scaled)."""
        return self.base.displacement(a, dofs, load) * self.scale

    def load_displacement(self, a: PointProbes, load: PointLoad) -> FloatArray:
        """Displacement (Pa, d) at points under point forces (the base's, scaled)."""
        return self.base.load_displacement(a, load) * self.scale

    def block(self, rows: np.ndarray, cols: np.ndarray) -> FloatArray:
        """Dense ``K^-1[rows, cols]`` (the base's, scaled)."""
        return self.base.block(rows, cols) * self.scale
