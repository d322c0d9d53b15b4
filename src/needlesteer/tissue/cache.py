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
material, element order, supports, the factorisation; :attr:`TissueModel.fingerprint`),
the package version and the cache format. The key names the file and is stored inside it,
so an entry of another model or another version is never read as this one's.

Safety. Entries are written atomically (:mod:`needlesteer.output`), with a CRC-32 of their
arrays, and only with finite values. An entry that cannot be used (truncated, not an
``.npz``, another key inside, arrays of the wrong shape, or numbers that do not match the
checksum: a flipped bit, another writer) is ignored with a one-line warning and rebuilt by
the run; it never stops the run.

Cost. Reading an entry is one pass over its |S|^2 floats: the block is read from the file
straight into its array, in chunks, while a second thread runs the checksum over the
chunks already read (zlib's CRC-32 releases the GIL). A 2.9 GB block in the page cache
reads in about 0.9 s, most of it the kernel zeroing the new array's pages; through
``np.load``, a SHA-256 and a finite check it took 5.6 s. A 51k-node model's whole reload
is 1.8 s (``benchmarks/RESULTS.md``, "Tissue model in 3D"). Writing happens only when the
folder's entry does not already hold the same dofs by the same history (its history and
dofs are read to tell, not its block), and an entry is not written past
:data:`MAX_CACHED_DOFS` dofs.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import struct
import zipfile
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING

import numpy as np

from needlesteer import __version__
from needlesteer.output import atomic_write

if TYPE_CHECKING:
    from needlesteer.tissue.compliance import Compliance

__all__ = ["CACHE_ENV", "MAX_CACHED_DOFS", "ComplianceCache", "default_cache_dir"]

log = logging.getLogger(__name__)

# 2: a checksum of the arrays; 3: the block's history; 4: the checksum a CRC-32 (was SHA-256)
CACHE_FORMAT = 4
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
            # the file opened here, so that it is closed whatever zipfile makes of it
            with path.open("rb") as fh, zipfile.ZipFile(fh) as zf:
                stored, checksum = str(_member(zf, "key")), str(_member(zf, "checksum"))
                dofs, history = _member(zf, "dofs"), _member(zf, "history")
                problem = _check(stored, key, dofs, n_dofs) or _check_history(history, dofs)
                if not problem:
                    block, crc = _read_block(fh, zf.getinfo("block.npy"), len(dofs))
            if not problem and checksum != _checksum_text(dofs, crc, history):
                problem = "its numbers do not match its checksum"
        except _UnusableError as exc:
            problem = str(exc)
        except Exception as exc:  # a cache must never stop a run: any failure is a rebuild
            problem = f"it cannot be read ({type(exc).__name__}: {exc})"
        if problem:
            self.warnings.append(f"tissue cache {path} is not usable ({problem}); rebuilding it")
            self._unusable.add(path)
            return False
        # the block was read into an array of its own here: restore() may keep it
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
        # a pass over the block: one NaN or infinity makes the sum non-finite (compliances
        # are far from overflowing it); a reader trusts an entry whose checksum holds
        if not np.isfinite(block.sum()):
            self.warnings.append(
                f"tissue cache {path} not written: the compliance has non-finite values"
            )
            return
        key = np.array(self.key(fingerprint))
        checksum = np.array(_checksum_text(dofs, zlib.crc32(_bytes(block, np.float64)), history))
        # what wrote it, for `needlesteer cache` (:mod:`~needlesteer.tissue.cache_entries`)
        meta = {"format": CACHE_FORMAT, "version": __version__, "dofs": len(dofs)}
        meta_text = np.array(json.dumps({**meta, "model_dofs": compliance.model.n_dofs}))

        def write(tmp: Path) -> None:
            np.savez(
                tmp, key=key, dofs=dofs, block=block, history=history, checksum=checksum,
                meta=meta_text,
            )  # fmt: skip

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


