"""``needlesteer cache``: what the tissue cache folder holds, and clearing it.

Lists each entry (its size, when it was written, how many dofs it holds, and whether this
version can read it) and the total; ``--clear-stale`` removes the entries this version
cannot read (older formats, other versions, writes that did not finish), ``--clear`` every
entry. Only the cache's own files are touched (:mod:`needlesteer.tissue.cache_entries`).
Cost: each entry's zip directory, not its block.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from needlesteer.cli.common import EXIT_OK, InputError, warn
from needlesteer.cli.parser import folder

__all__ = ["add_cache_parser", "cmd_cache"]


def add_cache_parser(sub: Any) -> None:
    """Arguments of the cache command."""
    c = sub.add_parser(
        "cache",
        help="list the tissue cache's entries, or clear them",
        description="List the tissue cache folder's entries (size, date, dofs, usable by this "
        "version or stale), or remove them.",
    )
    c.add_argument(
        "--cache",
        type=folder("--cache"),
        metavar="DIR",
        help="the cache folder (default: $NEEDLESTEER_CACHE_DIR or the user cache folder)",
    )
    group = c.add_mutually_exclusive_group()
    group.add_argument(
        "--clear-stale", action="store_true", help="remove the entries this version cannot read"
    )
    group.add_argument("--clear", action="store_true", help="remove every entry")


def _size(n: int) -> str:
    return f"{n / 1e9:.2f} GB" if n >= 1e8 else f"{n / 1e6:.1f} MB"


def _entries(n: int) -> str:
    return f"{n} entry" if n == 1 else f"{n} entries"


def cmd_cache(args: argparse.Namespace) -> int:
    """Run ``needlesteer cache``; the exit code."""
    import os

    from needlesteer.tissue.cache import CACHE_ENV, default_cache_dir
    from needlesteer.tissue.cache_entries import cache_entries, remove_entries

    where = args.cache or default_cache_dir()
    if where.exists() and not where.is_dir():
        source = (
            "--cache"
            if args.cache
            else f"${CACHE_ENV}"
            if os.environ.get(CACHE_ENV, "").strip()
            else "the user cache folder"
        )
        raise InputError(f"{source} {where} is a file, not a folder")
    entries = cache_entries(where)
    if args.clear or args.clear_stale:
        chosen = [e for e in entries if args.clear or e.stale]
        removed, freed, problems = remove_entries(chosen)
        for line in problems:
            warn(line)
        print(
            f"tissue cache {where}: removed {_entries(removed)} ({_size(freed)}), "
            f"{len(entries) - removed} kept"
        )
        return EXIT_OK
    total = sum(e.size_bytes for e in entries)
    print(f"tissue cache {where}: {_entries(len(entries))}, {_size(total)}")
    for e in entries:
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(e.modified))
        what = (
            "a write in progress"
            if e.in_progress
            else f"stale: {e.why_stale}"
            if e.stale
            else f"{e.dofs:,} of the model's {e.model_dofs:,} dofs"
        )
        print(f"  {e.path.name}  {_size(e.size_bytes):>9}  {when}  {what}")
    stale = [e for e in entries if e.stale]
    if stale:
        print(
            f"{len(stale)} stale ({_size(sum(e.size_bytes for e in stale))}): "
            "`needlesteer cache --clear-stale` removes them"
        )
    return EXIT_OK
