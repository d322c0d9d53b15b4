"""The study figure: how the runs' target errors are distributed, and the success rates.

Left, the empirical distribution (the share of runs at or below each error) of the target
error when the tip stops, one curve per group (a planner in the perturbed worlds, a loop,
the plan in its drawn worlds), with the tolerance a success allows as a dotted line.
Right, each group's success rate with its 95 % Wilson interval as an error bar (a
``success`` study: which parameters the error depends on, their rank correlations). Nothing
is computed here but the curves: the runs are the study's (:mod:`needlesteer.study`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from needlesteer.plot.canvas import new_figure, save_if_given
from needlesteer.success import wilson_interval

__all__ = ["study_figure"]


def _groups(kind: str, rows: Sequence[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if kind == "planners":
            key = f"{r['planner']} ({'own' if r['where'] == 'own model' else 'perturbed'})"
        elif kind == "closed-loop":
            key = f"{r['loop']} loop"
        else:
            key = f"{r['planner']} plan"
        groups.setdefault(key, []).append(r)
    return groups


def study_figure(
    kind: str, rows: Sequence[dict[str, Any]], tolerance_mm: float, path: Path | None = None
) -> Figure:
    """The study figure of a study's runs (module docstring); written to ``path`` if given."""
    fig = new_figure(10.0, 4.0, 110)
    left, right = fig.subplots(1, 2)
    groups = _groups(kind, rows)
    for name, sel in groups.items():
        if kind == "planners" and "(own)" in name:
            continue  # the perturbed worlds are the honest comparison
        err = np.sort([math.inf if r["error_mm"] is None else r["error_mm"] for r in sel])
        left.step(err, np.arange(1, len(err) + 1) / len(err), where="post", label=name)
    left.axvline(tolerance_mm, color="0.4", ls=":", lw=1.0, label=f"tolerance {tolerance_mm:g} mm")
    left.set_xscale("log")
    left.set_xlabel("target error when the tip stops (mm)")
    left.set_ylabel("share of runs at or below")
    left.set_title("target error", fontsize=9)
    left.legend(fontsize=7, frameon=False)
    if kind == "success":
        _sensitivity(right, rows)
    else:
        names = list(groups)
        rates, lo, hi = [], [], []
        for name in names:
            ok = [bool(r["success"]) for r in groups[name]]
            a, b = wilson_interval(sum(ok), len(ok))
            rates.append(sum(ok) / len(ok))
            lo.append(max(0.0, rates[-1] - a))  # (the bounds' last bits)
            hi.append(max(0.0, b - rates[-1]))
        y = np.arange(len(names))
        right.errorbar(rates, y, xerr=[lo, hi], fmt="o", capsize=3)
        right.set_yticks(y, names, fontsize=7)
        right.set_xlim(0.0, 1.02)
        right.set_xlabel("success rate (95 % Wilson interval)")
        right.set_title(f"success: within {tolerance_mm:g} mm, no collision", fontsize=9)
        right.invert_yaxis()
    fig.tight_layout()
    return save_if_given(fig, path)


def _sensitivity(ax: Any, rows: Sequence[dict[str, Any]]) -> None:
    from scipy.stats import spearmanr

    err = np.array([math.inf if r["error_mm"] is None else r["error_mm"] for r in rows])
    names = [k for k in rows[0] if k.startswith("drawn_")]
    rho = []
    for k in names:
        x = np.array([r[k] for r in rows], dtype=float)
        ok = np.ptp(x) > 0 and np.ptp(err[np.isfinite(err)]) > 0
        rho.append(float(spearmanr(x, err).statistic) if ok else 0.0)
    y = np.arange(len(names))
    ax.barh(y, rho, color="tab:blue")
    ax.set_yticks(y, [k[len("drawn_") :] for k in names], fontsize=8)
    ax.axvline(0.0, color="0.3", lw=0.8)
    ax.set_xlim(-1.0, 1.0)
    ax.set_xlabel("rank correlation of the drawn value with the target error")
    ax.set_title("what the error depends on", fontsize=9)
    ax.invert_yaxis()
