"""Shi-Malik normalized cut on a coarse grid of cells (paper 000, section 3.1).

Graph: one node per grid cell with valid depth, edges to the cells within
``radius`` cells, weights (Shi & Malik 2000, eq. 11)::

    w_ij = exp(-||F_i - F_j||^2 / σ_F^2) · exp(-||X_i - X_j||^2 / σ_X^2)

where F is the mean eq.-5 feature of the cell (colour scaled by 3/(σR+σG+σB),
depth by λ/σz) and X its grid position. A 2-way cut solves the generalized
eigenproblem ``(D - W) y = λ D y`` through the equivalent symmetric one,
``D^-1/2 W D^-1/2 v = (1 - λ) v``, ``y = D^-1/2 v`` (dense LAPACK for tiny
graphs, else block inverse iteration on the shifted normalized Laplacian with a
banded Cholesky factor, see ``partition_vectors``), then searches the splitting
threshold that minimises the Ncut below on the Fiedler vector (second-smallest
λ) and, as Shi & Malik suggest for robustness, on the next few eigenvectors too::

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
from functools import cached_property

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, reverse_cuthill_mckee

from servo_app.perception.fast_arrays import nonzero_yx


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
    """Symmetric affinity graph on ``n`` nodes as its edge list (``i < j``, weight ``w``).

    ``W`` (the sparse N x N matrix) and ``degree`` are computed on first use.
    """

    i: np.ndarray
    j: np.ndarray
    w: np.ndarray
    n: int

    @cached_property
    def W(self) -> sp.csr_matrix:
        """Sparse symmetric affinity matrix (both triangles)."""
        i, j, w = self.i, self.j, self.w
        return sp.csr_matrix(
            (np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(self.n, self.n)
        )

    @cached_property
    def degree(self) -> np.ndarray:
        """d_i = sum_j w_ij (float64, N)."""
        return np.bincount(self.i, self.w, self.n) + np.bincount(self.j, self.w, self.n)


def _offsets(radius: int) -> np.ndarray:
    """(M, 2) (dy, dx) of the neighbours within ``radius`` that follow a cell in raster order."""
    r = radius
    return np.array(
        [
            (dy, dx)
            for dy in range(0, r + 1)
            for dx in range(-r, r + 1)
            if not (dy == 0 and dx <= 0) and dx * dx + dy * dy <= r * r
        ],
        dtype=np.int64,
    ).reshape(-1, 2)


def grid_graph(feat: np.ndarray, node_mask: np.ndarray, params: NcutParams) -> tuple[Graph, np.ndarray]:
    """Affinity graph over the cells where ``node_mask`` is True.

    Nodes are numbered in raster order of ``node_mask``; edges are sorted by
    their first node.

    Args:
        feat: (gh, gw, C) cell features (finite where ``node_mask``).
        node_mask: (gh, gw) bool, which cells are nodes.
    Returns:
        (graph, node_index) where ``node_index`` is (gh, gw) int, -1 for non-nodes.
    """
    gh, gw = node_mask.shape
    r = params.radius
    ys, xs = nonzero_yx(node_mask)
    n = len(ys)
    padded = np.full((gh + r, gw + 2 * r), -1, dtype=np.int64)  # neighbours lie below or to the right
    padded[:gh, r : r + gw][node_mask] = np.arange(n)
    node_index = padded[:gh, r : r + gw]
    offs = _offsets(r)
    nb = padded[ys[:, None] + offs[None, :, 0], xs[:, None] + r + offs[None, :, 1]]  # (n, M)
    ok = nb >= 0
    i = np.broadcast_to(np.arange(n)[:, None], nb.shape)[ok]
    j = nb[ok]
    f = feat[ys, xs].astype(np.float64)
    d2 = np.sum((f[i] - f[j]) ** 2, axis=1)
    s2 = np.broadcast_to(np.sum(offs**2, axis=1)[None, :], nb.shape)[ok]
    w = np.exp(-d2 / params.sigma_feature**2 - s2 / params.sigma_space**2)
    return Graph(i, j, w, n), node_index


def subgraph(g: Graph, nodes: np.ndarray) -> Graph:
    """The graph induced by ``nodes`` (sorted global indices), re-indexed 0..len-1."""
    remap = np.full(g.n, -1, dtype=np.int64)
    remap[nodes] = np.arange(len(nodes))
    a, b = remap[g.i], remap[g.j]
    keep = (a >= 0) & (b >= 0)
    return Graph(a[keep], b[keep], g.w[keep], len(nodes))


#: Graphs smaller than this are solved densely (exact, and faster than any iteration).
_DENSE_NODES = 64
#: Shift of the normalized Laplacian in the inverse iteration: L + eps I is positive definite.
_SHIFT = 1e-3


def _laplacian_banded(n: int, i: np.ndarray, j: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper banded storage of ``(1 + eps) I - A`` (A = D^-1/2 W D^-1/2 from its edges ``a``), and the order.

    The nodes are reordered by reverse Cuthill-McKee when that narrows the band
    (grid graphs in raster order are already nearly optimal). Returns (ab, perm):
    ``ab[b + r - c, c]`` holds entry (r, c), r <= c, of the permuted matrix.
    """
    perm = np.arange(n)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    b = int((hi - lo).max()) if len(lo) else 0
    if b * b * n > 4_000_000:  # a wide band: try to narrow it
        A = sp.csr_matrix((np.ones(len(i)), (lo, hi)), shape=(n, n))
        p = np.asarray(reverse_cuthill_mckee(A + A.T, symmetric_mode=True), dtype=np.int64)
        inv = np.empty(n, dtype=np.int64)
        inv[p] = np.arange(n)
        pi, pj = inv[i], inv[j]
        plo, phi = np.minimum(pi, pj), np.maximum(pi, pj)
        pb = int((phi - plo).max())
        if pb < b:
            perm, lo, hi, b = p, plo, phi, pb
    ab = np.bincount((b + lo - hi) * n + hi, weights=-a, minlength=(b + 1) * n).reshape(b + 1, n)
    ab[b] += 1.0 + _SHIFT
    return ab, perm


