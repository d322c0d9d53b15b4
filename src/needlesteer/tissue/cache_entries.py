"""What a tissue cache folder holds, and clearing it (``needlesteer cache``).

A cache entry (:mod:`needlesteer.tissue.cache`) is keyed by the cache format and the
package version as well as the model, so an upgrade never reads an older entry, and never
replaces it either: the folder keeps it, up to gigabytes, until it is cleared. Each entry
written since format 4 carries a small ``meta`` member (the format, the version, how many
dofs it holds); an entry without one, or of another format or version, is *stale*: this
version cannot use it. A write that was killed can leave a hidden ``.partial`` file
(:func:`needlesteer.output.atomic_write` removes its own on any error it sees); those are
stale too.

Only names the cache writes are listed or removed (``compliance-*.npz`` and their partial
files): a folder shared with other files keeps them. Cost: each entry's zip directory and
meta member, not its block.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from needlesteer import __version__
from needlesteer.tissue.cache import CACHE_FORMAT

__all__ = ["CacheEntry", "cache_entries", "remove_entries"]


@dataclass(frozen=True)
class CacheEntry:
    """One file of a cache folder.

    Attributes
    ----------
    path : Path
    size_bytes : int
    modified : float
        Last written, POSIX seconds.
    format, version : int, str
        The cache format and the package version that wrote it (0 and "" if unknown: an
        entry of format 3 or older, a partial write, a damaged file).
    dofs, model_dofs : int
        How many dofs its block holds, of how many the model has (0 if unknown).
    """

    path: Path
    size_bytes: int
    modified: float
    format: int = 0
    version: str = ""
    dofs: int = 0
    model_dofs: int = 0

    @property
    def stale(self) -> bool:
        """True if this version cannot read it (another format or version, or a partial
        or unreadable file)."""
        return self.format != CACHE_FORMAT or self.version != __version__

    @property
    def why_stale(self) -> str:
        """Why it is stale, in a few words ("" if it is not)."""
        if not self.stale:
            return ""
        if ".partial" in self.path.name:
            return "a write that did not finish"
        if not self.format:
            return "an older format, or unreadable"
        if self.format != CACHE_FORMAT:
            return f"format {self.format}, this version reads {CACHE_FORMAT}"
        return f"written by needlesteer {self.version}"


def _read(path: Path) -> CacheEntry:
    st = path.stat()
    entry = CacheEntry(path, st.st_size, st.st_mtime)
    if ".partial" in path.name:
        return entry
    try:
        with zipfile.ZipFile(path) as zf, zf.open("meta.npy") as fh:
            meta = json.loads(str(np.lib.format.read_array(fh, allow_pickle=False)))
        return CacheEntry(
            path,
            st.st_size,
            st.st_mtime,
            int(meta["format"]),
            str(meta["version"]),
            int(meta["dofs"]),
            int(meta["model_dofs"]),
        )
    except Exception:  # no meta member (format 3 or older) or not an entry at all
        return entry


def cache_entries(folder: Path) -> list[CacheEntry]:
    """The cache's files in ``folder`` (none if it does not exist), by name."""
    if not folder.is_dir():
        return []
    names = [*folder.glob("compliance-*.npz"), *folder.glob(".compliance-*.partial.npz")]
    return [_read(p) for p in sorted(names) if p.is_file()]


def remove_entries(entries: list[CacheEntry]) -> int:
    """Delete the entries' files; the bytes freed (a file already gone frees none)."""
    freed = 0
    for e in entries:
        try:
            e.path.unlink()
        except FileNotFoundError:
            continue
        freed += e.size_bytes
    return freed