def _bytes(a: np.ndarray, dtype: type) -> memoryview:
    """The bytes of ``a`` as ``dtype``, C order, without a copy where it already is."""
    return np.ascontiguousarray(a, dtype=dtype).reshape(-1).view(np.uint8).data


def _checksum_text(dofs: np.ndarray, block_crc: int, history: np.ndarray) -> str:
    """An entry's checksum: the CRC-32 of its dofs' bytes, of its block's (``block_crc``,
    computed as the block is read) and of its history's, as stored; a changed bit is a
    rebuilt entry."""
    crc = [zlib.crc32(_bytes(dofs, np.int64)), block_crc, zlib.crc32(_bytes(history, np.int64))]
    return "crc32:" + "-".join(f"{c:08x}" for c in crc)


def _member(zf: zipfile.ZipFile, name: str) -> np.ndarray:
    """A small array of the entry, through zipfile (which checks the zip's own CRC)."""
    with zf.open(f"{name}.npy") as fh:
        return np.asarray(np.lib.format.read_array(fh, allow_pickle=False))


_CHUNK = 1 << 26  # 64 MiB: the checksum of one chunk runs while the next is read


class _UnusableError(ValueError):
    """What makes an entry unusable, found while reading it (the warning's reason)."""


def _read_block(fh: IO[bytes], info: zipfile.ZipInfo, n: int) -> tuple[np.ndarray, int]:
    """The (n, n) block and the CRC-32 of its bytes, read from the entry's file ``fh``
    straight into the array (np.savez stores members uncompressed; zipfile's own reader
    copies through 2 MB chunks and a CRC of its own, twice the passes). The shape in the
    member's header is checked against ``n`` and the member's size before anything is
    allocated."""
    if info.compress_type != zipfile.ZIP_STORED:
        raise ValueError("its block is compressed")
    fh.seek(info.header_offset)
    local = fh.read(30)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        raise ValueError("its block's zip header is damaged")
    name_len, extra_len = struct.unpack("<HH", local[26:30])
    fh.seek(info.header_offset + 30 + name_len + extra_len)
    version = np.lib.format.read_magic(fh)
    read_header = {
        (1, 0): np.lib.format.read_array_header_1_0,
        (2, 0): np.lib.format.read_array_header_2_0,
    }.get(version)
    if read_header is None:
        raise ValueError(f"its block is in .npy format {version}")
    shape, fortran, dtype = read_header(fh)
    if fortran or dtype != np.float64 or len(shape) != 2:
        raise _UnusableError("its block is not a C-ordered 2D array of float64")
    if tuple(shape) != (n, n) or 8 * n * n > info.file_size:
        raise _UnusableError("its block has the wrong shape")
    block = np.empty(shape, dtype=np.float64)
    view = block.reshape(-1).view(np.uint8).data
    crc = 0
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = None
        for start in range(0, len(view), _CHUNK):
            chunk = view[start : start + _CHUNK]
            if fh.readinto(chunk) != len(chunk):  # type: ignore[attr-defined]
                raise ValueError("its block is truncated")
            crc = pending.result() if pending else crc
            pending = pool.submit(zlib.crc32, chunk, crc)
        crc = pending.result() if pending else crc
    return block, crc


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


def _check(stored: str, key: str, dofs: np.ndarray, n_dofs: int) -> str:
    """What makes an entry unusable, or "" if nothing does (its block is checked as it is
    read, :func:`_read_block`)."""
    if stored != key:
        return "it belongs to another model or version"
    if dofs.ndim != 1 or not np.issubdtype(dofs.dtype, np.integer):
        return "its dofs are not a list of integers"
    if len(dofs) and (dofs.min() < 0 or dofs.max() >= n_dofs or len(np.unique(dofs)) < len(dofs)):
        return "its dofs do not fit the model"
    # (the block's values are finite if its checksum holds: only finite blocks are written)
    return ""