def _upper_csr(n: int, i: np.ndarray, j: np.ndarray, data: np.ndarray) -> sp.csr_matrix:
    """CSR matrix with ``data`` at (i, j), built directly (rows sorted first if they are not)."""
    if len(i) > 1 and np.any(i[1:] < i[:-1]):
        o = np.argsort(i, kind="stable")
        i, j, data = i[o], j[o], data[o]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(i, minlength=n), out=indptr[1:])
    return sp.csr_matrix((data, j, indptr), shape=(n, n))


def _sym_matmul(U: sp.csr_matrix, X: np.ndarray) -> np.ndarray:
    """``(U + U^T) @ X`` for the strictly upper-triangular half ``U`` of a symmetric matrix."""
    return U @ X + U.T @ X


_GEQRF, _ORGQR = sla.lapack.get_lapack_funcs(("geqrf", "orgqr"), (np.zeros((2, 2)),))


def _orth(X: np.ndarray) -> np.ndarray:
    """Orthonormal basis (thin Q of the QR factorisation) of the columns of float64 ``X`` (N >= m)."""
    qr, tau, _, _ = _GEQRF(X)
    q, _, _ = _ORGQR(qr, tau)
    return q


def _inverse_iteration(
    n: int,
    i: np.ndarray,
    j: np.ndarray,
    a: np.ndarray,
    u0: np.ndarray,
    X: np.ndarray,
    tol: float,
    wanted: int,
    min_iter: int = 3,
    max_iter: int = 60,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Largest eigenpairs of A = D^-1/2 W D^-1/2 orthogonal to ``u0`` (block inverse iteration).

    Iterates ``X <- (L + eps I)^-1 X`` with the normalized Laplacian L = I - A
    factorised once (banded Cholesky), deflating the known trivial eigenvector
    ``u0`` every step, then Rayleigh-Ritz. Stops when the Ritz residuals of the
    first ``wanted`` columns (the others are guards that speed up convergence)
    are below ``tol``, after at least ``min_iter`` steps. Returns (Ritz values
    descending, Ritz vectors) or None.
    """
    ab, perm = _laplacian_banded(n, i, j, a)
    try:
        chol = sla.cholesky_banded(ab, lower=False, overwrite_ab=True, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return None
    U = _upper_csr(n, i, j, a)
    identity = bool(np.all(perm == np.arange(n)))
    Xp = X if identity else X[perm]
    u0p = u0 if identity else u0[perm]
    back = None if identity else np.argsort(perm)
    theta = V = None
    for it in range(max_iter):
        Xp -= np.outer(u0p, u0p @ Xp)
        Xp = sla.cho_solve_banded((chol, False), _orth(Xp), check_finite=False)
        if it + 1 < min_iter:
            continue
        Xp -= np.outer(u0p, u0p @ Xp)
        Q = _orth(Xp)
        if back is not None:
            Q = Q[back]  # back to the original node order
        AQ = _sym_matmul(U, Q)
        theta, Z = np.linalg.eigh(Q.T @ AQ)
        order = np.argsort(theta)[::-1]
        theta, Z = theta[order], Z[:, order]
        V = Q @ Z
        res = np.linalg.norm(AQ @ Z - V * theta, axis=0)
        if np.all(res[:wanted] <= tol):
            break
        Xp = V if identity else V[perm]
    if V is None or not np.all(np.isfinite(V)):
        return None
    return theta, V


def partition_vectors(
    g: Graph, n_vectors: int = 2, tol: float = 1e-2, hint: np.ndarray | None = None
) -> np.ndarray | None:
    """Generalized eigenvectors y of ``(D - W) y = λ D y`` for the ``n_vectors`` smallest λ > 0.

    Solved through the equivalent symmetric problem on ``A = D^-1/2 W D^-1/2``
    (eigenvalues 1 - λ), ``y = D^-1/2 v``. Small graphs: dense LAPACK. Larger
    ones: block inverse iteration with the shifted normalized Laplacian
    ``I - A + eps I`` factorised once by a banded Cholesky (grid graphs are
    banded in raster order), deflating the trivial solution ``u0 = D^1/2 1``
    (λ = 0), until the Ritz residuals are below ``tol``. The inverted spectrum
    separates the small λ that the cut needs far better than A's own (where
    they all crowd near 1), so a few solves suffice. ``hint`` (per node, e.g. 1
    where the target is expected) only seeds the start block with
    ``D^1/2 (0.5 + hint)``: it speeds up convergence, the eigenvectors do not
    depend on it. Column 0 is the Fiedler vector (second-smallest λ). Returns
    (N, m) or None if the solve fails (then the caller keeps the segment whole).
    """
    n = g.n
    if n <= 3:
        return None
    d = np.maximum(g.degree, 1e-12)
    dm = 1.0 / np.sqrt(d)
    a = g.w * dm[g.i] * dm[g.j]
    u0 = np.sqrt(d)
    u0 /= np.linalg.norm(u0)
    if n < _DENSE_NODES:  # dense is faster and exact for tiny graphs
        A = np.zeros((n, n))
        A[g.i, g.j] = a
        A[g.j, g.i] = a
        k = min(n_vectors + 1, n - 1)
        vecs = np.linalg.eigh(A)[1][:, -k:]
        # The trivial solution (λ = 0 of the Laplacian) is exactly u0. When the graph is
        # (nearly) disconnected its eigenvalue is degenerate and an arbitrary basis of the
        # cluster comes back, so u0 is projected out and the Ritz vectors of the remaining
        # subspace are taken (Rayleigh-Ritz), best first.
        P = vecs - np.outer(u0, u0 @ vecs)
        U, sv, _ = np.linalg.svd(P, full_matrices=False)
        Q = U[:, sv > 1e-3]
        if Q.shape[1] == 0:
            return None
        theta, Z = np.linalg.eigh(Q.T @ (A @ Q))
        V = Q @ Z[:, np.argsort(theta)[::-1]]
    else:
        m = min(n_vectors + 2, n - 1)  # two guard vectors speed up the wanted ones
        rng = np.random.default_rng(n)  # deterministic start
        X = rng.standard_normal((n, m))
        if hint is not None and np.ptp(hint) > 0:
            X[:, 0] = np.sqrt(d) * (0.5 + hint)
        out = _inverse_iteration(n, g.i, g.j, a, u0, X, tol, max(1, min(n_vectors, m)))
        if out is None:
            return None
        V = out[1]
    y = V[:, : max(1, min(n_vectors, V.shape[1]))] * dm[:, None]
    return y if np.all(np.isfinite(y)) else None


def best_threshold(g: Graph, y: np.ndarray, n_thresholds: int) -> tuple[np.ndarray, float]:
    """Split ``y > t`` minimising Ncut over ``n_thresholds`` candidate t; (mask, Ncut value).

    Half the candidates are quantiles of y, half evenly spaced between its min and max.

    ``y`` may be (N,) or (N, m): then every column is searched and the best split
    over all of them is returned.
    """
    d = g.degree
    total = d.sum()
    Y = y.reshape(len(y), -1)
    half = max(n_thresholds // 2, 1)
    qs = np.linspace(0.0, 1.0, half + 2)[1:-1]
    best_t, best_col, best = 0.0, 0, np.inf
    for c, col in enumerate(Y.T):
        # candidates: quantiles (balanced splits) and evenly spaced values (Shi & Malik;
        # they fall in the gaps of a piecewise-constant y, e.g. a disconnected segment)
        srt = np.sort(col)
        lo, hi = float(srt[0]), float(srt[-1])
        ts = np.unique(np.concatenate([_quantiles_sorted(srt, qs), np.linspace(lo, hi, half + 2)[1:-1]]))
        T = len(ts)
        # node i is on side A (y > t_k) for all k < rank_i; edge (i, j) is cut for lo <= k < hi
        rank = np.searchsorted(ts, col, side="left")
        assoc_a = total - np.cumsum(np.bincount(rank, weights=d, minlength=T + 1))[:T]
        ri, rj = rank[g.i], rank[g.j]
        lo_r = np.minimum(ri, rj)
        hi_r = np.maximum(ri, rj)
        cut = np.cumsum(
            np.bincount(lo_r, weights=g.w, minlength=T + 1) - np.bincount(hi_r, weights=g.w, minlength=T + 1)
        )[:T]
        assoc_b = total - assoc_a
        with np.errstate(divide="ignore", invalid="ignore"):
            ncut = cut / assoc_a + cut / assoc_b
        ncut = np.where((assoc_a > 0) & (assoc_b > 0), ncut, np.inf)
        k = int(np.argmin(ncut))
        if ncut[k] < best:
            best, best_t, best_col = float(ncut[k]), float(ts[k]), c
    return Y[:, best_col] > best_t, best


def _quantiles_sorted(srt: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """``np.quantile(x, qs)`` (linear interpolation) of a sorted array ``srt``."""
    pos = qs * (len(srt) - 1)
    k = np.floor(pos).astype(np.int64)
    k1 = np.minimum(k + 1, len(srt) - 1)
    return srt[k] + (pos - k) * (srt[k1] - srt[k])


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
    ik = g.i[keep]
    A = _upper_csr(m, ik, g.j[keep], np.ones(len(ik)))
    n, lab = connected_components(A, directed=False)
    if n == 1:
        return [np.arange(m)]
    order = np.argsort(lab, kind="stable")
    return np.split(order, np.cumsum(np.bincount(lab, minlength=n))[:-1])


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
