"""Output files: written atomically, and never over a file the user did not say may go.

Every file needlesteer writes goes through :func:`atomic_write`: the content is written to a
hidden temporary file in the destination folder (same file system), flushed to disk, and
renamed over the destination with :func:`os.replace`, which is atomic on POSIX and Windows.
A run that is interrupted (Ctrl-C, a crash, a full disk) leaves either the old file or the
new one, never half of one; the temporary file is removed on any error.

Which files a command may replace is decided before it does any work:
:func:`check_replaceable` lists the files of a command that already exist in its output
folder and refuses them all together unless the user said ``--overwrite``. Files in the
folder that the command does not write are never touched.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

__all__ = [
    "OutputExistsError",
    "atomic_write",
    "check_replaceable",
    "open_atomic",
    "write_json_atomic",
    "write_text_atomic",
]


class OutputExistsError(FileExistsError):
    """Files a command would replace exist, and replacing them was not allowed."""

    def __init__(self, folder: Path, existing: list[str], folders: bool = False):
        self.folder = folder
        self.existing = existing
        if folders:
            text = (
                f"{folder} holds a folder named {', '.join(existing)}, where this command "
                "writes a file: move it, or choose another --out"
            )
        else:
            text = (
                f"{folder} already holds {', '.join(existing)}: pass --overwrite to replace "
                f"{'it' if len(existing) == 1 else 'them'}, or choose another --out"
            )
        super().__init__(text)


def check_replaceable(folder: Path, names: Iterable[str], overwrite: bool) -> None:
    """Refuse (before any work) to replace existing files unless ``overwrite``.

    Raises
    ------
    OutputExistsError
        Naming every file of ``names`` that exists in ``folder``.

    Examples
    --------
    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp())
    >>> write_text_atomic(folder / "plan.json", "{}")
    >>> check_replaceable(folder, ["plan.json", "plan.png"], overwrite=True)
    >>> check_replaceable(folder, ["plan.json", "plan.png"], overwrite=False)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    needlesteer.output.OutputExistsError: ... already holds plan.json: pass --overwrite ...
    """
    folders = [n for n in names if (folder / n).is_dir()]
    if folders:  # not even --overwrite replaces a folder by a file
        raise OutputExistsError(folder, folders, folders=True)
    if overwrite:
        return
    existing = [n for n in names if (folder / n).exists() or (folder / n).is_symlink()]
    if existing:
        raise OutputExistsError(folder, existing)


def _temporary(path: Path) -> Path:
    """A hidden name beside ``path`` with its suffix (tools choose the format by it)."""
    return path.with_name(f".{path.stem}.{secrets.token_hex(4)}.partial{path.suffix}")


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """Write ``path`` through ``write(temporary_path)``, then rename it into place.

    The temporary path keeps ``path``'s suffix (matplotlib, meshio and numpy choose the
    format by it) and lies in the same folder, so the rename is atomic.
    """
    path = Path(path)
    tmp = _temporary(path)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:  # the bytes on disk before the name points at them
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def open_atomic(path: Path, newline: str | None = None) -> Iterator[TextIO]:
    """A text file handle (UTF-8) whose content replaces ``path`` atomically on close.

    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp())
    >>> with open_atomic(folder / "a.csv", newline="") as fh:
    ...     _ = fh.write("x,y\\n")
    >>> (folder / "a.csv").read_text(), sorted(p.name for p in folder.iterdir())
    ('x,y\\n', ['a.csv'])
    """
    path = Path(path)
    tmp = _temporary(path)
    try:
        with tmp.open("w", newline=newline, encoding="utf-8") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    """Write a UTF-8 text file atomically (see :func:`atomic_write`)."""
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_json_atomic(path: Path, content: Any) -> None:
    """Write JSON atomically; refuses NaN and Infinity (``allow_nan=False``): a file
    never holds a number another tool cannot read."""
    write_text_atomic(path, json.dumps(content, indent=1, allow_nan=False) + "\n")
