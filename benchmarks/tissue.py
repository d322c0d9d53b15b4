"""Benchmark the tissue model on meshes of about 5k, 20k, 100k and 400k nodes.

For each mesh, in a fresh process (so that peak memory is its own): build time (mesh,
assembly, Cholesky factorisation), prefetch of the compliance columns the paper's
3-rotation path touches, the median and worst real-time step over the whole insertion
(12 Hz at 5 mm/s, pauses and hold included; on one BLAS thread), peak resident memory,
and a few steps of the same insertion solved instead as a full sparse KKT re-solve (the
reference), with the ratio. Appends a table to ``benchmarks/RESULTS.md``.

Run: ``python benchmarks/tissue.py [--sizes 5000,20000,100000,400000] [--reference-steps 3]``
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
from results_file import load_note, machine_line, update_section
from threadpoolctl import threadpool_limits

HERE = Path(__file__).resolve().parent
FAR_MM = 10.0  # the 3D meshes' element size away from the corridor, unless a size says


def mesh_for(target: float, dimension: int, far_mm: float = FAR_MM) -> tuple[object, float]:
    """The scenario's mesh settings: 2D, a uniform P2 grid of about ``target`` nodes; 3D,
    gmsh's corridor mesh with corridor elements of ``target`` mm (``far_mm`` far away)."""
    from needlesteer.scenario import MeshSettings

    if dimension == 3:
        settings = MeshSettings(
            element_size_mm=far_mm,
            corridor_half_width_mm=3.0,
            corridor_element_size_mm=target,
            dimension=3,
        )
        return settings, target
    # P2 on a uniform grid: about 4 nodes per vertex, 80 x 150 / h^2 vertices
    h = float(np.sqrt(4 * 80 * 150 / target))
    return MeshSettings(element_size_mm=h, corridor_half_width_mm=0.0), h


