"""Sparse solvers for the 3D tissue model's stiffness: factorisation and compliance columns.

The stiffness of P2 tetrahedra of the paper's phantom on a gmsh corridor mesh (the
corridor size given), its free block factored by each candidate and 64 compliance columns
(unit right-hand sides) solved in one batch:

- cholespy (CHOLMOD): the project's solver;
- MKL PARDISO through pypardiso, if installed (not a dependency: MKL is 700 MB);
- pyamg's smoothed aggregation as a preconditioner of conjugate gradients, if installed
  (2 columns, to 1e-10 relative residual);
- scipy's SuperLU, the baseline, in a child process given ``--superlu-timeout`` seconds.

Each column is checked against cholespy's. Appends a table to ``benchmarks/RESULTS.md``.

Run: ``python benchmarks/solvers3d.py [--corridor-mm 1.5] [--superlu-timeout 600]``
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np
import scipy.sparse as sp
from results_file import machine_line, update_section


def stiffness(corridor_mm: float) -> sp.csr_matrix:
    """The free block of the phantom's 3D stiffness (sides and far end held)."""
    from needlesteer.tissue.fe import ElasticModel
    from needlesteer.tissue.material import lame_parameters_mpa
    from needlesteer.tissue.mesh3d import corridor_mesh_3d

    lam, mu = lame_parameters_mpa(30.0, 0.45)
    line = np.array([[53.0, 0.0, 5.0], [53.0, 150.0, 5.0]])
    mesh = corridor_mesh_3d((80.0, 150.0, 20.0), line, 10.0, corridor_mm, 3.0)
    model = ElasticModel(mesh, lam, mu, ("x_min", "x_max", "y_max"), 2)
    return sp.csr_matrix(model.K[model.free][:, model.free])


def unit_columns(n: int, k: int) -> np.ndarray:
    B = np.zeros((n, k), order="F")
    B[np.random.default_rng(0).choice(n, k, replace=False), np.arange(k)] = 1.0
    return B


def superlu_child(corridor_mm: float) -> None:
    from scipy.sparse.linalg import splu

    K = stiffness(corridor_mm).tocsc()
    t = time.perf_counter()
    lu = splu(K, permc_spec="MMD_AT_PLUS_A")
    factor = time.perf_counter() - t
    B = unit_columns(K.shape[0], 64)
    t = time.perf_counter()
    lu.solve(B)
    print(json.dumps({"factor_s": factor, "column_ms": 1e3 * (time.perf_counter() - t) / 64}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--corridor-mm", type=float, default=1.5)
    parser.add_argument("--superlu-timeout", type=float, default=600.0)
    parser.add_argument("--superlu-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.superlu_child:
        superlu_child(args.corridor_mm)
        return
    from cholespy import CholeskySolverD, MatrixType

    K = stiffness(args.corridor_mm)
    n = K.shape[0]
    B = unit_columns(n, 64)
    rows = []
    coo = K.tocoo()
    t = time.perf_counter()
    chol = CholeskySolverD(
        n, coo.row.astype(np.int32), coo.col.astype(np.int32), coo.data, MatrixType.COO
    )
    factor = time.perf_counter() - t
    X = np.zeros_like(B, order="C")
    Bc = np.ascontiguousarray(B)
    t = time.perf_counter()
    chol.solve(Bc, X)
    rows.append(("cholespy (CHOLMOD)", factor, 1e3 * (time.perf_counter() - t) / 64, 0.0))
    del chol
    try:
        import pypardiso

        solver = pypardiso.PyPardisoSolver(mtype=2)
        upper = sp.triu(K, format="csr")
        t = time.perf_counter()
        solver.factorize(upper)
        factor = time.perf_counter() - t
        t = time.perf_counter()
        Xp = solver.solve(upper, B)
        column = 1e3 * (time.perf_counter() - t) / 64
        rows.append(("MKL PARDISO (pypardiso)", factor, column, float(np.abs(Xp - X).max())))
        solver.free_memory(everything=True)
    except ImportError:
        rows.append(("MKL PARDISO (pypardiso)", float("nan"), float("nan"), float("nan")))
    try:
        import pyamg
        from scipy.sparse.linalg import cg

        t = time.perf_counter()
        ml = pyamg.smoothed_aggregation_solver(K, symmetry="symmetric")
        factor = time.perf_counter() - t
        M = ml.aspreconditioner(cycle="V")
        err = 0.0
        t = time.perf_counter()
        for j in range(2):
            x, _ = cg(K, B[:, j], M=M, rtol=1e-10, maxiter=5000)
            err = max(err, float(np.abs(x - X[:, j]).max()))
        rows.append(("pyamg SA + CG", factor, 1e3 * (time.perf_counter() - t) / 2, err))
    except ImportError:
        rows.append(("pyamg SA + CG", float("nan"), float("nan"), float("nan")))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    cmd = [sys.executable, __file__, "--superlu-child", "--corridor-mm", str(args.corridor_mm)]
    try:
        out = subprocess.run(
            cmd, capture_output=True, text=True, timeout=args.superlu_timeout, check=True
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(("scipy SuperLU", r["factor_s"], r["column_ms"], float("nan")))
    except subprocess.TimeoutExpired:
        rows.append(("scipy SuperLU", float("inf"), float("nan"), float("nan")))

    def cell(v: float, fmt: str, unit: str = "") -> str:
        if v != v:
            return "-"
        if v == float("inf"):
            return f"over {args.superlu_timeout:.0f} s"
        return f"{format(v, fmt)}{unit}"

    lines = [
        "## Sparse solvers for the 3D stiffness",
        "",
        f"Command: `python benchmarks/solvers3d.py --corridor-mm {args.corridor_mm:g} "
        f"--superlu-timeout {args.superlu_timeout:g}`  ",
        machine_line(),
        "",
        f"P2 tetrahedra of the phantom, gmsh corridor {args.corridor_mm:g} mm: {n} free dofs. "
        "Column: one of 64 unit right-hand sides solved in one batch (2 for the iteration); "
        f"error: largest difference from cholespy's columns. Peak RSS {peak:.0f} MB "
        "(cholespy, PARDISO and pyamg in one process).",
        "",
        "| solver | factorisation (setup) | column | error |",
        "|---|---|---|---|",
    ]
    for name, factor, column, err in rows:
        lines.append(
            f"| {name} | {cell(factor, '.1f', ' s')} | {cell(column, '.1f', ' ms')} | "
            f"{cell(err, '.1e')} |"
        )
    update_section("solvers-3d", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
