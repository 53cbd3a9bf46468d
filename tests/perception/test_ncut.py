"""Shi-Malik normalized cut: eigenproblem, threshold search, recursion, guided segmentation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from servo_app.perception.cold_regions import BlockAreas, RegionParams, frame_cue
from servo_app.perception.colour_model import TargetColour
from servo_app.perception.ncut import (
    NcutParams,
    best_threshold,
    grid_graph,
    partition_vectors,
    recursive_ncut,
)
from servo_app.perception.segment import (
    SegmentParams,
    _split_disconnected,
    depth_components,
    segment,
    spatial_extent,
)
from tests.fakes.perception_synth import box_pose, distractor_beside, render_frame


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


def _assert_generalized_eigenvectors(g, y: np.ndarray, rtol: float) -> None:
    W = g.W.toarray()
    D = np.diag(W.sum(axis=1))
    for col in y.T:
        lam = col @ (D - W) @ col / (col @ D @ col)
        np.testing.assert_allclose((D - W) @ col, lam * D @ col, atol=rtol * np.abs(D @ col).max())


def test_wide_band_graph_is_reordered_and_matches_the_dense_solution() -> None:
    """A wide, flat grid in raster order has a wide band: the solver reorders it (RCM), same eigenvectors."""
    rng = np.random.default_rng(3)
    f = rng.normal(0.0, 0.05, (9, 130, 4)).astype(np.float32)
    f[:, :35] += 0.6  # a vertical stripe at one end, weakly connected to the rest
    g, _ = grid_graph(f, np.ones(f.shape[:2], bool), NcutParams())
    assert (g.j - g.i).max() > 300  # the band of the raster order
    y = partition_vectors(g, 2, tol=1e-9)
    assert y is not None
    _assert_generalized_eigenvectors(g, y, 1e-6)
    W = g.W.toarray()
    d = W.sum(axis=1)
    L = np.diag(d) - W
    dm = 1.0 / np.sqrt(d)
    lam, v = np.linalg.eigh(dm[:, None] * L * dm[None, :])
    ref = v[:, 1] * dm  # the dense Fiedler vector
    c = abs(ref @ (d * y[:, 0])) / np.sqrt((ref @ (d * ref)) * (y[:, 0] @ (d * y[:, 0])))
    assert c > 1 - 1e-6 and lam[2] - lam[1] > 1e-3


def test_grid_graph_weights_are_the_affinity_of_eq_11() -> None:
    rng = np.random.default_rng(4)
    f = rng.normal(0.0, 0.5, (7, 9, 4)).astype(np.float32)
    nodes = rng.random((7, 9)) < 0.8
    params = NcutParams(radius=2, sigma_feature=0.7, sigma_space=2.0)
    g, idx = grid_graph(f, nodes, params)
    assert g.n == nodes.sum() and np.all(g.i < g.j)
    got = {(int(a), int(b)): float(w) for a, b, w in zip(g.i, g.j, g.w, strict=True)}
    want = {}
    ys, xs = np.nonzero(nodes)
    for a in range(len(ys)):
        for b in range(a + 1, len(ys)):
            dy, dx = ys[b] - ys[a], xs[b] - xs[a]
            if dx * dx + dy * dy <= params.radius**2:
                fa, fb = f[ys[a], xs[a]].astype(float), f[ys[b], xs[b]].astype(float)
                want[(idx[ys[a], xs[a]], idx[ys[b], xs[b]])] = np.exp(
                    -np.sum((fa - fb) ** 2) / params.sigma_feature**2
                    - (dx * dx + dy * dy) / params.sigma_space**2
                )
    assert set(got) == set(want)
    assert all(abs(got[k] - want[k]) < 1e-9 for k in want)
    np.testing.assert_allclose(g.degree, g.W.toarray().sum(axis=1))


def test_leaves_are_split_into_depth_connected_regions() -> None:
    rng = np.random.default_rng(6)
    for _ in range(20):
        gh, gw = rng.integers(1, 12, 2)
        labels = rng.integers(-1, 3, (gh, gw))
        jh = rng.exponential(0.02, (gh, gw - 1))
        jv = rng.exponential(0.02, (gh - 1, gw))
        out = _split_disconnected(labels, jh, jv, 0.02)
        assert np.array_equal(out < 0, labels < 0)
        # brute force: flood fill over 4-neighbours of the same label without a depth break
        ref = np.full(labels.shape, -1)
        k = 0
        for y0, x0 in zip(*np.nonzero(labels >= 0), strict=True):
            if ref[y0, x0] >= 0:
                continue
            stack = [(y0, x0)]
            ref[y0, x0] = k
            while stack:
                y, x = stack.pop()
                for ny, nx, jump in (
                    (y, x + 1, jh[y, x] if x + 1 < gw else np.inf),
                    (y, x - 1, jh[y, x - 1] if x > 0 else np.inf),
                    (y + 1, x, jv[y, x] if y + 1 < gh else np.inf),
                    (y - 1, x, jv[y - 1, x] if y > 0 else np.inf),
                ):
                    if jump < 0.02 and ref[ny, nx] < 0 and labels[ny, nx] == labels[y, x]:
                        ref[ny, nx] = k
                        stack.append((ny, nx))
            k += 1
        valid = labels >= 0
        pairs = set(zip(out[valid].tolist(), ref[valid].tolist(), strict=True))
        assert len(pairs) == len({a for a, _ in pairs}) == len({b for _, b in pairs}) == k


def test_depth_components_split_a_mask_at_depth_steps() -> None:
    mask = np.zeros((30, 40), bool)
    mask[5:25, 5:35] = True
    depth = np.full(mask.shape, 0.40, np.float32)
    depth[:, 22:] = 0.45  # a 5 cm step: a nearer and a farther piece
    depth[10, 10] = depth[12, 30] = np.nan  # no depth: joins the piece around it
    depth[0, 0] = np.inf
    pieces = depth_components(mask, depth, 0.02, 10)
    assert len(pieces) == 2
    big, small = pieces
    assert big[10, 10] and big[5:25, 5:22].all() and not big[:, 22:].any()
    assert small[12, 30] and small[5:25, 22:35].all() and not small[:, :22].any()
    assert not (big | small)[~mask].any()
    assert depth_components(mask, depth, 0.1, 10)[0].sum() == mask.sum()  # no step at 10 cm
    kept = depth_components(mask, depth, 0.02, 300)  # 339 and 259 px with depth: the small one goes
    assert len(kept) == 1 and np.array_equal(kept[0], big)


def test_spatial_extent_is_the_trimmed_spread_along_the_principal_axes() -> None:
    rng = np.random.default_rng(7)
    p = rng.normal(0.0, 1.0, (400, 3)) * [0.03, 0.01, 0.002]
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    p = p @ R.T + [0.1, -0.2, 0.5]
    q = p - p.mean(axis=0)
    proj = q @ np.linalg.svd(q, full_matrices=False)[2].T
    lo, hi = np.percentile(proj, [5.0, 95.0], axis=0)
    assert abs(spatial_extent(p) - np.max(hi - lo)) < 1e-12
    assert spatial_extent(np.vstack([p, [[np.nan, 0.0, 0.0]]])) == spatial_extent(p)
    assert spatial_extent(p[:2]) == 0.0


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
    size = (0.08, 0.05, 0.04)
    cue, _, _ = frame_cue(
        frame.color,
        frame.depth,
        frame.intrinsics,
        TargetColour((235, 110, 170)),
        BlockAreas.of(size),
        RegionParams(),
        (0.1, 1.5),
    )
    seg = segment(
        frame.color,
        frame.depth,
        frame.intrinsics,
        cue,
        size,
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
