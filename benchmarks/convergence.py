"""The tissue model under mesh refinement: point loads against distributed loads.

The paper's 3-rotation insertion (the recording's plan and timing) in the paper phantom,
with the needle's corridor meshed finer and finer: the entry's indentation stiffness, the
tip's arc length after 100 mm of base travel, and every marker's final position; the
table gives the differences between successive meshes. With point loads they do not
settle; with distributed loads (:mod:`needlesteer.tissue.patches`) they fall as the
mesh is refined. Appends a section to ``benchmarks/RESULTS.md``.

Run: ``python benchmarks/convergence.py --dimension 2 --sizes 2,1,0.5,0.25`` (2D: about
6 min) or ``--dimension 3 --sizes 4,3,2`` (3D: about 10 min).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from results_file import machine_line, update_section

from needlesteer.calibration.prediction import recording_scenario
from needlesteer.observations import load_observations
from needlesteer.scenario import MeshSettings, Scenario, load_scenario
from needlesteer.simulate import simulate_in_tissue
from needlesteer.tissue.model import TissueModel


def scenario(dimension: int, corridor_mm: float, loads: str) -> Scenario:
    """The paper phantom with the recording's timing, its corridor meshed at ``corridor_mm``."""
    s = recording_scenario(load_scenario("paper-phantom"), load_observations("paper-3rotation"))
    if dimension == 2:
        mesh = replace(s.mesh, corridor_element_size_mm=corridor_mm)
    else:
        mesh = MeshSettings(
            element_size_mm=10.0,
            corridor_half_width_mm=3.0,
            corridor_element_size_mm=corridor_mm,
            dimension=3,
        )
    return replace(s, mesh=mesh, interaction=replace(s.interaction, loads=loads))  # type: ignore[arg-type]


def one(dimension: int, corridor_mm: float, loads: str) -> dict[str, object]:
    obs = load_observations("paper-3rotation")
    s = scenario(dimension, corridor_mm, loads)
    t0 = time.perf_counter()
    model = TissueModel.from_scenario(s)
    run = simulate_in_tissue(s, obs.rotations_rad, obs.base_lengths_mm, model)
    at_100 = int(np.argmin(np.abs(run.base_mm - 100.0)))
    return {
        "corridor_mm": corridor_mm,
        "nodes": model.elastic.n_dofs // model.dim,
        "indent_n_per_mm": model.indent_stiffness_n_per_mm,
        "tip_arc_mm": float(run.tip_arc_mm[at_100]),
        "markers": run.markers_mm[-1, :, :dimension].copy(),
        "names": run.marker_names,
        "seconds": time.perf_counter() - t0,
    }


def table(rows: list[dict[str, object]]) -> list[str]:
    names = rows[0]["names"]
    lines = [
        "| corridor | nodes | indentation N/mm | tip arc at 100 mm | change | largest marker "
        "change (which) | " + " | ".join(f"{n} final" for n in names) + " | time |",
        "|---" * (7 + len(names)) + "|",
    ]
    for i, r in enumerate(rows):
        mk = np.asarray(r["markers"])
        if i:
            prev = rows[i - 1]
            d_tip = f"{float(r['tip_arc_mm']) - float(prev['tip_arc_mm']):+.4f}"
            moved = np.linalg.norm(mk - np.asarray(prev["markers"]), axis=1)
            d_mk = f"{moved.max():.4f} mm ({names[int(np.argmax(moved))]})"
        else:
            d_tip, d_mk = "", ""
        finals = " | ".join("(" + ", ".join(f"{v:.3f}" for v in p) + ")" for p in mk)
        lines.append(
            f"| {r['corridor_mm']:g} mm | {r['nodes']} | {float(r['indent_n_per_mm']):.4f} | "
            f"{float(r['tip_arc_mm']):.3f} | {d_tip} | {d_mk} | {finals} | "
            f"{float(r['seconds']):.0f} s |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--dimension", type=int, choices=(2, 3), default=2)
    parser.add_argument("--sizes", default="2,1,0.5,0.25")
    parser.add_argument("--loads", default="point,distributed")
    args = parser.parse_args()
    sizes = [float(v) for v in args.sizes.split(",")]
    lines = [
        f"## Convergence under refinement, {args.dimension}D",
        "",
        f"Command: `python benchmarks/convergence.py --dimension {args.dimension} "
        f"--sizes {args.sizes} --loads {args.loads}`  ",
        machine_line(),
        "",
        "The paper's 3-rotation insertion (the recording's plan and timing) in the paper "
        "phantom, its needle's corridor meshed at each size"
        + (
            " (the rest at 2 mm)."
            if args.dimension == 2
            else " (a 3 mm tube in gmsh's mesh, 10 mm away)."
        )
        + " Changes are from the previous row's mesh.",
    ]
    for loads in args.loads.split(","):
        rows = []
        for h in sizes:
            rows.append(one(args.dimension, h, loads))
            print(loads, h, f"{rows[-1]['seconds']:.0f} s", flush=True)
        lines += ["", f"Loads: `{loads}`", "", *table(rows)]
    update_section(f"convergence-{args.dimension}d", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
