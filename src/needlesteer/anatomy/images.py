"""Label-map images (NRRD through pynrrd, NIfTI through nibabel), placed in the world by their
own headers, and the structures made of their labels.

Each file says its frame: a NRRD file its ``space`` (``right-anterior-superior`` or
``left-posterior-superior``, and the short names), ``space directions`` and ``space origin``;
a NIfTI file's affine is RAS by the format's definition. The index-to-world transform is
turned into the scenario's frame (RAS and LPS differ by the signs of x and y). A scenario may
also state an image's frame (``frame = "LPS"``): a header that says otherwise is an error, and
a NRRD file without a ``space`` needs it. A label that is not in the image, an image that is
not 3D, a sheared grid or a file that cannot be read is an :class:`AnatomyError` naming the
field, the value and what is allowed.

:class:`LabelStructure` is one label as an obstacle, with its distance field
(:class:`~needlesteer.anatomy.field.DistanceField`); :func:`label_centroid` gives a target
region's centre.

Cost: one read of the file; a structure, the two distance transforms of its field.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.anatomy.field import DistanceField, shear_of
from needlesteer.errors import NeedlesteerInputError
from needlesteer.se3 import FloatArray

__all__ = [
    "AnatomyError",
    "LabelImage",
    "LabelStructure",
    "frame_flip",
    "label_centroid",
    "read_label_image",
]

_SPACES = {
    "right-anterior-superior": "RAS",
    "ras": "RAS",
    "left-posterior-superior": "LPS",
    "lps": "LPS",
}
_MAX_SHEAR = 1e-6


class AnatomyError(NeedlesteerInputError):
    """An image, surface or structure that cannot be used; ``problems``: one line each."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("\n".join(problems))


def frame_flip(source: str, target: str) -> FloatArray:
    """The (4, 4) transform from frame ``source`` to ``target`` (RAS or LPS).

    >>> frame_flip("LPS", "RAS").diagonal().tolist()
    [-1.0, -1.0, 1.0, 1.0]
    """
    return np.diag([1.0, 1.0, 1.0, 1.0] if source == target else [-1.0, -1.0, 1.0, 1.0])


@dataclass(frozen=True, eq=False)
class LabelImage:
    """A label map: integer labels (I, J, K) and their index-to-world transform (4, 4) in
    the scenario's frame, mm; ``path`` for messages."""

    labels: np.ndarray
    ijk_to_world: FloatArray
    path: str

    def mask(self, label: int, field: str) -> np.ndarray:
        """Where the image holds ``label``; an error naming ``field`` when it holds none."""
        mask = self.labels == label
        if not mask.any():
            present = np.unique(self.labels)
            shown = ", ".join(str(int(v)) for v in present[:20])
            raise AnatomyError([f"{field}: label {label} is not in {self.path}; it holds {shown}"])
        return mask

    def world(self, ijk: ArrayLike) -> FloatArray:
        """World points (..., 3) of voxel indices (..., 3)."""
        a = self.ijk_to_world
        return np.asarray(np.asarray(ijk, dtype=np.float64) @ a[:3, :3].T + a[:3, 3])


def _read_nrrd(path: Path, field: str, declared: str | None) -> tuple[np.ndarray, FloatArray, str]:
    import nrrd

    data, header = nrrd.read(str(path))
    space = header.get("space")
    said = _SPACES.get(str(space).lower()) if space is not None else None
    if space is not None and said is None:
        allowed = ", ".join(sorted(_SPACES))
        raise AnatomyError([f"{field}: {path} has space {space!r}; allowed: {allowed}"])
    if said is None and declared is None:
        raise AnatomyError(
            [f'{field}: {path} does not say its frame (no \'space\'); give frame = "RAS" or "LPS"']
        )
    if said is not None and declared is not None and said != declared:
        raise AnatomyError(
            [f"{field}: frame = {declared!r} but {path} says its space is {said} ({space})"]
        )
    directions = header.get("space directions")
    if data.ndim != 3 or directions is None or np.asarray(directions).shape != (3, 3):
        raise AnatomyError(
            [f"{field}: {path} is not a 3D image with space directions (shape {data.shape})"]
        )
    affine = np.eye(4)
    affine[:3, :3] = np.asarray(directions, dtype=np.float64).T  # a row per axis in NRRD
    affine[:3, 3] = np.asarray(header.get("space origin", np.zeros(3)), dtype=np.float64)
    return data, affine, str(said or declared)


def _read_nifti(path: Path, field: str, declared: str | None) -> tuple[np.ndarray, FloatArray, str]:
    import nibabel

    image: Any = nibabel.load(str(path))
    if declared is not None and declared != "RAS":
        raise AnatomyError(
            [f"{field}: frame = {declared!r} but {path} is NIfTI, whose world is RAS"]
        )
    data = np.asarray(image.dataobj)
    if data.ndim != 3:
        raise AnatomyError([f"{field}: {path} is not a 3D image (shape {data.shape})"])
    return data, np.asarray(image.affine, dtype=np.float64), "RAS"


def read_label_image(
    path: str | Path, frame: str, field: str, declared: str | None = None
) -> LabelImage:
    """The label map at ``path`` (``.nrrd``, ``.nhdr``, ``.nii``, ``.nii.gz``), its transform in
    ``frame``; ``field`` names the scenario field in messages, ``declared`` the frame the
    scenario says the image is in (checked against its header)."""
    p = Path(path)
    name = p.name.lower()
    try:
        if name.endswith((".nrrd", ".nhdr")):
            data, affine, own = _read_nrrd(p, field, declared)
        elif name.endswith((".nii", ".nii.gz")):
            data, affine, own = _read_nifti(p, field, declared)
        else:
            raise AnatomyError(
                [f"{field}: {p} is not a label map; allowed: .nrrd, .nhdr, .nii, .nii.gz"]
            )
    except AnatomyError:
        raise
    except Exception as exc:  # a reader's own error: the file is unreadable
        raise AnatomyError([f"{field}: cannot read {p}: {exc}"]) from None
    if not np.issubdtype(data.dtype, np.integer):
        rounded = np.rint(data)
        if not np.array_equal(rounded, data):
            raise AnatomyError([f"{field}: {p} holds non-integer values; a label map holds labels"])
        data = rounded.astype(np.int64)
    if shear_of(affine) > _MAX_SHEAR:
        raise AnatomyError([f"{field}: {p} has axes that are not orthogonal (a sheared grid)"])
    return LabelImage(np.asarray(data), frame_flip(own, frame) @ affine, str(p))


def label_centroid(image: LabelImage, label: int, field: str) -> FloatArray:
    """The centre (3,) of a label's voxels, world, mm."""
    ijk = np.argwhere(image.mask(label, field)).mean(axis=0)
    return image.world(ijk)


@dataclass(frozen=True, eq=False)
class LabelStructure:
    """One label of an image as a structure to avoid, with its distance field.

    ``margin_mm``: its safety distance d0 (the cost's when None); ``source``: the file and
    label, for messages and the plan file.
    """

    name: str
    field: DistanceField
    source: str
    margin_mm: float | None = None

    kind = "label"

    @property
    def bound_mm(self) -> float:
        """The field's interpolation bound, mm (see :mod:`needlesteer.anatomy.field`)."""
        return self.field.bound_mm

    @property
    def resolution_mm(self) -> float:
        """The spacing at which a chord is sampled: half the smallest voxel spacing."""
        return 0.5 * float(self.field.spacing_mm.min())

    def point_distances(self, x: ArrayLike) -> FloatArray:
        """The field at points (..., 3), mm; negative inside."""
        return self.field.at(x)
