"""The compliance's history: a run gives the same bits whatever a cache holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_tissue_patches import _block

from needlesteer.cli import main
from needlesteer.tissue.compliance import Compliance


def _batches(n_dofs: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.choice(n_dofs, size=k, replace=False) for k in (9, 14, 5, 11)]


def _built(model: object, batches: list[np.ndarray]) -> Compliance:
    c = Compliance(model.elastic, np.zeros(0, dtype=np.int64))  # type: ignore[attr-defined]
    for b in batches:
        c.ensure(b)
    return c


def test_the_block_depends_on_the_order_its_dofs_joined_in() -> None:
    """Why a history is kept: the same dofs by another order are other bits (K^-1's
    computed columns are symmetric to rounding only), though the same numbers."""
    model = _block(2)
    b = _batches(model.elastic.n_dofs, 0)
    one, other = _built(model, b), _built(model, b[::-1])
    dofs = np.unique(np.concatenate(b))
    x, y = one.block(dofs, dofs), other.block(dofs, dofs)
    np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-14 * np.abs(x).max())
    assert np.any(x != y)
    assert one.history == (9, 14, 5, 11) and other.history == (11, 5, 14, 9)


def test_a_restored_block_is_replayed_while_the_run_asks_for_its_batches() -> None:
    model = _block(2)
    b = _batches(model.elastic.n_dofs, 1)
    saved = _built(model, b[:3])
    run = Compliance(model.elastic, np.zeros(0, dtype=np.int64))
    assert run.restore(*saved.export())
    assert run.size == 0  # every batch ahead, none revealed before it is asked for
    run.ensure(b[0])
    run.ensure(b[1])
    assert run.n_solves == 0 and run.history == saved.history[:2]
    run.ensure(b[3])  # not the saved third batch: the replay ends, the run computes
    assert run.n_solves == len(np.setdiff1d(b[3], np.concatenate(b[:2])))
    cold = _built(model, [b[0], b[1], b[3]])
    dofs = np.unique(np.concatenate([b[0], b[1], b[3]]))
    np.testing.assert_array_equal(run.block(dofs, dofs), cold.block(dofs, dofs))
    dofs_saved, _, history = run.export()  # the run's own history, the other one dropped
    assert tuple(history) == cold.history and len(dofs_saved) == cold.size


def test_a_block_of_another_history_is_not_taken() -> None:
    model = _block(2)
    b = _batches(model.elastic.n_dofs, 2)
    saved = _built(model, b)
    run = _built(model, [b[1]])  # began otherwise than the saved one
    before = run.export()
    assert not run.restore(*saved.export())
    for x, y in zip(before, run.export(), strict=True):
        np.testing.assert_array_equal(x, y)
    again = _built(model, b[:2])  # began as the saved one did: takes the rest
    assert again.restore(*saved.export())
    again.ensure(b[2])
    assert again.n_solves == sum(len(x) for x in b[:2])


def test_a_plan_is_the_same_file_whatever_ran_before_it_on_the_tissue(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A simulation of the same tissue left its columns in the cache, by its own
    history: the plan made after it is the plan made on an empty cache, to the byte."""
    from test_simulate_cli import _scenario

    scenario = str(_scenario(tmp_path))

    def plan(cache: str, out: str) -> bytes:
        argv = ["plan", scenario, "--cache", str(tmp_path / cache), "--no-figure"]
        assert main([*argv, "--out", str(tmp_path / out)]) == 0, capsys.readouterr().err
        return (tmp_path / out / "plan.json").read_bytes()

    alone = plan("empty", "alone")
    argv = ["simulate", scenario, "--bevel-deg", "0,180", "--lengths-mm", "20,15"]
    argv += ["--cache", str(tmp_path / "shared"), "--no-figure", "--out", str(tmp_path / "sim")]
    assert main(argv) == 0, capsys.readouterr().err
    assert list((tmp_path / "shared").glob("compliance-*.npz"))
    assert plan("shared", "after") == alone
    assert plan("shared", "again") == alone  # and from the plan's own entry


def test_a_replayed_model_is_saved_elsewhere_and_not_rewritten_where_it_came_from(
    tmp_path: Path,
) -> None:
    from test_tissue_model import _insert, _model

    first = _model()
    _insert(first, 10.0)
    first.save(tmp_path / "a")
    (entry,) = (tmp_path / "a").glob("compliance-*.npz")
    written = entry.stat().st_mtime_ns
    again = _model()
    built = again.compliance.n_solves  # the columns its build solved, before the load
    assert again.load(tmp_path / "a")
    _insert(again, 10.0)  # a pure replay
    assert again.compliance.n_solves == built
    again.save(tmp_path / "a")  # the same entry: left as it is
    assert entry.stat().st_mtime_ns == written
    again.save(tmp_path / "b")  # another folder: written there
    (copy,) = (tmp_path / "b").glob("compliance-*.npz")
    assert copy.read_bytes() == entry.read_bytes()
