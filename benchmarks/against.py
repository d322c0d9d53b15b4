"""Run one measurement on two versions of the code in the same session: this tree and a
revision exported with ``git archive``.

The machines are shared and noisy, so the two versions take turns (old, new, old, new...)
and the comparison is the ratio of their medians, measured in one run. Each measurement is
a fresh process of the calling benchmark script with ``PYTHONPATH`` set to one version's
``src``, printing one JSON object as its last line.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def export_src(rev: str) -> Path:
    """The ``src`` folder of ``rev``, extracted into a temporary folder (kept until exit)."""
    folder = Path(tempfile.mkdtemp(prefix=f"needlesteer-{rev[:12]}-"))
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev, "src"],
        capture_output=True,
        check=True,
    ).stdout
    with tempfile.TemporaryFile() as f:
        f.write(archive)
        f.seek(0)
        with tarfile.open(fileobj=f) as tar:
            tar.extractall(folder, filter="data")
    return folder / "src"


def measure(script: str, args: Sequence[str], src: Path) -> dict[str, float]:
    """One measurement: ``script args`` in a fresh process importing needlesteer from ``src``."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    out = subprocess.run(
        [sys.executable, script, *args], capture_output=True, text=True, env=env, check=False
    )
    if out.returncode != 0:
        raise RuntimeError(f"{script} {' '.join(args)} with {src}: {out.stderr[-2000:]}")
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def old_against_new(
    script: str, args: Sequence[str], rev: str, repeats: int, keys: Sequence[str]
) -> list[tuple[str, float, float, float, float]]:
    """``(key, old median, new median, their ratio new / old, the median of the ratios of
    the pairs run back to back)`` of each key, the versions taking turns. The paired ratio
    cancels the machine's slow drifts (another job starting, the clock changing)."""
    trees = {"old": export_src(rev), "new": ROOT / "src"}
    runs: dict[str, list[dict[str, float]]] = {"old": [], "new": []}
    for _ in range(repeats):
        for label, src in trees.items():
            runs[label].append(measure(script, args, src))
            print(label, runs[label][-1], flush=True)
    rows = []
    for key in keys:
        old = statistics.median(r[key] for r in runs["old"])
        new = statistics.median(r[key] for r in runs["new"])
        paired = statistics.median(
            n[key] / o[key] for o, n in zip(runs["old"], runs["new"], strict=True)
        )
        rows.append((key, old, new, new / old, paired))
    return rows


def table(rows: Sequence[tuple[str, float, float, float, float]], unit: str) -> list[str]:
    """A Markdown table of :func:`old_against_new`'s rows."""
    lines = [
        f"| measurement | old ({unit}) | new ({unit}) | new / old | new / old, paired |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {k} | {o:.3f} | {n:.3f} | {r:.3f} | {p:.3f} |" for k, o, n, r, p in rows]
    return lines
