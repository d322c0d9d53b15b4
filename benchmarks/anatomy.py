"""Planning in anatomy: scoring a fan against a large label map and a large surface, and the
built-in synthetic case's plans.

Run: ``python benchmarks/anatomy.py [--repeats 7]``.

- A 256^3 label map (0.5 mm voxels, a 128 mm cube over the paper phantom) holding a tree
  of vessels near the needle's path, as a ``label`` structure; a closed surface of 102,400
  triangles (two ellipsoids) beside the path, as a ``surface`` structure. For each: the
  build (the distance transform; the surface's exact field) once, then the scoring of the
  21 candidates of the paper phantom's first fan step (``score_plans``), with the
  structure and without it, and the structure's own share (``prefix_distances`` on the
  candidates' samples).
- ``plan_static`` and ``plan_dynamic`` (2D tissue model, the model built once and then
  warm) of the built-in ``synthetic-liver``, and ``needlesteer plan synthetic-liver`` as a
  process; with ``--three-d``, the same case with the 3D tissue model (P2 tetrahedra, a
  corridor of 3 mm elements), built, planned cold and warm.

Medians of ``--repeats`` runs, with their range; written to RESULTS.md (section
``anatomy``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import trimesh
from results_file import machine_line, update_section

from needlesteer.anatomy import LabelStructure, Surface, prefix_distances
from needlesteer.anatomy.field import DistanceField
from needlesteer.kinematics import positions_at_depths_many
from needlesteer.planning import PlanningProblem, StaticPredictor, plan_static
from needlesteer.planning.objective import score_plans
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.scenario import load_scenario
from needlesteer.tissue.model import TissueModel


def _timed(f, repeats: int) -> tuple[float, float, float]:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), min(times), max(times)


def _label_map() -> LabelStructure:
    """Vessels near the paper phantom's path on a 256^3 grid of 0.5 mm."""
    n, h = 256, 0.5
    affine = np.diag([h, h, h, 1.0])
    affine[:3, 3] = (-10.0, -10.0, -59.0)
    x = np.arange(n) * h
    gx, gy, gz = np.meshgrid(x - 10.0, x - 10.0, x - 59.0, indexing="ij", sparse=True)
    mask = np.zeros((n, n, n), dtype=bool)
    for cx, cy, r in ((45.0, 40.0, 1.5), (60.0, 75.0, 1.2), (35.0, 85.0, 2.0)):
        mask |= (gx - cx) ** 2 + (gz - 5.0) ** 2 <= r * r  # vessels along y
        mask |= (gy - cy) ** 2 + (gz - 8.0) ** 2 <= r * r  # and across
    return LabelStructure("vessels", DistanceField.from_mask(mask, affine), "benchmark")


def _surface() -> Surface:
    a = trimesh.creation.icosphere(subdivisions=6, radius=1.0)
    a.apply_transform(np.diag([8.0, 14.0, 6.0, 1.0]))
    a.apply_translation((30.0, 70.0, 5.0))
    b = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    b.apply_transform(np.diag([5.0, 7.0, 4.0, 1.0]))
    b.apply_translation((66.0, 60.0, 5.0))
    mesh = trimesh.util.concatenate([a, b])
    return Surface(
        "organ",
        np.asarray(mesh.vertices),
        np.asarray(mesh.faces),
        "benchmark",
        exact_within_mm=3.5,
        spacing_mm=0.5,
    )


def _fan_rows(structure, repeats: int, what: str) -> list[tuple[str, tuple[float, float, float]]]:
    s = load_scenario("paper-phantom")
    problem = PlanningProblem.from_scenario(s)
    fan = plan_static(s).fan
    plans = [(c.rotations_rad, c.lengths_mm) for c in fan]
    still = StaticPredictor(problem.target_mm, s.obstacle_positions_mm)
    with_it = replace(
        problem,
        obstacle_names=(*problem.obstacle_names, structure.name),
        obstacle_radii_mm=np.append(problem.obstacle_radii_mm, 0.0),
        obstacle_margins_mm=np.append(problem.margins_mm, 2.0),
        structures=(structure,),
    )
    depths = np.array(
        [
            np.append(np.arange(0.0, float(c.lengths_mm.sum()), 0.5), c.lengths_mm.sum())
            for c in fan
        ],
        dtype=object,
    )
    n = max(len(d) for d in depths)
    at = np.array([np.concatenate([d, np.repeat(d[-1:], n - len(d))]) for d in depths], float)
    rots = np.array([c.rotations_rad for c in fan])
    arcs = np.array([c.lengths_mm for c in fan])
    points = positions_at_depths_many(problem.T_world_start, rots, arcs, problem.kappa, at)
    score_plans(with_it, still, plans)  # warm
    return [
        (
            f"{len(fan)} candidates scored (score_plans), without the {what}",
            _timed(lambda: score_plans(problem, still, plans), repeats),
        ),
        (
            f"{len(fan)} candidates scored (score_plans), with the {what}",
            _timed(lambda: score_plans(with_it, still, plans), repeats),
        ),
        (
            f"the {what}'s share: prefix_distances of the "
            f"{points.shape[0]} x {points.shape[1]} samples",
            _timed(lambda: prefix_distances([structure], points), repeats),
        ),
    ]


