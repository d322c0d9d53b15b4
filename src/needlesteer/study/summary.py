"""A study's summary: success rates with Wilson intervals, error and clearance
distributions, timings, as Markdown tables (and the numbers behind them).

:func:`summary_tables` reads the runs (:meth:`~needlesteer.study.store.StudyStore.rows`)
and returns the Markdown of the kind:

- ``planners``: per planner and where it was executed (its own model, the perturbed
  worlds), the runs, the success rate with its Wilson interval, the target error's median
  and 90th percentile, the median least clearance and the collisions; then per planner the
  plans' statuses and the planning time (median and 90th percentile); then each planner
  paired with the first one in the same perturbed worlds (a run is named by its scenario
  and its world's index in the pool): how often only one of the two succeeds, and the exact
  McNemar test's two-sided p-value (a binomial test of the discordant pairs: the
  comparison the same worlds allow, tighter than two intervals side by side);
- ``closed-loop``: the open and the closed loop's target error, success and collisions;
  the controller's time per frame and per re-plan;
- ``success``: the probability of success of the study's plan with its interval, the
  error and clearance distributions, and which parameters the outcome depends on most
  (:meth:`needlesteer.success.SuccessEstimate.sensitivity`).

A run's ``*_seconds`` columns are the only ones that differ between two runs of a study;
every other number of a summary is a function of the study alone. Cost: one pass over
the runs per table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import binomtest

from needlesteer.success import DrawOutcome, SuccessEstimate, wilson_interval

__all__ = ["summary_tables"]

Rows = Sequence[dict[str, Any]]


def _num(v: Any, missing: float = math.inf) -> float:
    return missing if v is None else float(v)


def _rate(ok: Sequence[bool], level: float) -> str:
    if not ok:
        return "- | -"
    lo, hi = wilson_interval(int(sum(ok)), len(ok), level)
    return f"{np.mean(ok):.0%} | {lo:.0%}-{hi:.0%}"


def _planners(rows: Rows, level: float) -> list[str]:
    names = list(dict.fromkeys(r["planner"] for r in rows))
    lines = [
        f"| planner | executed in | runs | success | {level:.0%} interval | target error "
        "median | p90 | min clearance median | collisions |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for where in ("own model", "perturbed"):
        for name in names:
            sel = [r for r in rows if r["planner"] == name and r["where"] == where]
            if not sel:
                continue
            err = np.array([_num(r["error_mm"]) for r in sel])
            clear = np.array([_num(r["clearance_mm"]) for r in sel])
            lines.append(
                f"| {name} | {where} | {len(sel)} | {_rate([r['success'] for r in sel], level)} "
                f"| {np.median(err):.2f} mm | {np.percentile(err, 90):.2f} mm "
                f"| {np.median(clear):.2f} mm | {sum(r['collision'] for r in sel)} |"
            )
    lines += ["", "| planner | plan status | planning time median (p90) |", "|---|---|---|"]
    for name in names:
        own = [r for r in rows if r["planner"] == name and r["where"] == "own model"]
        status: dict[str, int] = {}
        for r in own:
            status[r["status"]] = status.get(r["status"], 0) + 1
        st = ", ".join(f"{k} {v}" for k, v in sorted(status.items()))
        ts = np.array([r["plan_seconds"] for r in own]) * 1e3
        lines.append(f"| {name} | {st} | {np.median(ts):.0f} ms ({np.percentile(ts, 90):.0f}) |")
    return lines + _paired(rows, names)


def _perturbed(rows: Rows, name: str) -> dict[tuple[int, int], bool]:
    """A planner's perturbed successes by (scenario, the world's index in the pool: a
    scenario draws its worlds without replacement, so the pair names one run)."""
    return {
        (int(r["scenario"]), int(r["world"])): bool(r["success"])
        for r in rows
        if r["planner"] == name and r["where"] == "perturbed"
    }


def _paired(rows: Rows, names: list[str]) -> list[str]:
    """Each planner against the first in the same worlds (module docstring)."""
    ref = _perturbed(rows, names[0]) if len(names) > 1 else {}
    if not ref:
        return []
    lines = [
        "",
        f"| planner | paired runs (same worlds as {names[0]}) | both succeed | only this one "
        f"| only {names[0]} | neither | exact McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in names[1:]:
        mine = _perturbed(rows, name)
        keys = sorted(ref.keys() & mine.keys())
        if not keys:
            continue
        a = sum(mine[k] and not ref[k] for k in keys)
        b = sum(ref[k] and not mine[k] for k in keys)
        both = sum(mine[k] and ref[k] for k in keys)
        p = binomtest(a, a + b).pvalue if a + b else 1.0
        lines.append(
            f"| {name} | {len(keys)} | {both} | {a} | {b} | {len(keys) - a - b - both} | {p:.3f} |"
        )
    return lines


def _loops(rows: Rows, level: float) -> list[str]:
    planner = rows[0]["planner"]
    lines = [
        f"| loop | target error median | p90 | success | {level:.0%} interval | collisions |",
        "|---|---|---|---|---|---|",
    ]
    errs = {}
    for loop, label in (("open", f"open (the {planner} plan, no feedback)"), ("closed", "closed")):
        sel = [r for r in rows if r["loop"] == loop]
        err = np.array([_num(r["error_mm"]) for r in sel])
        errs[loop] = err
        lines.append(
            f"| {label} | {np.median(err):.2f} mm | {np.percentile(err, 90):.2f} mm "
            f"| {_rate([r['success'] for r in sel], level)} | {sum(r['collision'] for r in sel)} |"
        )
    closed = [r for r in rows if r["loop"] == "closed"]
    fs = np.array([s for r in closed for s in r["frame_seconds"]]) * 1e3
    rs = np.array([s for r in closed for s in r["replan_seconds"]]) * 1e3
    lines += [
        "",
        f"Median ratio open / closed: {np.median(errs['open']) / np.median(errs['closed']):.1f}x.",
    ]
    lines += ["", "| controller time | median | p99 | worst |", "|---|---|---|---|"]
    for what, t in (
        (f"per frame ({len(fs)} frames)", fs),
        (f"per re-plan ({len(rs)} decisions)", rs),
    ):
        if len(t):
            lines.append(
                f"| {what} | {np.median(t):.2f} ms | {np.percentile(t, 99):.1f} ms "
                f"| {t.max():.1f} ms |"
            )
    return lines


def _success(rows: Rows, level: float, tolerance_mm: float) -> list[str]:
    names = [k[len("drawn_") :] for k in rows[0] if k.startswith("drawn_")]
    outcomes = tuple(
        DrawOutcome(
            {n: float(r[f"drawn_{n}"]) for n in names},
            _num(r["error_mm"]),
            _num(r["clearance_mm"]),
            r["closest"] or None,
            bool(r["success"]),
        )
        for r in rows
    )
    est = SuccessEstimate(outcomes, level, tolerance_mm)
    lo, hi = est.interval
    err = np.array([o.target_error_mm for o in outcomes])
    clear = np.array([o.clearance_mm for o in outcomes])
    lines = [
        f"The {rows[0]['planner']} plan in {est.n} drawn worlds: success {est.probability:.1%} "
        f"({level:.0%} Wilson interval {lo:.1%}-{hi:.1%}); {est.collisions} collisions; "
        f"success is the tip within {tolerance_mm:g} mm of the target and no collision.",
        "",
        "| | median | p10 | p90 | worst |",
        "|---|---|---|---|---|",
        f"| target error | {np.median(err):.2f} mm | {np.percentile(err, 10):.2f} mm "
        f"| {np.percentile(err, 90):.2f} mm | {err.max():.2f} mm |",
        f"| clearance beyond need | {np.median(clear):.2f} mm | {np.percentile(clear, 10):.2f} mm "
        f"| {np.percentile(clear, 90):.2f} mm | {clear.min():.2f} mm |",
        "",
        "| parameter | rank correlation with the error | failures' shift (sd) |",
        "|---|---|---|",
    ]
    for s in est.sensitivity():
        lines.append(
            f"| {s['parameter']} | {s['error_rank_correlation']:+.2f} | {s['failure_shift']:+.2f} |"
        )
    return lines


def summary_tables(kind: str, rows: Rows, level: float = 0.95, tolerance_mm: float = 1.0) -> str:
    """The Markdown tables of a study's runs (module docstring)."""
    if not rows:
        return "No runs yet.\n"
    if kind == "planners":
        lines = _planners(rows, level)
    elif kind == "closed-loop":
        lines = _loops(rows, level)
    else:
        lines = _success(rows, level, tolerance_mm)
    return "\n".join(lines) + "\n"
