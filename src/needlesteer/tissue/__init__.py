"""The tissue: mesh, material, the factored FE model, its real-time condensation and the
insertion protocol.

The names below are imported lazily (on first use), so that a light submodule such as
:mod:`needlesteer.tissue.schedule` or :mod:`needlesteer.tissue.travel` does not pull in
scikit-fem.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from needlesteer.tissue.compliance import Compliance
    from needlesteer.tissue.fe import (
        EDGES,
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

_HOME = {
    "EDGES": "fe",
    "Compliance": "compliance",
    "ConstraintSet": "fe",
    "ElasticModel": "fe",
    "solve_condensed": "fe",
    "solve_direct": "fe",
    "lame_parameters_mpa": "material",
    "MeshError": "mesh",
    "block_mesh": "mesh",
    "graded_coordinates": "mesh",
    "read_mesh": "mesh",
}


def __getattr__(name: str) -> Any:
    """The public names, from their modules on first use."""
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
