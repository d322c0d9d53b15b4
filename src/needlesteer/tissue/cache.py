"""The persistent compliance cache: a tissue model's expensive, reusable work, kept on disk.

What a tissue model computes once and reuses is the block ``K^-1[S, S]`` of its compliance
over the dofs ``S`` that markers and constraints have touched (:class:`Compliance`); each
column costs a sparse Cholesky solve, and the first one the factorisation itself. A
:class:`ComplianceCache` keeps that block in one ``.npz`` file per model, so that a later
run of the same tissue starts with every column it used before and, when it needs no new
one, never assembles or factorises the stiffness at all.

History. An entry holds the block's history (the batches its dofs joined in) with it, and
a run replays it only while the run asks for the same batches (:class:`Compliance`): what
the run computes is then the same bits whichever command, of whichever scenario of this
tissue, left the entry. One history is kept per model: a run that leaves it writes its
own in its place (two commands that take turns on one tissue recompute what follows the
point where their histories part).

Keys. An entry is keyed by everything the block depends on: the model's fingerprint (mesh,
material, element order, supports; :attr:`TissueModel.fingerprint`), the package version
and the cache format. The key names the file and is stored inside it, so an entry of
another model or another version is never read as this one's.

Safety. Entries are written atomically (:mod:`needlesteer.output`), with a SHA-256 of their
arrays. An entry that cannot be used (truncated, not an ``.npz``, another key inside,
arrays of the wrong shape, with non-finite values or that do not match the checksum) is
ignored with a one-line warning and rebuilt by the run; it never
stops the run. Cost: reading is one ``np.load`` of |S|^2 floats; writing happens only when
the folder's entry does not already hold the same dofs by the same history (its history
and dofs are read to tell, not its block), and an entry is not written past
:data:`MAX_CACHED_DOFS` dofs.
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from needlesteer import __version__
from needlesteer.output import atomic_write

if TYPE_CHECKING:
    from needlesteer.tissue.compliance import Compliance

__all__ = ["CACHE_ENV", "MAX_CACHED_DOFS", "ComplianceCache", "default_cache_dir"]

log = logging.getLogger(__name__)

CACHE_FORMAT = 3  # 2: a checksum of the arrays; 3: the block's history
CACHE_ENV = "NEEDLESTEER_CACHE_DIR"  # overrides the platform's user cache folder
# an entry of n dofs is 8 n^2 bytes: 24000 is 4.6 GB; larger ones are not written. A 3D
# model of the paper's phantom holds about 7,200 dofs along the paper's path at a 2.5 mm
# corridor (0.4 GB) and 16,300 at 1.5 mm (2.1 GB), which a reload reads in seconds where
# recomputing them takes a quarter of an hour (benchmarks/RESULTS.md)
MAX_CACHED_DOFS = 24000


def default_cache_dir() -> Path:
    """``$NEEDLESTEER_CACHE_DIR``, or the platform's user cache folder for needlesteer
    (``~/.cache/needlesteer`` on Linux, through platformdirs)."""
    env = os.environ.get(CACHE_ENV, "").strip()
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("needlesteer", appauthor=False))


@dataclass
class ComplianceCache:
    """Compliance blocks kept in ``folder``, one file per model.

    ``warnings`` collects one line per entry that could not be used or written; the
    caller (the CLI) shows them.
    """

    folder: Path
    warnings: list[str] = field(default_factory=list)
    _unusable: set[Path] = field(default_factory=set)  # entries found unusable: rewritten

    @staticmethod
    def key(fingerprint: str) -> str:
        """The entry's key: the model's fingerprint, the package version, the format."""
        text = f"needlesteer-compliance:{CACHE_FORMAT}:{__version__}:{fingerprint}"
        return hashlib.sha256(text.encode()).hexdigest()

    def path(self, fingerprint: str) -> Path:
        """The file of a model's entry."""
        return self.folder / f"compliance-{self.key(fingerprint)[:32]}.npz"

    def restore(self, fingerprint: str, compliance: Compliance) -> bool:
        """Fill ``compliance`` from the model's entry; False if there is none usable, or if
        the compliance is another model's lent to this one (scaled: it holds nothing of
        its own to fill, :mod:`~needlesteer.tissue.scaled`)."""
        path = self.path(fingerprint)
        if not path.is_file():
            return False
        if not compliance.cacheable:
            self.warnings.append(
                f"tissue cache {path} not read: this model's compliance is lent by another "
                "model (scaled), whose own cache entry is the one to restore"
            )
            return False
        key = self.key(fingerprint)
        n_dofs = compliance.model.n_dofs
        try:
            # the file opened here, so that it is closed whatever np.load makes of it
            with path.open("rb") as fh, np.load(fh, allow_pickle=False) as data:
                stored = str(data["key"])
                dofs = np.asarray(data["dofs"])
                block = np.asarray(data["block"])
                history = np.asarray(data["history"])
                checksum = str(data["checksum"])
            problem = _check(stored, key, dofs, block, n_dofs) or _check_history(history, dofs)
            if not problem and checksum != _checksum(dofs, block, history):
                problem = "its numbers do not match its checksum"
        except Exception as exc:  # a cache must never stop a run: any failure is a rebuild
            problem = f"it cannot be read ({type(exc).__name__}: {exc})"
        if problem:
            self.warnings.append(f"tissue cache {path} is not usable ({problem}); rebuilding it")
            self._unusable.add(path)
            return False
        block = block.astype(np.float64, copy=False)  # read here: restore() may keep it
        if not compliance.restore(dofs.astype(np.int64), block, history, copy=False):
            self.warnings.append(
                f"tissue cache {path} was built in another order than this model's columns "
                "so far; not used"
            )
            return False
        return True

    def store(self, fingerprint: str, compliance: Compliance) -> None:
        """Write the model's entry unless the folder's entry already holds the same dofs by
        the same history (a run that only replayed it leaves it as it is; a model saved to
        another folder is written there)."""
        if not compliance.cacheable:
            return
        held, sizes = compliance.held()
        if not len(held):
            return
        if len(held) > MAX_CACHED_DOFS:
            log.info("compliance of %d dofs not cached (limit %d)", len(held), MAX_CACHED_DOFS)
            return
        path = self.path(fingerprint)
        if path not in self._unusable and self._holds(path, self.key(fingerprint), held, sizes):
            return
        dofs, block, history = compliance.export()
        key = np.array(self.key(fingerprint))
        checksum = np.array(_checksum(dofs, block, history))

        def write(tmp: Path) -> None:
            np.savez(tmp, key=key, dofs=dofs, block=block, history=history, checksum=checksum)

        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write(path, write)
        except OSError as exc:
            self.warnings.append(f"tissue cache {path} could not be written ({exc.strerror})")
            return
        self._unusable.discard(path)

    @staticmethod
    def _holds(path: Path, key: str, dofs: np.ndarray, history: np.ndarray) -> bool:
        """The entry at ``path`` is of ``key`` and holds ``dofs`` by ``history`` (read
        without its block; an entry that cannot be read holds nothing)."""
        if not path.is_file():
            return False
        try:
            with path.open("rb") as fh, np.load(fh, allow_pickle=False) as data:
                return bool(
                    str(data["key"]) == key
                    and np.array_equal(data["history"], history)
                    and np.array_equal(data["dofs"], dofs)
                )
        except Exception:  # unreadable: written afresh
            return False


