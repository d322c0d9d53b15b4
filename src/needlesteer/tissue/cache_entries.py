"""What a tissue cache folder holds, and clearing it (``needlesteer cache``).

A cache entry (:mod:`needlesteer.tissue.cache`) is keyed by the cache format and the
package version as well as the model, so an upgrade never reads an older entry, and never
replaces it either: the folder keeps it, up to gigabytes, until it is cleared. Each entry
written since format 4 carries a small ``meta`` member (the format, the version, how many
dofs it holds); an entry without one, or of another format or version, is *stale*: this
version cannot use it. A write that was killed can leave a hidden ``.partial`` file
(:func:`needlesteer.output.atomic_write` removes its own on any error it sees); those are
stale too.

Only names the cache writes are listed or removed: ``compliance-`` and 32 hexadecimal
digits ``.npz``, and the partial files of those; a folder shared with other files keeps
them, ``compliance-mine.npz`` included. A partial file written to in the last hour may be
a write still running: it is listed as such and never removed. Cost: each entry's zip
directory and meta member, not its block.
"""

from __future__ import annotations

import json
import re
import time
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from needlesteer import __version__
from needlesteer.tissue.cache import CACHE_FORMAT

__all__ = ["CacheEntry", "cache_entries", "remove_entries"]

# exactly the names ComplianceCache.path gives, and atomic_write's partial files of them
_ENTRY = re.compile(r"compliance-[0-9a-f]{32}\.npz")
_PARTIAL = re.compile(r"\.compliance-[0-9a-f]{32}\.[0-9a-f]{8}\.partial\.npz")
IN_PROGRESS_S = 3600.0  # a partial file written to this recently may be a running write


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
    def in_progress(self) -> bool:
        """A partial file written to in the last :data:`IN_PROGRESS_S` seconds: perhaps a
        write still running (never removed)."""
        return self.partial and time.time() - self.modified < IN_PROGRESS_S

    @property
    def partial(self) -> bool:
        """A write's temporary file, not an entry."""
        return _PARTIAL.fullmatch(self.path.name) is not None

    @property
    def stale(self) -> bool:
        """True if this version cannot read it (another format or version, of an older or
        a newer needlesteer, or a partial or unreadable file) and it is not a write still
        running."""
        if self.in_progress:
            return False
        return self.format != CACHE_FORMAT or self.version != __version__

    @property
    def why_stale(self) -> str:
        """Why it is stale, in a few words ("" if it is not)."""
        if not self.stale:
            return ""
        if self.partial:
            return "a write that did not finish"
        if not self.format:
            return "an older format, or unreadable"
        if self.format != CACHE_FORMAT:
            return f"format {self.format}, this version reads {CACHE_FORMAT}"
        return f"written by needlesteer {self.version}"


def _read(path: Path) -> CacheEntry | None:
    try:
        st = path.stat()
    except OSError:  # gone since the folder was listed (a write renamed into place)
        return None
    entry = CacheEntry(path, st.st_size, st.st_mtime)
    if entry.partial:
        return entry
    try:
        with zipfile.ZipFile(path) as zf, zf.open("meta.npy") as fh:
            meta = json.loads(str(np.lib.format.read_array(fh, allow_pickle=False)))
        return replace(
            entry,
            format=int(meta["format"]),
            version=str(meta["version"]),
            dofs=int(meta["dofs"]),
            model_dofs=int(meta["model_dofs"]),
        )
    except Exception:  # no meta member (format 3 or older) or not an entry at all
        return entry


def cache_entries(folder: Path) -> list[CacheEntry]:
    """The cache's files in ``folder`` (none if it does not exist), by name."""
    if not folder.is_dir():
        return []
    names = sorted(
        p for p in folder.iterdir() if _ENTRY.fullmatch(p.name) or _PARTIAL.fullmatch(p.name)
    )
    return [e for e in map(_read, names) if e is not None]


def remove_entries(entries: list[CacheEntry]) -> tuple[int, int, list[str]]:
    """Delete the entries' files, but not a write still running: how many were removed,
    the bytes freed, and one line for each that could not be (a file in use elsewhere)."""
    removed = freed = 0
    problems = []
    for e in entries:
        if e.in_progress:
            continue
        try:
            e.path.unlink()
        except FileNotFoundError:  # removed by someone else meanwhile
            continue
        except OSError as exc:
            problems.append(f"{e.path} could not be removed ({exc.strerror or exc})")
            continue
        removed += 1
        freed += e.size_bytes
    return removed, freed, problems
