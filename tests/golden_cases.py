"""The golden cases: outputs saved before the redesign that every later version must reproduce.

Each case is a command line (its output files are compared number by number) or an API call
(its result compared at full float precision). ``python tests/golden_cases.py`` rewrites the
golden files; do that only for a change that is meant to change behaviour, and say so in the
commit. The goldens are written with OpenBLAS's AVX2 kernels: on an AVX-512 machine, write
them as ``OPENBLAS_CORETYPE=Haswell python tests/golden_cases.py`` (the tests pin the same,
``conftest.py``).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

GOLDEN = Path(__file__).parent / "golden"

# the number fields that measure the machine, not the result
TIMING_KEYS = frozenset(
    {"seconds", "frame_time_ms", "frame_ms", "frame_seconds", "replan_s", "worst_replan_ms"}
)
IGNORED_KEYS = TIMING_KEYS | {"needlesteer_version"}

CALIBRATE = ["--observations", "paper-3rotation", "--max-evaluations", "40"]
CLI_CASES: dict[str, list[str]] = {
    "plan-phantom-static": ["plan", "paper-phantom", "--planner", "static"],
    "plan-phantom-dynamic": ["plan", "paper-phantom", "--planner", "dynamic"],
    "plan-phantom-cost": ["plan", "paper-phantom", "--aim", "cost"],
    "plan-4seg-static": ["plan", "paper-phantom-4seg", "--planner", "static"],
    "plan-4seg-dynamic": ["plan", "paper-phantom-4seg", "--planner", "dynamic"],
    "plan-4seg-cost": ["plan", "paper-phantom-4seg", "--aim", "cost"],
    "simulate-3rotation": [
        "simulate",
        "--rotations-deg",
        "0.2,178.66,-179.1",
        "--lengths-mm",
        "34,33,33",
    ],
    "closed-loop-seeded": ["closed-loop", "--perturb", "0.2", "--seed", "3"],
    "calibrate-3rotation": ["calibrate", *CALIBRATE],
}
CLI_FILES = (
    "plan.json",
    "simulation.json",
    "markers.csv",
    "closed_loop.json",
    "trajectory.csv",
    "estimates.csv",
    "calibration.json",
    "calibrated.toml",
)


def run_cli(name: str, out: Path) -> Path:
    """Run one CLI case in this process into ``out``; the folder of its files."""
    from needlesteer.cli import main

    folder = out / name
    code = main([*CLI_CASES[name], "--no-figure", "--no-cache", "--out", str(folder)])
    if code != 0:
        raise RuntimeError(f"{name}: exit {code}")
    return folder


def _plans() -> dict[str, Any]:
    from needlesteer.planning import plan_static
    from needlesteer.planning.rolling import plan_dynamic
    from needlesteer.scenario import load_scenario

    out = {}
    for name in ("paper-phantom", "paper-phantom-4seg"):
        s = load_scenario(name)
        out[f"{name}/static"] = plan_static(s)
        out[f"{name}/dynamic"] = plan_dynamic(s)
        cost = dataclasses.replace(s, planner=dataclasses.replace(s.planner, aim="cost"))
        out[f"{name}/cost"] = plan_dynamic(cost)
    return out


def _simulate() -> Any:
    from needlesteer.scenario import load_scenario
    from needlesteer.simulate import simulate_in_tissue

    s = load_scenario("paper-phantom")
    return simulate_in_tissue(s, np.radians([0.2, 178.66, -179.1]), np.array([34.0, 33.0, 33.0]))


def _closed_loop() -> Any:
    from needlesteer.closed_loop import NeedleErrors, run_closed_loop, run_open_loop
    from needlesteer.planning.rolling import plan_dynamic
    from needlesteer.scenario import load_scenario
    from needlesteer.tissue.model import TissueModel

    s = load_scenario("paper-phantom")
    world = dataclasses.replace(
        s, needle=dataclasses.replace(s.needle, curvature_per_mm=1.15 * s.needle.curvature_per_mm)
    )
    model = TissueModel.from_scenario(s)
    plan = plan_dynamic(s, model=model)
    errors = NeedleErrors(0.1, 3.0)
    rng = np.random.default_rng(5)
    closed = run_closed_loop(s, world, model=model, plan=plan, errors=errors, rng=rng)
    opened = run_open_loop(plan, model, world, errors=errors)
    return {"closed": _estimates_as_dicts(closed), "open": _estimates_as_dicts(opened)}


def _estimates_as_dicts(run: Any) -> Any:
    """A closed-loop run with its per-frame estimates in the layout the golden file keeps.

    The estimates were dicts before the redesign; they are ``FrameEstimate`` records now,
    the needle's parameters a ``NeedleEstimate``: back to ``params``, the optimiser's vector.
    """
    old = tuple(
        {
            "t_s": e.t_s,
            "base_mm": e.base_mm,
            "tip_mm": e.tip_mm,
            "target_mm": e.target_mm,
            "params": e.needle.to_vector(),
            "alpha": e.alpha,
            "seconds": e.seconds,
        }
        for e in run.estimates
    )
    return dataclasses.replace(run, estimates=old)


def _calibrate() -> Any:
    from needlesteer.calibration import calibrate
    from needlesteer.observations import load_observations
    from needlesteer.scenario import load_scenario

    s = load_scenario("paper-phantom")
    return calibrate(
        s, load_observations("paper-3rotation"), ["curvature", "friction"], max_evaluations=40
    )


API_CASES: dict[str, Callable[[], Any]] = {
    "api-plans": _plans,
    "api-simulate": _simulate,
    "api-closed-loop": _closed_loop,
    "api-calibrate": _calibrate,
}


def numbers(obj: Any) -> Any:
    """The numbers of a result as plain JSON: dataclasses, dicts, arrays, floats; strings kept."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            f.name: numbers(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if f.name not in IGNORED_KEYS and not f.name.startswith("_")
        }
    if isinstance(obj, dict):
        return {str(k): numbers(v) for k, v in obj.items() if k not in IGNORED_KEYS}
    if isinstance(obj, (list, tuple)):
        return [numbers(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return numbers(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else repr(x)
    if obj is None or isinstance(obj, str):
        return obj
    return f"<{type(obj).__name__}>"  # an object without numbers of its own (a model, a scenario)


def read_file(path: Path) -> Any:
    """A CLI output as numbers: JSON and TOML parsed, CSV rows without the timing columns."""
    text = path.read_text()
    if path.suffix == ".json":
        return numbers(json.loads(text))
    if path.suffix == ".toml":
        import tomllib

        return numbers(tomllib.loads(text))
    rows = list(csv.DictReader(io.StringIO(text)))
    return [
        {k: (float(v) if _is_float(v) else v) for k, v in row.items() if k not in IGNORED_KEYS}
        for row in rows
    ]


def _is_float(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def differences(new: Any, old: Any, where: str = "", rel: float = 1e-9) -> list[str]:
    """Where ``new`` and ``old`` differ: numbers beyond ``rel`` relative, anything else at all."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = [f"{where}/{k}: missing" for k in old if k not in new]
        out += [f"{where}/{k}: new" for k in new if k not in old]
        for k in old.keys() & new.keys():
            out += differences(new[k], old[k], f"{where}/{k}", rel)
        return out
    if isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            return [f"{where}: length {len(new)} != {len(old)}"]
        pairs = enumerate(zip(new, old, strict=True))
        return [d for i, (a, b) in pairs for d in differences(a, b, f"{where}[{i}]", rel)]
    num = (int, float)
    if isinstance(old, num) and isinstance(new, num) and not isinstance(old, bool):
        if math.isclose(new, old, rel_tol=rel, abs_tol=1e-12):
            return []
        return [f"{where}: {new!r} != {old!r}"]
    return [] if new == old else [f"{where}: {new!r} != {old!r}"]


def compute(name: str, out: Path) -> dict[str, Any]:
    """A case's outputs as numbers: ``{file name: numbers}`` (an API case has one, result.json).

    Always with one BLAS thread in every BLAS the process has loaded (numpy's and scipy's):
    the thread count changes summation orders at the 1e-16 level, and the cost aim's
    optimiser carries that to 1e-7.
    """
    import scipy.linalg  # noqa: F401  (load both BLAS libraries before limiting them)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        if name in API_CASES:
            return {"result.json": numbers(API_CASES[name]())}
        folder = run_cli(name, out)
        return {f: read_file(folder / f) for f in CLI_FILES if (folder / f).exists()}


def golden(name: str) -> dict[str, Any]:
    return json.loads((GOLDEN / f"{name}.json").read_text())


def main(names: list[str]) -> None:
    import tempfile

    GOLDEN.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in names or [*CLI_CASES, *API_CASES]:
            data = compute(name, Path(tmp))
            (GOLDEN / f"{name}.json").write_text(json.dumps(data, indent=0, sort_keys=True) + "\n")
            print("wrote", name)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    main(sys.argv[1:])