def _checksum(dofs: np.ndarray, block: np.ndarray, history: np.ndarray) -> str:
    """SHA-256 of an entry's arrays, as stored: a changed bit is a rebuilt entry. The
    arrays' memory is hashed in place (``tobytes`` would copy a block of gigabytes first);
    the digest is the same."""
    h = hashlib.sha256()
    for a, dtype in ((dofs, np.int64), (block, np.float64), (history, np.int64)):
        h.update(np.ascontiguousarray(a, dtype=dtype).reshape(-1).view(np.uint8).data)
    return h.hexdigest()


def _check_history(history: np.ndarray, dofs: np.ndarray) -> str:
    """What makes an entry's history unusable, or "" if nothing does: batch sizes that
    are positive integers adding up to the dofs, each batch in increasing order (as
    :meth:`Compliance.ensure` lays it)."""
    if history.ndim != 1 or not np.issubdtype(history.dtype, np.integer):
        return "its history is not a list of integers"
    if np.any(history <= 0) or int(history.sum()) != len(dofs):
        return "its history does not add up to its dofs"
    starts = np.cumsum(history)[:-1]
    rises = np.diff(dofs) > 0
    if len(dofs) > 1 and not np.all(np.delete(rises, starts - 1)):
        return "its history's batches are not in order"
    return ""


def _check(stored: str, key: str, dofs: np.ndarray, block: np.ndarray, n_dofs: int) -> str:
    """What makes an entry unusable, or "" if nothing does."""
    if stored != key:
        return "it belongs to another model or version"
    if dofs.ndim != 1 or not np.issubdtype(dofs.dtype, np.integer):
        return "its dofs are not a list of integers"
    if len(dofs) and (dofs.min() < 0 or dofs.max() >= n_dofs or len(np.unique(dofs)) < len(dofs)):
        return "its dofs do not fit the model"
    if block.shape != (len(dofs), len(dofs)):
        return "its block has the wrong shape"
    # one NaN or infinity makes the sum non-finite (compliances are far from overflowing
    # it): a pass over the block, not a boolean array of its size
    if not (np.issubdtype(block.dtype, np.floating) and np.isfinite(block.sum())):
        return "its block has non-finite values"
    return ""
