"""Studies (needlesteer.study, needlesteer study): the file's checks, the draws, the Parquet
store and its resume, the engine against the serial loop on a real LocalCluster, a worker
and the whole study killed mid-way, and the command's refusals."""

import json
import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from shared_models import coarse_phantom

from needlesteer.cli import main
from needlesteer.draws import random_scenario
from needlesteer.scenario import save_scenario
from needlesteer.study import (
    StudyError,
    StudyStore,
    expand,
    read_study,
    run_study,
    study_from_dict,
    summary_tables,
)
from needlesteer.study.runner import study_plan
from needlesteer.success import success_probability
from needlesteer.tissue.model import TissueModel
from needlesteer.world import PERTURBED


@pytest.fixture(scope="module")
def coarse(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A coarse paper phantom's file (the tests' studies plan in it)."""
    s = coarse_phantom()
    s = replace(s, interaction=replace(s.interaction, constraint_spacing_mm=4.0))
    path = tmp_path_factory.mktemp("study") / "coarse.toml"
    save_scenario(s, path)
    return path


def _spec(coarse: Path, **over):
    table = {"kind": "planners", "count": 2, "seed": 5, "scenario": str(coarse)}
    table.update({"planners": {"names": ["static", "dynamic"]}, "worlds": {"pool": 4}})
    table.update(over)
    return study_from_dict(table)


def _outcomes(rows):
    """The runs less their timings (the only columns two runs of a study differ in)."""
    return [{k: v for k, v in r.items() if not k.endswith("_seconds")} for r in rows]


def test_a_study_files_problems_are_one_line_each_together(tmp_path: Path):
    path = tmp_path / "s.toml"
    path.write_text(
        'kind = "planners"\ncount = 0\ncolour = 1\n[worlds]\npool = 2\nper_scenario = 3\n'
        '[planners]\nnames = ["static", "magic"]\n[uncertainty.stiffness]\nkind = "normal"\n'
        'mean = 1.0\nsd = 0.1\n[uncertainty.modulus]\nkind = "normal"\nmean = 1.0\n'
        "sd = -0.1\n[success]\nlevel = 0.9\n"
    )
    with pytest.raises(StudyError) as info:
        read_study(path)
    text = "\n".join(info.value.problems)
    for part in (
        "count = 0 is not allowed",
        "colour is not a known key",
        "worlds.per_scenario = 3 is not allowed: must be <= worlds.pool (2)",
        "planners.names = ['magic'] is not allowed",
        "uncertainty.stiffness is not a known key",
        "uncertainty.modulus.sd = -0.1 is not allowed: must be >= 0",
        "[success] is not a table of a planners study",
    ):
        assert part in text, (part, text)
    assert len(info.value.problems) == 7


def test_the_draws_are_the_serial_benchmarks_and_each_task_its_own(coarse: Path):
    spec = _spec(coarse, worlds={"pool": 4, "per_scenario": 2, "fraction": 0.3})
    tasks = expand(spec)
    rng = np.random.default_rng(5)  # the benchmark's order: the pool, then per scenario
    pool = [{k: float(rng.uniform(1.0 - 0.3, 1.0 + 0.3)) for k in PERTURBED} for _ in range(4)]
    for i in range(2):
        s = random_scenario(spec.scenario, rng, name=f"draw-{i}")
        chosen = rng.choice(4, size=2, replace=False)
        for t in tasks[2 * i : 2 * i + 2]:
            assert t.scenario == s and t.worlds == tuple(int(w) for w in chosen)
            assert [list(d.values()) for d in t.drawn] == [list(pool[w].values()) for w in chosen]
    assert [t.index for t in tasks] == list(range(4))
    assert expand(spec) == tasks  # the same study, the same tasks


def test_the_store_writes_each_task_once_and_refuses_what_is_not_its_own(
    coarse: Path, tmp_path: Path
):
    spec = _spec(coarse)
    store = StudyStore(tmp_path / "out", spec, 3, {})
    store.write(1, [{"task": 1, "error_mm": float("nan"), "clearance_mm": float("inf")}])
    (store.runs / ".part-000002.abcd.partial.parquet").write_bytes(b"half")  # a kill's leftover
    again = StudyStore(tmp_path / "out", spec, 3, {})
    assert again.done() == {1}
    assert not list(again.runs.glob(".*"))
    assert again.rows() == [{"task": 1, "error_mm": None, "clearance_mm": None}]  # no NaN
    other = _spec(coarse, seed=6)
    with pytest.raises(StudyError, match="holds the runs of another study"):
        StudyStore(tmp_path / "out", other, 3, {})
    StudyStore(tmp_path / "other", other, 3, {}).write(0, [{"task": 0}])
    os.replace(tmp_path / "other" / "runs" / "part-000000.parquet", again.part(0))
    with pytest.raises(StudyError, match=r"part-000000\.parquet is of another study"):
        again.done()
    (tmp_path / "loose").mkdir()
    (tmp_path / "loose" / "notes.txt").write_text("mine")
    with pytest.raises(StudyError, match=r"holds files but no study\.json"):
        StudyStore(tmp_path / "loose", spec, 3, {})


@pytest.mark.slow
def test_the_engine_on_a_localcluster_gives_the_serial_loops_runs(coarse: Path, tmp_path: Path):
    spec = _spec(coarse)
    serial = run_study(spec, tmp_path / "serial", scheduler="serial")
    engine = run_study(spec, tmp_path / "engine", workers=2)  # a real LocalCluster of 2
    assert engine.ran == serial.ran == 4 and len(serial.rows) == 4 * 4
    assert _outcomes(engine.rows) == _outcomes(serial.rows)
    assert {r["planner"] for r in serial.rows} == {"static", "dynamic"}
    resumed = run_study(spec, tmp_path / "engine", workers=2)
    assert resumed.ran == 0 and resumed.resumed == 4


@pytest.mark.slow
def test_200_draws_through_the_engine_are_the_serial_loops_per_draw(coarse: Path, tmp_path: Path):
    spec = study_from_dict(
        {"kind": "success", "count": 200, "seed": 2, "scenario": str(coarse),
         "worlds": {"fraction": 0.3}, "success": {"planner": "static"}}
    )  # fmt: skip
    run = run_study(spec, tmp_path / "engine", workers=2)
    plan = study_plan(spec)
    model = TissueModel.from_scenario(spec.scenario)
    est = success_probability(
        plan, spec.scenario, model, spec.uncertainty, 200, np.random.default_rng(2)
    )
    assert len(run.rows) == 200
    for row, o in zip(run.rows, est.outcomes, strict=True):
        drawn = {k[len("drawn_") :]: v for k, v in row.items() if k.startswith("drawn_")}
        assert drawn == o.drawn
        assert (row["error_mm"], row["clearance_mm"]) == (o.target_error_mm, o.clearance_mm)
        assert row["success"] == o.success and row["closest"] == (o.closest or "")
    assert 0 < est.successes < 200  # a case with both outcomes: the comparison can fail


@pytest.mark.slow
def test_a_worker_killed_mid_study_loses_no_run_and_repeats_none(coarse: Path, tmp_path: Path):
    from distributed import Client, LocalCluster

    spec = _spec(coarse, count=3)
    serial = run_study(spec, tmp_path / "serial", scheduler="serial")
    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": ":0"},
        ) as cluster,
        Client(cluster) as client,
    ):
        pids = list(client.run(os.getpid).values())
        killed = []

        def kill_one(done: int, total: int) -> None:
            if done == 2 and not killed:  # tasks are running on both workers
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        run = run_study(
            spec, tmp_path / "engine", scheduler=cluster.scheduler_address, progress=kill_one
        )
    assert killed
    parts = sorted(p.name for p in (tmp_path / "engine" / "runs").iterdir())
    assert parts == [f"part-{i:06d}.parquet" for i in range(6)]
    assert [r["task"] for r in run.rows] == [i for i in range(6) for _ in range(4)]
    assert _outcomes(run.rows) == _outcomes(serial.rows)


def _study_file(coarse: Path, folder: Path) -> Path:
    path = folder / "small.toml"
    path.write_text(
        f'kind = "planners"\nname = "small"\nscenario = "{coarse}"\ncount = 3\nseed = 5\n'
        '[planners]\nnames = ["static", "dynamic"]\n[worlds]\npool = 4\n'
    )
    return path


@pytest.mark.slow
def test_a_study_killed_mid_way_resumes_to_the_uninterrupted_table(coarse: Path, tmp_path: Path):
    study = _study_file(coarse, tmp_path)
    assert main(["study", str(study), "--serial", "--out", str(tmp_path / "whole")]) == 0
    env = {**os.environ, "NEEDLESTEER_PROGRESS_SECONDS": "0"}
    cmd = [sys.executable, "-m", "needlesteer.cli", "study", str(study), "--workers", "2",
           "--out", str(tmp_path / "cut")]  # fmt: skip
    with subprocess.Popen(
        cmd, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True
    ) as proc:
        assert proc.stderr is not None
        for line in proc.stderr:  # no clock: the study's own progress says when
            if "study: 2/6 tasks" in line:
                os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, at once
                break
    done = len(list((tmp_path / "cut" / "runs").glob("part-*.parquet")))
    assert 2 <= done < 6
    assert main(["study", str(study), "--workers", "2", "--out", str(tmp_path / "cut")]) == 0
    whole = (tmp_path / "whole" / "summary.md").read_text().split("\n\n")
    cut = (tmp_path / "cut" / "summary.md").read_text().split("\n\n")
    assert f"{6 - done} run now, {done} before" in cut[1]
    timing = [i for i, block in enumerate(whole) if "planning time" in block]
    assert [b for i, b in enumerate(cut[2:]) if i + 2 not in timing] == [
        b for i, b in enumerate(whole[2:]) if i + 2 not in timing
    ]  # every table the same but the planning times
    assert sorted(p.name for p in (tmp_path / "cut" / "runs").iterdir()) == [
        f"part-{i:06d}.parquet" for i in range(6)
    ]
    assert json.loads((tmp_path / "cut" / "study.json").read_text())["tasks"] == 6


def test_bad_study_input_is_one_line_and_exit_2(
    coarse: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    study = _study_file(coarse, tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text(study.read_text() + '[uncertainty.modulus]\nkind = "normal"\nmean = 1.0\n'
                   "sd = -0.2\nrelative = true\n")  # fmt: skip
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(study.read_text() + '[uncertainty.stiffness]\nkind = "uniform"\n'
                       "low = 0.9\nhigh = 1.1\n")  # fmt: skip
    cases = {
        "sd = -0.2 is not allowed: must be >= 0": ["study", str(bad)],
        "uncertainty.stiffness is not a known key": ["study", str(unknown)],
        "no Dask scheduler answered within 1 s": [
            "study", str(study), "--scheduler", "tcp://127.0.0.1:9", "--scheduler-timeout", "1",
            "--out", str(tmp_path / "nowhere"),
        ],
    }  # fmt: skip
    for expected, argv in cases.items():
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err
    other = study_from_dict({"kind": "success", "count": 1, "scenario": str(coarse)})
    StudyStore(tmp_path / "foreign", other, 1, {}).write(0, [{"task": 0}])
    mine = tmp_path / "mine"
    (mine / "runs").mkdir(parents=True)
    (mine / "study.json").write_text(
        json.dumps({"identity": read_study(study).identity, "name": "small", "tasks": 6})
    )
    os.replace(
        tmp_path / "foreign" / "runs" / "part-000000.parquet", mine / "runs" / "part-000000.parquet"
    )
    for out, expected in ((mine, "is of another study"), (tmp_path / "foreign", "another study")):
        assert main(["study", str(study), "--serial", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err


def test_the_shipped_example_study_is_a_valid_study():
    spec = read_study(Path(__file__).resolve().parents[1] / "examples" / "planners-study.toml")
    assert (spec.kind, spec.count, spec.tolerance_mm) == ("planners", 10, 1.0)
    assert len(expand(spec)) == 20


def test_the_planners_summary_pairs_each_planner_with_the_first_in_the_same_worlds():
    def rows(name: str, ok: list[bool]) -> list[dict]:
        return [{"planner": name, "where": "own model", "scenario": 0, "success": True,
                 "status": "reached", "error_mm": 0.1, "clearance_mm": 1.0,
                 "collision": False, "plan_seconds": 1.0}] + [
            {"planner": name, "where": "perturbed", "scenario": i // 2, "world": 5 + i % 2,
             "success": s,
             "status": "reached", "error_mm": 0.5, "clearance_mm": 1.0,
             "collision": False, "plan_seconds": 1.0}
            for i, s in enumerate(ok)
        ]  # fmt: skip

    ref = [True, True, False, False, True, False, True, True]
    other = [True, False, True, True, True, True, True, False]
    table = summary_tables("planners", rows("dynamic", ref) + rows("robust", other))
    line = next(x for x in table.splitlines() if x.startswith("| robust | 8 |"))
    # both 3 (runs 0, 4, 6); only robust 3 (2, 3, 5); only dynamic 2 (1, 7); neither 0;
    # exact McNemar: two-sided binomial of 3 in 5 at one half, P = 1
    assert line == "| robust | 8 | 3 | 3 | 2 | 0 | 1.000 |"
    lopsided = summary_tables("planners", rows("dynamic", [False] * 8) + rows("b", [True] * 8))
    assert "| b | 8 | 0 | 8 | 0 | 0 | 0.008 |" in lopsided  # 2 / 2^8
