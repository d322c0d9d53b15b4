"""The 3D model approaches the 2D ones: a slab on rollers is in plane strain, a thin free
slab in plane stress, the differences falling as the mesh is refined."""

from __future__ import annotations

from needlesteer.tissue.slab import slab_differences


def test_a_3d_slab_approaches_plane_strain_on_rollers_and_plane_stress_when_thin() -> None:
    coarse, fine = slab_differences((4.0, 2.0))
    for key in ("strain_difference", "stress_difference"):
        assert fine[key] < 0.8 * coarse[key]  # falling with the element size
        assert fine[key] < 0.03
    # each slab is far nearer its own 2D model than the other (they differ by half)
    assert fine["strain_against_stress"] > 10 * fine["strain_difference"]
    assert fine["stress_over_strain"] > 1.4
