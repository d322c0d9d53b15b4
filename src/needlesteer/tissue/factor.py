"""The sparse direct factorisation of the free stiffness block K_ff, behind one seam.

K_ff is symmetric positive definite. Two factorisations of it, chosen by
:attr:`MeshSettings.sparse_solver <needlesteer.tissue.params.MeshSettings>`:

- ``"cholmod"``: CHOLMOD through cholespy, a simplicial LL' in a nested-dissection order.
  It installs everywhere. Its factorisation uses no dense kernels, so in 3D, where the
  factor's fronts are large, it is slow: 205 s for 147k free dofs.
- ``"pardiso"``: MKL PARDISO through pypardiso, a supernodal Cholesky (matrix type 2, real
  symmetric positive definite, given its upper triangle) on MKL's BLAS and threads. For the
  same 147k dofs it factorises in 7.4 s on its own, 15 s as the 3D benchmark times it
  (taking K_ff out of K included). Batched columns cost 62 ms each against cholespy's
  76 ms. PARDISO is installed with needlesteer where MKL has wheels (Linux and Windows on
  x86-64).
- ``"auto"`` (the default): PARDISO in 3D when it is installed, CHOLMOD otherwise. The 2D
  model factorises in well under a second with either, and it keeps CHOLMOD so that its
  results are those of its golden files on every install.

The two give the same columns to about 1e-13 relative (a test checks 1e-10). Each is
deterministic on a given machine and number of threads: the same matrix gives the same
factor and the same columns, bit for bit (a test factorises twice). PARDISO's parallel
factorisation is not promised to give the same bits on another number of threads (MKL's
conditional reproducibility is not turned on). A model's cache key names the
factorisation, so a cache entry holds one solver's columns.

Cost: the factorisation is paid once per model, at its first solve. A solve of k
right-hand sides is two triangular solves with the factor; PARDISO's batched solve runs on
BLAS-3 kernels. Numbers: ``benchmarks/RESULTS.md``, "Sparse solvers for the 3D stiffness".
"""

from __future__ import annotations

import functools
import weakref
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from cholespy import CholeskySolverD, MatrixType

from needlesteer.se3 import FloatArray

__all__ = ["PARDISO_MISSING", "Factor", "factorise", "pardiso_installed", "resolve_solver"]

PARDISO_MISSING = (
    "needs pypardiso (MKL PARDISO), which is not installed here: `pip install pypardiso` "
    "(Linux or Windows on x86-64), or choose 'cholmod' or 'auto'"
)


class Factor(Protocol):
    """A factorised K_ff: ``solve(b)`` is K_ff^-1 b for b of shape (n,) or (n, k)."""

    name: str

    def solve(self, b: FloatArray) -> FloatArray: ...


@functools.cache
def pardiso_installed() -> bool:
    """True where pypardiso imports and loads MKL (its import builds a solver); found out
    once a process. A pypardiso without a loadable MKL counts as not installed."""
    try:
        import pypardiso  # noqa: F401
    except Exception:  # ImportError, or OSError from loading mkl_rt
        return False
    return True


def resolve_solver(solver: str, dim: int) -> str:
    """The factorisation a model of dimension ``dim`` uses for the setting ``solver``:
    ``"cholmod"`` or ``"pardiso"``. Raises ValueError for ``"pardiso"`` where it is not
    installed, and for an unknown name."""
    if solver == "auto":
        return "pardiso" if dim == 3 and pardiso_installed() else "cholmod"
    if solver == "pardiso" and not pardiso_installed():
        raise ValueError(f"mesh.sparse_solver = 'pardiso' {PARDISO_MISSING}")
    if solver not in ("cholmod", "pardiso"):
        raise ValueError(f"mesh.sparse_solver = {solver!r}: must be one of auto, cholmod, pardiso")
    return solver


def factorise(K_ff: sp.spmatrix, solver: str) -> Factor:
    """Factorise the symmetric positive definite ``K_ff`` with ``solver`` (a name that
    :func:`resolve_solver` gives)."""
    if solver == "pardiso":
        return _Pardiso(K_ff)
    return _Cholmod(K_ff)


class _Cholmod:
    name = "cholmod"

    def __init__(self, K_ff: sp.spmatrix):
        coo = sp.coo_matrix(K_ff)
        self._chol = CholeskySolverD(
            coo.shape[0],
            coo.row.astype(np.int32),
            coo.col.astype(np.int32),
            coo.data.astype(np.float64),
            MatrixType.COO,
        )

    def solve(self, b: FloatArray) -> FloatArray:
        rhs = np.ascontiguousarray(b, dtype=np.float64)
        x = np.zeros_like(rhs)
        self._chol.solve(rhs, x)
        return x


class _Pardiso:
    name = "pardiso"

    def __init__(self, K_ff: sp.spmatrix):
        import pypardiso

        self._upper = sp.triu(K_ff, format="csr").astype(np.float64)
        self._upper.sort_indices()
        self._solver = pypardiso.PyPardisoSolver(mtype=2)  # real symmetric positive definite
        self._solver.factorize(self._upper)
        # MKL holds the factor outside Python's heap: release it with this object
        weakref.finalize(self, self._solver.free_memory, True)

    def solve(self, b: FloatArray) -> FloatArray:
        rhs = np.asfortranarray(b, dtype=np.float64)
        return np.asarray(self._solver.solve(self._upper, rhs), dtype=np.float64)