def _case_rows(repeats: int) -> list[tuple[str, tuple[float, float, float]]]:
    s = load_scenario("synthetic-liver")
    rows = [("plan_static(synthetic-liver)", _timed(lambda: plan_static(s), repeats))]
    model = TissueModel.from_scenario(s)
    plan_dynamic(s, model=model)
    rows.append(
        (
            "plan_dynamic(synthetic-liver), 2D model built, warm",
            _timed(lambda: plan_dynamic(s, model=model), repeats),
        )
    )
    with tempfile.TemporaryDirectory() as tmp:

        def cli() -> None:
            out = Path(tmp) / f"o{time.perf_counter_ns()}"
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "needlesteer.cli",
                    "plan",
                    "synthetic-liver",
                    "--out",
                    str(out),
                ],
                check=True,
                capture_output=True,
            )

        cli()
        rows.append(
            (
                "`needlesteer plan synthetic-liver` (process: dynamic plan, warm cache, "
                "files and figures)",
                _timed(cli, max(3, repeats // 2)),
            )
        )
    return rows


def _three_d_rows() -> list[tuple[str, tuple[float, float, float]]]:
    """The synthetic case with the 3D tissue model: built, then planned cold and warm."""
    s = load_scenario("synthetic-liver")
    mesh = replace(
        s.mesh,
        dimension=3,
        mesher="gmsh",
        element_size_mm=12.0,
        corridor_half_width_mm=4.0,
        corridor_element_size_mm=3.0,
        fixed_edges=("x_min", "x_max", "y_max", "z_min", "z_max"),
    )
    s3 = replace(s, mesh=mesh, interaction=replace(s.interaction, loads="distributed"))
    t = time.perf_counter()
    model = TissueModel.from_scenario(s3)
    built = time.perf_counter() - t
    t = time.perf_counter()
    plan_dynamic(s3, model=model)
    cold = time.perf_counter() - t
    warm = _timed(lambda: plan_dynamic(s3, model=model), 5)
    n = model.mesh.p.shape[1]
    return [
        (f"synthetic-liver in 3D ({n} vertices, P2): the model built", (built,) * 3),
        ("plan_dynamic, 3D, cold (its compliance columns computed)", (cold,) * 3),
        ("plan_dynamic, 3D, warm (the same model, its columns cached)", warm),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--three-d", action="store_true", help="also the 3D tissue model")
    args = parser.parse_args()
    t = time.perf_counter()
    label = _label_map()
    label_build = time.perf_counter() - t
    t = time.perf_counter()
    surface = _surface()
    _ = surface.field
    surface_build = time.perf_counter() - t
    rows = [
        ("label map 256^3: the distance transforms (build, once)", (label_build,) * 3),
        *_fan_rows(label, args.repeats, "256^3 label map"),
        (
            f"surface of {len(surface.faces):,} triangles: its exact field (build, once)",
            (surface_build,) * 3,
        ),
        *_fan_rows(surface, args.repeats, f"{len(surface.faces):,}-triangle surface"),
        *_case_rows(args.repeats),
        *(_three_d_rows() if args.three_d else []),
    ]
    lines = [
        "## Planning in anatomy",
        "",
        f"Command: `python benchmarks/anatomy.py --repeats {args.repeats}"
        + (" --three-d" if args.three_d else "")
        + "`  ",
        machine_line(),
        "",
        "Wall time, median of the runs (min to max in brackets); builds once.",
        "",
        "| what | median | range |",
        "|---|---|---|",
        *(
            f"| {name} | {m * 1e3:.1f} ms | {lo * 1e3:.1f} to {hi * 1e3:.1f} ms |"
            for name, (m, lo, hi) in rows
        ),
    ]
    text = "\n".join(lines)
    print(text)
    update_section("anatomy", text)


if __name__ == "__main__":
    main()