def one(
    target_nodes: float, reference_steps: int, dimension: int = 2, far_mm: float = FAR_MM
) -> dict[str, float]:
    from needlesteer.scenario import MeshSettings, load_scenario

    try:
        from needlesteer.tissue.clock import camera_samples
    except ImportError:  # a revision before the insertion clock (tissue.py --against)
        from needlesteer.simulate import timeline_samples as camera_samples
    from needlesteer.tissue.model import TissueModel, initial_state, step, tip_arc_for_base
    from needlesteer.tissue.path import NeedlePath

    s = load_scenario("paper-phantom")
    settings, h = mesh_for(target_nodes, dimension, far_mm) if dimension == 3 else (None, 0.0)
    if settings is None:  # (a revision before the 3D model has no mesh_for's fields)
        h = float(np.sqrt(4 * 80 * 150 / target_nodes))
        settings = MeshSettings(element_size_mm=h, corridor_half_width_mm=0.0)
    s = replace(s, mesh=settings)
    if dimension == 3 and "loads" in {f.name for f in fields(s.interaction)}:
        # in 3D the needle's loads are spread over its size (a 3D scenario's default)
        s = replace(s, interaction=replace(s.interaction, loads="distributed"))
    t0 = time.perf_counter()
    with timed_factorisation() as factor:
        model = TissueModel.from_scenario(s)
    build = time.perf_counter() - t0
    rot = np.diff(np.radians([0.20, 178.86, -0.24]), prepend=0.0)
    base_len = np.array([34.0, 33.0, 33.0])
    t, base, _ = camera_samples(base_len, 5.0, 10.0, 12.0, pause_sample_s=0.5)
    t = np.concatenate([t, t[-1] + np.arange(0.5, 10.01, 0.5)])
    base = np.concatenate([base, np.full(20, base[-1])])
    ends = np.array([tip_arc_for_base(model, float(b)) for b in np.cumsum(base_len)])
    plan = (s.entry.pose(), rot, np.diff(ends, prepend=0.0), s.needle.curvature_per_mm)
    # the model's own view of the needle (3D: the curve itself); older revisions had none
    make_path = getattr(model, "needle_path", NeedlePath.from_plan)
    path = make_path(*plan)
    t0 = time.perf_counter()
    model.prefetch(path)
    prefetch = time.perf_counter() - t0
    state = initial_state(model)
    times = []
    mid_state = None
    t_prev = float(t[0])
    # the real-time steps on one BLAS thread, as a real-time loop runs them (the closed loop
    # does): their dense algebra is small, and a second BLAS thread waiting for a busy core
    # turned single steps into 250 ms stalls on this 2-core machine
    with threadpool_limits(1, "blas"):
        for i, (ti, bi) in enumerate(zip(t, base, strict=True)):
            t1 = time.perf_counter()
            state = step(model, path, state, float(bi), float(ti) - t_prev)
            times.append(time.perf_counter() - t1)
            t_prev = float(ti)
            if mid_state is None and state.base_mm >= 60.0:
                mid_state, mid_i = state, i
        # the same insertion again, three times: the compliance of every element it touches
        # is cached now (the regime of a planner predicting again and again in one region);
        # the median of the three passes' medians
        warm_medians, warm_worst = [], 0.0
        for _ in range(3):
            warm = []
            state_w = initial_state(model)
            t_prev = float(t[0])
            for ti, bi in zip(t, base, strict=True):
                t1 = time.perf_counter()
                state_w = step(model, path, state_w, float(bi), float(ti) - t_prev)
                warm.append(time.perf_counter() - t1)
                t_prev = float(ti)
            warm_medians.append(statistics.median(warm))
            warm_worst = max(warm_worst, max(warm))
    # the same steps as full sparse re-solves, from mid-insertion
    ref = []
    state = mid_state
    for j in range(reference_steps):
        i = mid_i + 1 + j
        t1 = time.perf_counter()
        state = step(model, path, state, float(base[i]), float(t[i] - t[i - 1]), solver="reference")
        ref.append(time.perf_counter() - t1)
    fast_same = times[mid_i + 1 : mid_i + 1 + max(1, reference_steps)]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    reload = reload_seconds(model, s) if dimension == 3 else float("nan")
    return {
        "nodes": int(model.elastic.n_dofs // getattr(model, "dim", 2)),
        "dofs": int(model.elastic.n_dofs),
        "element_mm": h,
        "far_mm": far_mm,
        "build_s": build,
        "factorisation_s": factor.get("seconds", float("nan")),
        # the factorisation's library (tissue/factor.py; cholespy's CHOLMOD before it)
        "sparse_solver": getattr(model.elastic, "sparse_solver", "cholmod"),
        "prefetch_s": prefetch,
        "compliance_columns": int(model.compliance.n_solves),
        "steps": len(times),
        "step_median_ms": 1e3 * statistics.median(times),
        "step_worst_ms": 1e3 * max(times),
        "warm_step_median_ms": 1e3 * statistics.median(warm_medians),
        "warm_step_worst_ms": 1e3 * warm_worst,
        "reference_step_median_ms": 1e3 * statistics.median(ref) if ref else float("nan"),
        "same_steps_fast_median_ms": 1e3 * statistics.median(fast_same),
        "peak_rss_mb": peak_mb,
        "reload_s": reload,
    }


SOLVER_NAMES = {"cholmod": "CHOLMOD", "pardiso": "PARDISO"}


@contextlib.contextmanager
def timed_factorisation() -> Iterator[dict[str, float]]:
    """The seconds of the stiffness's sparse Cholesky factorisation while in the block
    (``["seconds"]``; absent if none happened or the revision factors elsewhere): any full
    re-solve of a step factors at least this much, so it bounds the reference below."""
    from needlesteer.tissue import fe

    out: dict[str, float] = {}
    # "_factor" since the factorisation seam (tissue/factor.py), "_chol" before it
    cls = getattr(fe, "ElasticModel", None)
    found = [
        (name, getattr(cls, name))
        for name in ("_factor", "_chol")
        if isinstance(getattr(cls, name, None), functools.cached_property)
    ]
    if not found:
        yield out
        return
    name, prop = found[0]
    plain = prop.func

    def timed(self: object) -> object:
        t0 = time.perf_counter()
        chol = plain(self)
        out["seconds"] = time.perf_counter() - t0
        return chol

    patched = functools.cached_property(timed)
    patched.__set_name__(fe.ElasticModel, name)
    setattr(fe.ElasticModel, name, patched)
    try:
        yield out
    finally:
        setattr(fe.ElasticModel, name, prop)


def reload_seconds(model: object, s: object) -> float:
    """The model saved to a persisted cache, then rebuilt from the scenario reading it: the
    seconds to a model that steps the same insertion without factorising."""
    import tempfile

    from needlesteer.tissue.cache import ComplianceCache
    from needlesteer.tissue.model import TissueModel

    with tempfile.TemporaryDirectory() as folder:
        model.save(Path(folder))  # type: ignore[attr-defined]
        t0 = time.perf_counter()
        again = TissueModel.from_scenario(s, cache=ComplianceCache(Path(folder)))  # type: ignore[arg-type]
        seconds = time.perf_counter() - t0
    # what the reload holds (a restored block is revealed batch by batch as the steps ask
    # for it, so its size is 0 until they do; what it holds is all of it)
    held, saved = again.compliance.held()[0], model.compliance.held()[0]  # type: ignore[attr-defined]
    if len(held) != len(saved):
        return float("nan")  # the cache did not keep it (tissue.cache.MAX_CACHED_DOFS)
    return seconds


def against(rev: str, nodes: int, repeats: int) -> None:
    """The real-time step on one mesh, this tree against ``rev`` in turns; a RESULTS.md
    section."""
    from against import old_against_new, table

    keys = ["step_median_ms", "warm_step_median_ms"]
    args = ["--one", str(nodes), "--reference-steps", "0"]
    rows = old_against_new(__file__, args, rev, repeats, keys)
    text = "\n".join(
        [
            "## The tissue step, this code against an earlier revision",
            "",
            f"Command: `python benchmarks/tissue.py --against {rev} --sizes {nodes} "
            f"--repeats {repeats}`  ",
            machine_line(),
            "",
            f"Old: `git archive {rev}`; new: this tree. Each run is a fresh process inserting "
            f"the paper's 3-rotation plan into a mesh of about {nodes} nodes (the step median "
            "the first time through, and cached), one BLAS thread; the versions take turns, "
            f"{repeats} processes each; medians of the processes' medians, and the median of "
            "the ratios of the pairs run back to back.",
            "",
            *table(rows, "ms"),
        ]
    )
    update_section("tissue-against", text)
    print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="5000,20000,100000,400000")
    parser.add_argument("--reference-steps", type=int, default=3)
    parser.add_argument(
        "--reference-max-nodes",
        type=int,
        default=150_000,
        help="skip the (slow, memory-hungry) full re-solve above this size",
    )
    parser.add_argument(
        "--dimension",
        type=int,
        default=2,
        choices=(2, 3),
        help="3: the 3D model on gmsh corridor meshes; --sizes are then corridor element "
        "sizes in mm, each optionally /far-field size (default 2.5,1.5; far 10 mm)",
    )
    parser.add_argument("--one", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--far-mm", type=float, default=FAR_MM, help=argparse.SUPPRESS)
    parser.add_argument("--against", metavar="REV", help="time the step against REV")
    parser.add_argument("--repeats", type=int, default=5, help="processes per version")
    args = parser.parse_args()
    if args.against:
        against(args.against, int(args.sizes.split(",")[0]), args.repeats)
        return
    if args.one:
        print(json.dumps(one(args.one, args.reference_steps, args.dimension, args.far_mm)))
        return
    if args.dimension == 3:
        three_d(args)
        return
    rows = []
    for n in [int(v) for v in args.sizes.split(",")]:
        out = subprocess.run(
            [
                sys.executable,
                __file__,
                "--one",
                str(n),
                "--reference-steps",
                str(args.reference_steps if n <= args.reference_max_nodes else 0),
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        if out.returncode != 0:
            print(f"size {n}: failed\n{out.stderr[-2000:]}", file=sys.stderr)
            continue
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(row, flush=True)
    lines = [
        "## Tissue model (the paper's 3-rotation insertion)",
        "",
        f"Command: `python benchmarks/tissue.py --sizes {args.sizes} --reference-steps "
        f"{args.reference_steps} --reference-max-nodes {args.reference_max_nodes}`  ",
        machine_line(),
        "",
        "P2 triangles on a uniform grid. Step: one real-time step (condensed, friction QP "
        "included) over the whole insertion (12 Hz motion, pauses, hold), the first time "
        "through (points captured off the prefetched elements still add compliance columns), "
        "and cached: the same insertion again, every column it needs computed (the median of "
        "three passes' medians); both on one "
        "BLAS thread (threadpoolctl), as a real-time loop runs them. Reference: the same "
        "steps from mid-insertion as full sparse KKT re-solves (scipy SuperLU), ratio against "
        "the real-time steps at the same states.",
        "",
        "| nodes | dofs | build | prefetch (columns) | step median / worst | step median, "
        "cached | reference step | ratio | peak RSS |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = r["reference_step_median_ms"] / r["same_steps_fast_median_ms"]
        ref = f"{r['reference_step_median_ms']:.0f} ms" if ratio == ratio else "not run"
        lines.append(
            f"| {r['nodes']} | {r['dofs']} | {r['build_s']:.2f} s | {r['prefetch_s']:.1f} s "
            f"({r['compliance_columns']}) | {r['step_median_ms']:.2f} / {r['step_worst_ms']:.1f}"
            f" ms | {r['warm_step_median_ms']:.2f} ms | {ref} | "
            f"{f'{ratio:.0f}x' if ratio == ratio else '-'} | "
            f"{r['peak_rss_mb']:.0f} MB |"
        )
    update_section("tissue", "\n".join(lines))
    print("\n".join(lines))


def three_d(args: argparse.Namespace) -> None:
    """The 3D rows: one fresh process per corridor size; a RESULTS.md section."""
    sizes = "2.5,1.5" if args.sizes == "5000,20000,100000,400000" else args.sizes
    rows = []
    load_at_start = os.getloadavg()[0]
    for size in sizes.split(","):
        h, far = (float(v) for v in (size.split("/") if "/" in size else (size, FAR_MM)))
        cmd = [sys.executable, __file__, "--one", str(h), "--dimension", "3", "--far-mm", str(far)]
        # the full KKT re-solve (SuperLU) of a finer mesh does not finish in minutes
        reference = args.reference_steps if h >= 2.0 else 0
        out = subprocess.run(
            [*cmd, "--reference-steps", str(reference)],
            capture_output=True,
            text=True,
            check=False,
        )
        if out.returncode != 0:
            print(f"corridor {h} mm: failed\n{out.stderr[-2000:]}", file=sys.stderr)
            continue
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    lines = [
        "## Tissue model in 3D (the paper's 3-rotation insertion)",
        "",
        f"Command: `python benchmarks/tissue.py --dimension 3 --sizes {sizes} "
        f"--reference-steps {args.reference_steps}`  ",
        machine_line(),
        "",
        "P2 tetrahedra, gmsh's corridor mesh: elements of the corridor size within 3 mm of the "
        "straight insertion line, of the far size away from it. The paper's phantom with its "
        "2D-calibrated interaction, the needle's loads distributed (the timing, not the physics: "
        "`paper-phantom-3d` is the phantom calibrated in 3D). Columns as in the 2D "
        "table: the prefetch along the path, then those the steps add. Step and reference as in "
        "the 2D table, the reference a full sparse KKT re-solve (scipy SuperLU) from "
        "mid-insertion, run for corridors of 2 mm and coarser only (finer, SuperLU's "
        "factorisation alone takes over 5 minutes: the solver table below); where it is not "
        "run, the ratio is bounded below by the build's sparse Cholesky factorisation "
        "(in brackets after the build, with the library: `mesh.sparse_solver`), which any "
        "re-solve of a step repeats. Reload: the model "
        "rebuilt from the scenario (mesh, markers) with every column read from a persisted "
        "cache, so that it steps without factorising. First pass: the steps of the insertion "
        "after the prefetch (its worst steps compute the few columns the prefetch missed); "
        "cached: three more passes of the same insertion, every column cached. "
        f"The machine's {load_note(load_at_start)}.",
        "",
        "| corridor / far | nodes | dofs | build (factorisation) | prefetch (columns) | "
        "reload from the cache | "
        "step median / worst, first pass | step median / worst, cached | reference step | "
        "ratio | peak RSS |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = r["reference_step_median_ms"] / r["same_steps_fast_median_ms"]
        factor = r.get("factorisation_s", float("nan"))
        ref = f"{r['reference_step_median_ms']:.0f} ms" if ratio == ratio else "not run"
        if ratio != ratio and factor == factor:
            ratio_text = f"at least {1e3 * factor / r['same_steps_fast_median_ms']:.0f}x"
        else:
            ratio_text = f"{ratio:.0f}x" if ratio == ratio else "-"
        reload = f"{r['reload_s']:.1f} s" if r["reload_s"] == r["reload_s"] else "not cached"
        library = SOLVER_NAMES[r.get("sparse_solver", "cholmod")]
        lines.append(
            f"| {r['element_mm']:g} / {r.get('far_mm', FAR_MM):g} mm | {r['nodes']} | {r['dofs']} "
            f"| {r['build_s']:.1f} s ({factor:.1f} s, {library}) | "
            f"{r['prefetch_s']:.1f} s ({r['compliance_columns']}) | "
            f"{reload} | "
            f"{r['step_median_ms']:.2f} / {r['step_worst_ms']:.1f} ms | "
            f"{r['warm_step_median_ms']:.2f} / {r['warm_step_worst_ms']:.1f} ms | {ref} | "
            f"{ratio_text} | {r['peak_rss_mb']:.0f} MB |"
        )
    update_section("tissue-3d", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
