"""A study's results on disk: one Parquet file per finished task, and what study they are.

The output folder of a study::

    OUT/study.json                 what study this is (its identity, kind, task count)
    OUT/runs/part-000017.parquet   the runs of task 17, written when it finished
    OUT/summary.md, OUT/*.png      the summary, when the study is complete

The runs are a Parquet dataset (a folder of files of one schema): pandas, polars, DuckDB
and ``pyarrow.dataset`` read ``OUT/runs`` as one table. A task's file is written
atomically the moment its result reaches the driver (:mod:`needlesteer.output`), so a
study killed at any instant leaves every finished task's runs whole and no other, and a
resumed study runs exactly the tasks that have no file: no run is lost and none is done
twice. (One Parquet file appended to would not survive a kill: its footer, which says
where the data is, is written last.) Each file carries the study's identity in its schema
metadata; a file of another study, or a folder that holds another study, is refused with
one line naming it (:class:`~needlesteer.study.spec.StudyError`).

Cost: a resume reads every file's schema (one small read each); :meth:`StudyStore.table`
reads them all.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from needlesteer import __version__
from needlesteer.output import atomic_write, write_json_atomic
from needlesteer.study.spec import StudyError, StudySpec

__all__ = ["MANIFEST", "StudyStore"]

MANIFEST = "study.json"
_PART = re.compile(r"part-(\d{6,})\.parquet")
_KEY = b"needlesteer.study"


def _arrow_type(value: Any) -> Any:
    import pyarrow as pa

    if isinstance(value, bool):
        return pa.bool_()
    if isinstance(value, int):
        return pa.int64()
    if isinstance(value, float):
        return pa.float64()
    if isinstance(value, list | tuple):
        return pa.list_(pa.float64())
    return pa.string()


def _defined(value: Any) -> Any:
    """A value as the file holds it: a NaN or infinite number is null (no file holds a
    number another tool cannot read; an infinite clearance is "no obstacle")."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class StudyStore:
    """The output folder of one study (module docstring).

    Raises
    ------
    StudyError
        ``folder`` is a file, holds files that are not a study's, or holds another study.
    """

    def __init__(self, folder: Path, spec: StudySpec, n_tasks: int, extra: dict[str, Any]):
        self.folder = Path(folder)
        self.identity = spec.identity
        self.runs = self.folder / "runs"
        self.n_tasks = n_tasks
        if self.folder.exists() and not self.folder.is_dir():
            raise StudyError([f"--out {str(self.folder)!r} is a file, not a study's folder"])
        manifest = self.folder / MANIFEST
        if manifest.exists():
            self._check_manifest(manifest, extra)
        elif self.folder.exists() and any(self.folder.iterdir()):
            raise StudyError(
                [f"--out {str(self.folder)!r} holds files but no {MANIFEST}: it is not a "
                 "study's folder; choose another --out"]
            )  # fmt: skip
        self.runs.mkdir(parents=True, exist_ok=True)
        if not manifest.exists():
            record = {
                "identity": self.identity,
                "name": spec.name,
                "kind": spec.kind,
                "tasks": n_tasks,
                "needlesteer": __version__,
                **extra,
            }
            write_json_atomic(manifest, record)

    def _check_manifest(self, manifest: Path, extra: dict[str, Any]) -> None:
        try:
            record = json.loads(manifest.read_text(encoding="utf-8"))
            ident = str(record["identity"])
        except (OSError, ValueError, KeyError, TypeError):
            raise StudyError(
                [f"{manifest} is not a study's record: choose another --out"]
            ) from None
        if ident != self.identity:
            raise StudyError(
                [f"--out {str(self.folder)!r} holds the runs of another study "
                 f"({record.get('name', '?')!r}, identity {ident}; this one is "
                 f"{self.identity}): choose another --out"]
            )  # fmt: skip
        for key, value in extra.items():
            if record.get(key) != value:
                raise StudyError(
                    [f"{manifest}: its {key} {record.get(key)!r} is not this run's {value!r} "
                     "(the study's plan changed): choose another --out"]
                )  # fmt: skip

    def part(self, index: int) -> Path:
        """The file of task ``index``'s runs."""
        return self.runs / f"part-{index:06d}.parquet"

    def done(self) -> set[int]:
        """The tasks whose runs are on disk (every file checked to be this study's);
        temporaries a killed run left are removed."""
        import pyarrow.parquet as pq

        for left in self.runs.glob(".part-*.partial.parquet"):
            left.unlink(missing_ok=True)
        found = set()
        for path in sorted(self.runs.iterdir()):
            m = _PART.fullmatch(path.name)
            meta: dict[bytes, bytes] = {}
            if m:
                try:
                    meta = pq.read_schema(path).metadata or {}
                except (OSError, ValueError):
                    pass
            ident = meta.get(_KEY, b"").decode(errors="replace")
            if not m or ident != self.identity:
                what = f"of another study ({ident})" if ident else "not a run of this study"
                raise StudyError(
                    [f"{path} is {what}: a study's runs folder holds its own files only; "
                     "move it, or choose another --out"]
                )  # fmt: skip
            index = int(m.group(1))
            if index >= self.n_tasks:
                raise StudyError([f"{path}: task {index} is not one of this study's"])
            found.add(index)
        return found

    def write(self, index: int, rows: Sequence[dict[str, Any]]) -> None:
        """Task ``index``'s runs, written atomically."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not rows:
            raise ValueError(f"task {index} has no runs to write")
        schema = pa.schema(
            [(k, _arrow_type(v)) for k, v in rows[0].items()],
            metadata={_KEY: self.identity.encode(), b"needlesteer.task": str(index).encode()},
        )
        plain = [{k: _defined(v) for k, v in r.items()} for r in rows]
        table = pa.Table.from_pylist(plain, schema=schema)
        atomic_write(self.part(index), lambda tmp: pq.write_table(table, tmp))

    def rows(self) -> list[dict[str, Any]]:
        """Every run on disk, in task order."""
        import pyarrow.parquet as pq

        out: list[dict[str, Any]] = []
        for index in sorted(self.done()):
            out += pq.read_table(self.part(index)).to_pylist()
        return out
