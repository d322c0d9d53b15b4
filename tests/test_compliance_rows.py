"""The compliance's kept probe rows: the blocks they give, and their bits."""

from __future__ import annotations

import numpy as np
import pytest
from test_tissue_patches import _block

from needlesteer.tissue import compliance as compliance_module
from needlesteer.tissue.compliance import CHUNK, Compliance
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.probes import PointProbes


def _patches(model: TissueModel, n: int, y0: float = 3.0) -> PointProbes:
    d = model.dim
    centres = model.entry_mm + np.array([[0.1, y0 + 0.7 * k, 0.2][:d] for k in range(n)])
    return model.needle_loads.probes(centres, np.tile(np.eye(d)[1], (n, 1)), "shaft")


def _dense(model: TissueModel, a: PointProbes, b: PointProbes) -> np.ndarray:
    """``P_a K^-1 P_b^T`` from full columns of K^-1 (rows and columns x0, y0, (z0,), ...)."""
    d = model.dim
    cols = model.elastic.free_solve_columns(np.arange(model.elastic.n_dofs))
    Pa, Pb = a.csr().toarray(), b.csr().toarray()  # x of every point, then y (then z)
    order_a = np.arange(d * len(a)).reshape(d, -1).T.ravel()
    order_b = np.arange(d * len(b)).reshape(d, -1).T.ravel()
    return np.asarray((Pa @ cols @ Pb.T)[np.ix_(order_a, order_b)])


def test_the_blocks_from_kept_rows_are_the_products_of_the_probes_rows() -> None:
    model = _block(2)
    a, b = _patches(model, 3), _patches(model, 4, y0=4.1)
    markers = model.marker_points
    got = model.compliance.cross_points(a, b, markers)
    want = np.hstack([_dense(model, a, b), _dense(model, a, markers)])
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-14 * np.abs(want).max())
    np.testing.assert_allclose(
        model.compliance.self_block(a), _dense(model, a, a), rtol=1e-11, atol=1e-14
    )


def test_a_padded_probe_finds_its_rows_and_gives_the_same_bits() -> None:
    model = _block(2)
    a, b = _patches(model, 2), _patches(model, 3, y0=5.0)
    plain = model.compliance.cross_points(a, b)
    kept = len(model.compliance._kept.probes)
    wide = b.widened(b.weights.shape[1] + 7)
    np.testing.assert_array_equal(model.compliance.cross_points(a, wide), plain)
    assert len(model.compliance._kept.probes) == kept  # found, not weighed again


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_rows_widened_as_the_block_grows_are_the_bits_of_rows_weighed_at_once(dim: int) -> None:
    """Rows weighed on a small block and widened chunk by chunk as the block grows are the
    bits of the same rows weighed once on the grown block, and so are the blocks read
    from them: a cold and a warm run give the same plan."""
    model = _block(dim)
    a, b = _patches(model, 2), _patches(model, 3, y0=6.0)
    c = Compliance(model.elastic, model.marker_dofs)
    early = c.cross_points(a, b)
    rng = np.random.default_rng(0)
    for _ in range(4):  # the block grows by a few dofs at a time, across chunk borders
        c.ensure(rng.choice(model.elastic.n_dofs, size=CHUNK // 2 + 11, replace=False))
        c.cross_points(a, b)
    assert c.size > CHUNK + CHUNK // 2
    late = _patches(model, 2, y0=12.0)  # probes on dofs the block took in late

    def kept_rows() -> np.ndarray:
        rows = c._kept.rows(c, b)  # (first: it may grow the pool)
        return c._kept.pool[rows, : c.size].copy()

    blocks = c.cross_points(a, b), c.cross_points(late, b)  # late: the block grows again
    widened = kept_rows()
    c._kept = type(c._kept)(model.dim)  # the rows weighed again, at once
    np.testing.assert_array_equal(kept_rows(), widened)
    np.testing.assert_array_equal(c.cross_points(a, b), blocks[0])
    np.testing.assert_array_equal(c.cross_points(late, b), blocks[1])
    np.testing.assert_array_equal(blocks[0], early)  # the old columns kept their bits


def test_rows_dropped_past_the_budget_are_weighed_again_to_the_same_bits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    model = _block(2)
    a = _patches(model, 2)
    bs = [_patches(model, 3, y0=3.0 + 2.0 * k) for k in range(4)]
    c = model.compliance
    want = [c.cross_points(a, b) for b in bs]
    monkeypatch.setattr(compliance_module, "ROWS_BYTES", 2 * 3 * model.dim * c.size * 8)
    c._kept = type(c._kept)(model.dim)
    for b, w in zip(bs * 2, want * 2, strict=True):
        np.testing.assert_array_equal(c.cross_points(a, b), w)
        assert len(c._kept.probes) <= 6


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_a_load_of_point_forces_displaces_as_the_same_load_spread_on_its_dofs(dim: int) -> None:
    """The capture of new points reads the displacement of a load of point forces through
    the points' kept rows: the same, to rounding, as the load spread on its dofs, and the
    dofs it caches are the same batches."""
    from needlesteer.tissue.probes import PointLoad

    model = _block(dim)
    rng = np.random.default_rng(dim)
    pts, cut = _patches(model, 4), _patches(model, 1, y0=6.5)
    load = PointLoad(pts, rng.normal(size=(4, dim)), cut, rng.normal(size=dim))
    at = model.locate(
        model.entry_mm + np.array([[0.3, 2.0 + 0.9 * k, -0.2][:dim] for k in range(3)])
    )
    c = model.compliance
    got = c.load_displacement(at, load)
    dofs, values = load.on_dofs
    want = c.displacement(at, dofs, values)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14 * np.abs(want).max())
    dense = _dense(model, at, pts.concat(cut)) @ np.vstack([load.forces, load.extra_force]).ravel()
    np.testing.assert_allclose(got.ravel(), dense, rtol=1e-10, atol=1e-13 * np.abs(dense).max())
    assert abs(got).max() > 0
    # no cut: the points alone
    alone = c.load_displacement(at, PointLoad(pts, load.forces))
    np.testing.assert_allclose(
        alone,
        c.displacement(at, *pts.spread(load.forces)),
        rtol=1e-12,
        atol=1e-14 * np.abs(want).max(),
    )
