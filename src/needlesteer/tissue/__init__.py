"""The tissue: mesh, material, the factored FE model and its real-time condensation."""

from needlesteer.tissue.fe import (
    EDGES,
    Compliance,
    ConstraintSet,
    ElasticModel,
    solve_condensed,
    solve_direct,
)
from needlesteer.tissue.material import lame_parameters_mpa
from needlesteer.tissue.mesh import MeshError, block_mesh, graded_coordinates, read_mesh

__all__ = [
    "EDGES",
    "Compliance",
    "ConstraintSet",
    "ElasticModel",
    "MeshError",
    "block_mesh",
    "graded_coordinates",
    "lame_parameters_mpa",
    "read_mesh",
    "solve_condensed",
    "solve_direct",
]
