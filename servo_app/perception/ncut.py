"""Shi-Malik normalized cut on a coarse grid of cells (paper 000, section 3.1).

Graph: one node per grid cell with valid depth, edges to the cells within
``radius`` cells, weights (Shi & Malik 2000, eq. 11)::

    w_ij = exp(-||F_i - F_j||^2 / σ_F^2) · exp(-||X_i - X_j||^2 / σ_X^2)

where F is the mean eq.-5 feature of the cell (colour scaled by 3/(σR+σG+σB),
depth by λ/σz) and X its grid position. A 2-way cut solves the generalized
eigenproblem ``(D - W) y = λ D y`` through the equivalent symmetric one,
``D^-1/2 W D^-1/2 v = (1 - λ) v``, ``y = D^-1/2 v`` (ARPACK via
``scipy.sparse.linalg.eigsh``), then searches the splitting threshold that
minimises the Ncut below on the Fiedler vector (second-smallest λ) and, as
Shi & Malik suggest for robustness, on the next few eigenvectors too::

    Ncut(A, B) = cut(A, B) / assoc(A, V) + cut(A, B) / assoc(B, V)

and recurses on each side while the best Ncut stays below ``max_ncut``
(and the caller's ``should_split`` predicate agrees). A segment whose graph is
disconnected (no edge heavier than ``min_weight``) is split into its connected
components directly: that is the exact Ncut = 0 partition, found without an
eigen-solve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, eigsh


@dataclass(frozen=True)
class NcutParams:
    """Graph and recursion parameters (features in eq.-5 units, distances in cells)."""

    sigma_feature: float = 0.6
    sigma_space: float = 3.0
    radius: int = 3
    max_ncut: float = 0.25
    min_nodes: int = 6
    max_segments: int = 12
    n_thresholds: int = 32
    n_vectors: int = 2
    min_weight: float = 1e-6
    eig_tol: float = 1e-2


@dataclass(frozen=True)
class Graph:
    """Sparse symmetric affinity matrix ``W`` (N x N) and its edge list (i < j)."""

    W: sp.csr_matrix
    i: np.ndarray
    j: np.ndarray
    w: np.ndarray

    @property
    def n(self) -> int:
        return self.W.shape[0]


def grid_graph(feat: np.ndarray, node_mask: np.ndarray, params: NcutParams) -> tuple[Graph, np.ndarray]:
    """Affinity graph over the cells where ``node_mask`` is True.

    Args:
        feat: (gh, gw, C) cell features (finite where ``node_mask``).
        node_mask: (gh, gw) bool, which cells are nodes.
    Returns:
        (graph, node_index) where ``node_index`` is (gh, gw) int, -1 for non-nodes.
    """
    gh, gw = node_mask.shape
    node_index = np.full((gh, gw), -1, dtype=np.int64)
    n = int(node_mask.sum())
    node_index[node_mask] = np.arange(n)
    r = params.radius
    ii, jj, ww = [], [], []
    inv_f = 1.0 / params.sigma_feature**2
    inv_x = 1.0 / params.sigma_space**2
    for dy in range(0, r + 1):
        for dx in range(-r, r + 1):
            if (dy == 0 and dx <= 0) or dx * dx + dy * dy > r * r:
                continue
            ys_a = slice(0, gh - dy)
            ys_b = slice(dy, gh)
            xs_a = slice(max(0, -dx), gw - max(0, dx))
            xs_b = slice(max(0, dx), gw - max(0, -dx))
            a = node_index[ys_a, xs_a]
            b = node_index[ys_b, xs_b]
            ok = (a >= 0) & (b >= 0)
            if not np.any(ok):
                continue
            fa = feat[ys_a, xs_a][ok]
            fb = feat[ys_b, xs_b][ok]
            d2 = np.sum((fa - fb) ** 2, axis=-1)
            w = np.exp(-d2 * inv_f - (dx * dx + dy * dy) * inv_x)
            ii.append(a[ok])
            jj.append(b[ok])
            ww.append(w)
    if ii:
        i = np.concatenate(ii)
        j = np.concatenate(jj)
        w = np.concatenate(ww).astype(np.float64)
    else:
        i = j = np.zeros(0, dtype=np.int64)
        w = np.zeros(0)
    W = sp.coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)
    )
    return Graph(W.tocsr(), i, j, w), node_index


def subgraph(g: Graph, nodes: np.ndarray) -> Graph:
    """The graph induced by ``nodes`` (sorted global indices), re-indexed 0..len-1."""
    remap = np.full(g.n, -1, dtype=np.int64)
    remap[nodes] = np.arange(len(nodes))
    a, b = remap[g.i], remap[g.j]
    keep = (a >= 0) & (b >= 0)
    a, b, w = a[keep], b[keep], g.w[keep]
    m = len(nodes)
    W = sp.coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(m, m)
    )
    return Graph(W.tocsr(), a, b, w)


def partition_vectors(
    g: Graph, n_vectors: int = 2, tol: float = 1e-2, hint: np.ndarray | None = None
) -> np.ndarray | None:
    """Generalized eigenvectors y of ``(D - W) y = λ D y`` for the ``n_vectors`` smallest λ > 0.

    Solved as the largest eigenpairs of ``D^-1/2 W D^-1/2`` (ARPACK, ``eigsh``);
    column 0 is the Fiedler vector (second-smallest λ), the next columns the
    following ones. ``hint`` (per node, e.g. 1 where the target is expected)
    only seeds the Lanczos start vector ``D^1/2 (0.5 + hint)``: it speeds up
    convergence, the eigenvectors do not depend on it. Returns (N, m) or None if
    the eigen-solver fails (then the caller keeps the segment whole).
    """
    n = g.n
    if n <= 3:
        return None
    d = np.maximum(np.asarray(g.W.sum(axis=1)).ravel(), 1e-12)
    dm = 1.0 / np.sqrt(d)
    W = g.W.tocsr()
    rows = np.repeat(np.arange(n), np.diff(W.indptr))
    A = sp.csr_matrix((W.data * dm[rows] * dm[W.indices], W.indices, W.indptr), shape=W.shape)
    k = min(n_vectors + 1, n - 1)
    if n < 64:  # dense is faster and exact for tiny graphs
        vecs = np.linalg.eigh(A.toarray())[1][:, -k:]
    else:
        if hint is not None and np.ptp(hint) > 0:
            v0 = np.sqrt(d) * (0.5 + hint)
        else:
            v0 = np.random.default_rng(n).standard_normal(n)  # deterministic start
        try:
            _, vecs = eigsh(
                A, k=k, which="LA", tol=tol, v0=v0, ncv=min(n, max(2 * k + 1, 10)), maxiter=max(300, 10 * n)
            )
        except (ArpackNoConvergence, ArpackError):
            return None
    # The trivial solution (λ = 0 of the Laplacian) is exactly u0 = D^1/2 1. When the
    # graph is (nearly) disconnected its eigenvalue is degenerate and ARPACK returns an
    # arbitrary basis of the cluster, so u0 is projected out and the Ritz vectors of
    # the remaining subspace are taken (Rayleigh-Ritz), best first.
    u0 = np.sqrt(d)
    u0 /= np.linalg.norm(u0)
    P = vecs - np.outer(u0, u0 @ vecs)
    U, sv, _ = np.linalg.svd(P, full_matrices=False)
    Q = U[:, sv > 1e-3]  # the vectors are orthonormal: sv ~ 0 only for (almost) pure u0
    if Q.shape[1] == 0:
        return None
    theta, Z = np.linalg.eigh(Q.T @ (A @ Q))
    V = Q @ Z[:, np.argsort(theta)[::-1]]
    y = V[:, : max(1, min(n_vectors, V.shape[1]))] * dm[:, None]
    return y if np.all(np.isfinite(y)) else None


def best_threshold(g: Graph, y: np.ndarray, n_thresholds: int) -> tuple[np.ndarray, float]:
    """Split ``y > t`` minimising Ncut over ``n_thresholds`` candidate t; (mask, Ncut value).

    Half the candidates are quantiles of y, half evenly spaced between its min and max.

    ``y`` may be (N,) or (N, m): then every column is searched and the best split
    over all of them is returned.
    """
    d = np.asarray(g.W.sum(axis=1)).ravel()
    total = d.sum()
    Y = y.reshape(len(y), -1)
    half = max(n_thresholds // 2, 1)
    qs = np.linspace(0.0, 1.0, half + 2)[1:-1]
    best_t, best_col, best = 0.0, 0, np.inf
    for c, col in enumerate(Y.T):
        # candidates: quantiles (balanced splits) and evenly spaced values (Shi & Malik;
        # they fall in the gaps of a piecewise-constant y, e.g. a disconnected segment)
        lo, hi = float(col.min()), float(col.max())
        ts = np.unique(np.concatenate([np.quantile(col, qs), np.linspace(lo, hi, half + 2)[1:-1]]))
        T = len(ts)
        # node i is on side A (y > t_k) for all k < rank_i; edge (i, j) is cut for lo <= k < hi
        rank = np.searchsorted(ts, col, side="left")
        assoc_a = total - np.cumsum(np.bincount(rank, weights=d, minlength=T + 1))[:T]
        lo = np.minimum(rank[g.i], rank[g.j])
        hi = np.maximum(rank[g.i], rank[g.j])
        cut = np.cumsum(
            np.bincount(lo, weights=g.w, minlength=T + 1) - np.bincount(hi, weights=g.w, minlength=T + 1)
        )[:T]
        assoc_b = total - assoc_a
        with np.errstate(divide="ignore", invalid="ignore"):
            ncut = cut / assoc_a + cut / assoc_b
        ncut = np.where((assoc_a > 0) & (assoc_b > 0), ncut, np.inf)
        k = int(np.argmin(ncut))
        if ncut[k] < best:
            best, best_t, best_col = float(ncut[k]), float(ts[k]), c
    return Y[:, best_col] > best_t, best


def bipartition(
    g: Graph, params: NcutParams, hint: np.ndarray | None = None
) -> tuple[np.ndarray, float] | None:
    """One Shi-Malik 2-way cut: (bool side per node, Ncut value), or None if not splittable."""
    if g.n < 2 * params.min_nodes:
        return None
    y = partition_vectors(g, params.n_vectors, params.eig_tol, hint)
    if y is None:
        return None
    return best_threshold(g, y, params.n_thresholds)


def _components(g: Graph, min_weight: float) -> list[np.ndarray]:
    """Node index arrays of the connected components of ``g`` (edges of weight > ``min_weight``)."""
    keep = g.w > min_weight
    m = g.n
    A = sp.coo_matrix((np.ones(int(keep.sum())), (g.i[keep], g.j[keep])), shape=(m, m))
    n, lab = connected_components(A, directed=False)
    if n == 1:
        return [np.arange(m)]
    return [np.flatnonzero(lab == k) for k in range(n)]


def recursive_ncut(
    g: Graph,
    params: NcutParams,
    should_split: Callable[[np.ndarray], bool] | None = None,
    hint: np.ndarray | None = None,
) -> tuple[np.ndarray, list[float]]:
    """Recursive 2-way normalized cuts.

    Args:
        g: the affinity graph.
        params: stopping rules (``max_ncut``, ``min_nodes``, ``max_segments``).
        should_split: optional predicate on a segment's node indices; segments for
            which it returns False are kept whole (e.g. pure background).
    Returns:
        (labels per node 0..K-1, the Ncut value of every accepted cut).
    """
    labels = np.zeros(g.n, dtype=np.int64)
    if g.n == 0:
        return labels, []
    queue = [np.arange(g.n)]
    leaves: list[np.ndarray] = []
    cuts: list[float] = []
    while queue:
        nodes = queue.pop(0)
        if len(leaves) + len(queue) + 1 >= params.max_segments or (
            should_split is not None and not should_split(nodes)
        ):
            leaves.append(nodes)
            continue
        sub = g if len(nodes) == g.n else subgraph(g, nodes)
        parts = _components(sub, params.min_weight)
        if len(parts) > 1:  # disconnected pieces: a cut of Ncut = 0, no eigen-solve needed
            cuts.append(0.0)
            queue.extend(nodes[p] for p in parts)
            continue
        res = bipartition(sub, params, None if hint is None else hint[nodes])
        if res is None or res[1] > params.max_ncut:
            leaves.append(nodes)
            continue
        side, value = res
        cuts.append(value)
        queue.extend([nodes[side], nodes[~side]])
    for k, nodes in enumerate(leaves):
        labels[nodes] = k
    return labels, cuts
