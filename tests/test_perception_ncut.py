"""Shi-Malik normalized cut: eigenproblem, threshold search, recursion, guided segmentation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from servo_app.perception.ncut import (
    NcutParams,
    best_threshold,
    grid_graph,
    partition_vectors,
    recursive_ncut,
)
from servo_app.perception.segment import ColorModel, SegmentParams, segment
from tests.perception_synth import box_pose, distractor_beside, render_frame


def _blobs(rng: np.random.Generator, shape=(20, 26)) -> tuple[np.ndarray, np.ndarray]:
    """Features of a rectangle (+3) on a background, with noise; and its truth mask."""
    f = rng.normal(0.0, 0.05, (*shape, 4)).astype(np.float32)
    truth = np.zeros(shape, bool)
    truth[5:13, 6:16] = True
    f[truth] += 3.0
    return f, truth


def _ncut_value(W: sp.csr_matrix, side: np.ndarray) -> float:
    d = np.asarray(W.sum(axis=1)).ravel()
    cut = W[side][:, ~side].sum()
    return float(cut / d[side].sum() + cut / d[~side].sum())


def test_partition_vectors_solve_the_generalized_eigenproblem() -> None:
    rng = np.random.default_rng(0)
    f, _ = _blobs(rng)
    g, _ = grid_graph(f, np.ones(f.shape[:2], bool), NcutParams())
    y = partition_vectors(g, 2, tol=1e-8)
    assert y is not None and y.shape == (g.n, 2)
    W = g.W.toarray()
    D = np.diag(W.sum(axis=1))
    for col in y.T:
        lam = col @ (D - W) @ col / (col @ D @ col)  # Rayleigh quotient
        np.testing.assert_allclose((D - W) @ col, lam * D @ col, atol=1e-6 * np.abs(D @ col).max())
        assert abs(col @ D @ np.ones(g.n)) < 1e-6 * np.linalg.norm(D @ col) * np.sqrt(
            g.n
        )  # D-orthogonal to 1


def test_threshold_search_is_the_brute_force_minimum_and_finds_the_rectangle() -> None:
    rng = np.random.default_rng(1)
    f, truth = _blobs(rng)
    g, idx = grid_graph(f, np.ones(f.shape[:2], bool), NcutParams())
    y = partition_vectors(g, 1)
    side, value = best_threshold(g, y[:, 0], 32)
    assert value == np.float64(value) and abs(value - _ncut_value(g.W, side)) < 1e-9
    q, lin = (
        np.quantile(y[:, 0], np.linspace(0, 1, 18)[1:-1]),
        np.linspace(y[:, 0].min(), y[:, 0].max(), 18)[1:-1],
    )
    ts = np.unique(np.concatenate([q, lin]))
    brute = min(_ncut_value(g.W, y[:, 0] > t) for t in ts if 0 < (y[:, 0] > t).sum() < g.n)
    assert value <= brute + 1e-12
    found = side[idx[truth]]
    assert found.all() or (~found).all()  # the rectangle is on one side
    assert np.count_nonzero(side) in (truth.sum(), truth.size - truth.sum())


@pytest.mark.parametrize("contrast", [0.6, 3.0])
def test_recursive_cut_separates_three_regions_and_stops(contrast) -> None:
    """Weak edges: two eigen-cuts; strong edges (graph disconnected): one exact Ncut = 0 split."""
    rng = np.random.default_rng(2)
    f, truth = _blobs(rng)
    f[truth] += contrast - 3.0
    second = np.zeros_like(truth)
    second[14:19, 18:25] = True
    f[second, 3] += 2 * contrast  # same colour, other depth
    g, idx = grid_graph(f, np.ones(truth.shape, bool), NcutParams(min_nodes=4))
    labels, cuts = recursive_ncut(g, NcutParams(min_nodes=4, max_ncut=0.05))
    lab = labels[idx]
    if contrast < 1:
        assert len(cuts) >= 2 and all(0 < c < 0.05 for c in cuts)
    else:
        assert cuts == [0.0]
    regions = (truth, second, ~(truth | second))
    for region in regions:
        _, counts = np.unique(lab[region], return_counts=True)
        assert counts.max() / region.sum() > 0.95  # each region is (almost) one leaf
    assert len({np.bincount(lab[r]).argmax() for r in regions}) == 3


def test_guided_segmentation_separates_similar_colour_objects_at_other_depths() -> None:
    """The block and a same-colour plate 6 cm above the table: two candidates, the block's mask is right."""
    T = box_pose(0.42, (0.0, 0.0), 0.4, (0.2, -0.1))
    plate = distractor_beside(T, (0.08, 0.06, 0.012), (240, 120, 175), (0.12, 0.0), lift=0.06)
    frame, truth = render_frame(T, distractors=(plate,), seed=3)
    seg = segment(
        frame.color,
        frame.depth,
        frame.intrinsics,
        ColorModel((235, 110, 170)),
        (0.08, 0.05, 0.04),
        12,
        SegmentParams(),
    )
    assert seg.n_cuts >= 1 and len(seg.candidates) == 2
    cells = [c.cells for c in seg.candidates]
    c = seg.grid.cell
    truth_cells = (
        truth[: seg.grid.shape[0] * c, : seg.grid.shape[1] * c]
        .reshape(seg.grid.shape[0], c, seg.grid.shape[1], c)
        .mean(axis=(1, 3))
        > 0.5
    )
    overlaps = [np.count_nonzero(m & truth_cells) / np.count_nonzero(m | truth_cells) for m in cells]
    assert max(overlaps) > 0.7 and min(overlaps) < 0.05
