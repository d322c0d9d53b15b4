"""The 3D tissue model against the 2D one on slabs (:mod:`needlesteer.tissue.slab`).

For each element size: the 3D slab on rollers against 2D plane strain, a thin free slab
(half an element thick) against 2D plane stress; the largest in-plane difference on the
mid-plane over the largest displacement. Appends a table to ``benchmarks/RESULTS.md``.

Run: ``python benchmarks/slab.py [--sizes 4,2,1,0.5]``
"""

from __future__ import annotations

import argparse

from results_file import machine_line, update_section

from needlesteer.tissue.slab import slab_differences


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="4,2,1,0.5")
    args = parser.parse_args()
    sizes = tuple(float(v) for v in args.sizes.split(","))
    rows = slab_differences(sizes)
    lines = [
        "## The 3D model against the 2D one on slabs",
        "",
        f"Command: `python benchmarks/slab.py --sizes {args.sizes}`  ",
        machine_line(),
        "",
        "A 20 x 30 mm block held on its sides and far edge under a uniform in-plane body force, "
        "P2 everywhere, E 30 kPa, nu 0.45. Difference: the largest in-plane displacement "
        "difference on the mid-plane (63 points) over the 2D model's largest displacement. "
        "Plane stress moves the block 1.54 times as far as plane strain here.",
        "",
        "| element | slab on rollers (2h thick) vs plane strain | thin free slab (h/2 thick) vs "
        "plane stress | slab on rollers vs plane stress |",
        "|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['element_mm']:g} mm | {100 * r['strain_difference']:.2f} % | "
            f"{100 * r['stress_difference']:.2f} % | {100 * r['strain_against_stress']:.1f} % |"
        )
    update_section("slab", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
