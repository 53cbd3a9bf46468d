"""Target segmentation: normalized cuts on eq.-5 cell features, guided by the block's colour.

Steps (all image coordinates are pixels of the full frame unless a crop
``origin`` is given):

1. Cell grid of mean eq.-5 features over the region (``features.cell_grid``).
2. Affinity graph + recursive Shi-Malik 2-way cuts (``ncut``). The recursion is
   *guided*: a segment is split further only while it mixes target-coloured
   cells with other cells, or while its target-coloured cells span more than
   one block in 3D (similar-coloured objects at other depths). Pure background
   segments are not split, which keeps the number of eigen-solves small.
3. Candidates: groups of target-coloured leaf segments, merged when they touch
   with continuous depth (the faces of one block have different shading, so
   the cut may separate them).
4. Full-resolution refinement of a candidate: pixels in the boundary band of
   the coarse mask are assigned to the nearest segment prototype (mean eq.-5
   feature) inside or outside the candidate; then the largest connected
   component is kept.

"Target-coloured" is the frame's :class:`~servo_app.perception.target_cue.TargetCue`:
the learned colour against this scene (rg-chromaticity, which does not change
with the shading of the faces), off the support plane.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.fast_arrays import nonzero_yx
from servo_app.perception.features import CellGrid, FeatureScales, cell_grid, feature_scales, pixel_features
from servo_app.perception.ncut import NcutParams, grid_graph, recursive_ncut
from servo_app.perception.target_cue import TargetCue


@dataclass(frozen=True)
class SegmentParams:
    """Parameters of the guided segmentation (cells in pixels, depths in metres)."""

    ncut: NcutParams = field(default_factory=NcutParams)
    min_valid_frac: float = 0.5
    pure_frac: float = 0.85
    min_target_cells: int = 2
    min_block_frac: float = 0.7
    candidate_frac: float = 0.5
    depth_jump: float = 0.012
    depth_break: float = 0.02
    extent_factor: float = 1.35
    grow_steps: int = 8
    lam: float = 1.0


@dataclass(frozen=True)
class Candidate:
    """A target-coloured region: coarse cell mask (grid coords) and its grid."""

    cells: np.ndarray  # (gh, gw) bool
    leaves: tuple[int, ...]
    grid: CellGrid
    labels: np.ndarray  # (gh, gw) leaf label per cell, -1 non-node
    scales: FeatureScales

    @property
    def n_cells(self) -> int:
        return int(self.cells.sum())

    def bbox_px(self) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) pixel box of the candidate cells in the full frame (x1, y1 exclusive)."""
        ys, xs = nonzero_yx(self.cells)
        c = self.grid.cell
        ox, oy = self.grid.origin
        return ox + xs.min() * c, oy + ys.min() * c, ox + (xs.max() + 1) * c, oy + (ys.max() + 1) * c


@dataclass(frozen=True)
class Segmentation:
    """Result of ``segment``: the leaf labels, the candidates and the number of cuts."""

    grid: CellGrid
    labels: np.ndarray
    candidates: list[Candidate]
    n_cuts: int
    n_nodes: int
    target_cells: np.ndarray  # (gh, gw) bool: cells passing the colour test


def _cell_points(grid: CellGrid, K: Intrinsics) -> np.ndarray:
    """(gh, gw, 3) back-projected cell centres (m), NaN where no depth."""
    gh, gw = grid.shape
    c = grid.cell
    u = grid.origin[0] + (np.arange(gw) + 0.5) * c - 0.5
    v = grid.origin[1] + (np.arange(gh) + 0.5) * c - 0.5
    uu, vv = np.meshgrid(u, v)
    z = grid.z.astype(np.float64)
    return np.stack([(uu - K.cx) / K.fx * z, (vv - K.cy) / K.fy * z, z], axis=-1)


def spatial_extent(p: np.ndarray, trim: float = 5.0) -> float:
    """Largest spread (m) of 3D points along their principal axes (``trim``-percentile to 100 - ``trim``)."""
    q = np.array(np.asarray(p).T, dtype=np.float64, order="C")  # (3, N) copy: contiguous coordinate rows
    if not np.isfinite(q).all():
        q = q[:, np.isfinite(q).all(axis=0)]
    n = q.shape[1]
    if n < 3:
        return 0.0
    q -= (q.sum(axis=1) / n)[:, None]
    _, vecs = np.linalg.eigh(q @ q.T)  # principal axes (the right singular vectors of q)
    proj = vecs.T @ q  # (3, N) coordinates along the axes
    pos = np.array([trim, 100.0 - trim]) / 100.0 * (n - 1)  # np.percentile, linear interpolation
    k = np.floor(pos).astype(np.int64)
    k1 = np.minimum(k + 1, n - 1)
    proj.partition(np.unique(np.concatenate([k, k1])), axis=1)  # only these order statistics
    lo, hi = (proj[:, k] + (pos - k) * (proj[:, k1] - proj[:, k])).T
    return float(np.max(hi - lo))


class _UnionFind:
    def __init__(self, n: int) -> None:
        self.p = list(range(n))

    def find(self, a: int) -> int:
        while self.p[a] != a:
            self.p[a] = self.p[self.p[a]]
            a = self.p[a]
        return a

    def union(self, a: int, b: int) -> None:
        self.p[self.find(a)] = self.find(b)


def segment(
    color: np.ndarray,
    depth: np.ndarray,
    K: Intrinsics,
    cue: TargetCue,
    block_size: tuple[float, float, float],
    cell: int,
    params: SegmentParams,
    origin: tuple[int, int] = (0, 0),
    timings: dict[str, float] | None = None,
    focus: np.ndarray | None = None,
    focus_nodes: bool = False,
) -> Segmentation:
    """Guided recursive normalized cut of a region; returns leaves and target candidates.

    Args:
        color, depth: the region (a crop of the frame starting at ``origin``).
        K: intrinsics of the full frame.
        cue: the frame's target test (colour against the scene, off the support).
        block_size: the block's edge lengths (m): its space diagonal bounds the extent of
            one block, its smallest face the area of a block worth splitting for.
        cell: cell size (px).
        timings: if given, "features" and "ncut" wall times (ms) are added to it.
        focus: optional (h, w) bool pixel mask of the region (e.g. the previous pose's
            silhouette, grown): segments with no target-coloured cell in it are not
            split further and give no candidate (tracking: ignore the rest).
        focus_nodes: with ``focus``, only the cells touching it are graph nodes (a
            smaller graph: tracking knows where the block is).
    """
    t0 = time.perf_counter()
    scales = feature_scales(color, depth, params.lam)
    grid = cell_grid(color, depth, scales, cell, origin)
    nodes = grid.valid_frac >= params.min_valid_frac
    fc = None
    if focus is not None:
        gh, gw = grid.shape
        fc = (
            cv2.resize(
                focus[: gh * cell, : gw * cell].astype(np.uint8), (gw, gh), interpolation=cv2.INTER_AREA
            )
            > 0
        )
        if focus_nodes:
            nodes &= fc
    t1 = time.perf_counter()
    g, _ = grid_graph(grid.feat, nodes, params.ncut)
    tl_cell = cue.likely(grid.rgb, grid.z, cell, origin) & nodes
    tl = tl_cell[nodes]
    pts_grid = _cell_points(grid, K)
    pts = pts_grid[nodes]
    z = grid.z[nodes]
    diag = float(np.linalg.norm(block_size))
    max_extent = params.extent_factor * diag
    s_sorted = sorted(block_size)
    min_face_px = s_sorted[0] * s_sorted[1] * K.fx * K.fy  # times 1/z^2

    in_focus = np.ones(len(tl), dtype=bool) if fc is None else fc[nodes]

    def should_split(idx: np.ndarray) -> bool:
        t_idx = idx[tl[idx]]
        if not np.any(in_focus[t_idx]):
            return False
        n_t = len(t_idx)
        if n_t < params.min_target_cells:
            return False
        z_t = float(np.median(z[t_idx]))
        expected = min_face_px / max(z_t, 1e-3) ** 2 / cell**2
        if n_t < params.min_block_frac * expected:
            return False  # a few stray target-coloured cells, not a block
        if n_t < params.pure_frac * len(idx):
            return True  # target mixed with other things: cut again
        return spatial_extent(pts[t_idx]) > max_extent  # pure, but more than one block's worth

    leaf, cuts = recursive_ncut(g, params.ncut, should_split, hint=tl.astype(np.float64))
    labels = np.full(grid.shape, -1, dtype=np.int64)
    labels[nodes] = leaf
    jh, jv = border_jumps(depth, cell, grid.shape)
    labels = _split_disconnected(labels, jh, jv, params.depth_break)
    leaf = labels[nodes]
    n_leaves = int(leaf.max()) + 1 if len(leaf) else 0
    # target-coloured leaves
    frac = np.zeros(n_leaves)
    cnt = np.bincount(leaf, minlength=n_leaves)
    if n_leaves:
        frac = np.bincount(leaf, weights=tl.astype(float), minlength=n_leaves) / np.maximum(cnt, 1)
    focus_hits = (
        np.bincount(leaf, weights=(tl & in_focus).astype(float), minlength=n_leaves) if n_leaves else []
    )
    good = [
        k
        for k in range(n_leaves)
        if frac[k] >= params.candidate_frac and cnt[k] * frac[k] >= 1 and focus_hits[k] > 0
    ]
    uf = _UnionFind(n_leaves)
    if len(good) > 1:
        # adjacent target-coloured leaves (differently lit faces of one block) are one
        # candidate when depth is continuous across their shared border
        pa = np.concatenate([labels[:, :-1].ravel(), labels[:-1, :].ravel()])
        pb = np.concatenate([labels[:, 1:].ravel(), labels[1:, :].ravel()])
        jall = np.concatenate([jh.ravel(), jv.ravel()])
        cross = (pa != pb) & np.isin(pa, good) & np.isin(pb, good)
        if np.any(cross):
            jump = jall[cross]
            pairs = np.sort(np.stack([pa[cross], pb[cross]], axis=1), axis=1)
            for a, b in sorted({(int(x), int(y)) for x, y in pairs.tolist()}):
                if np.median(jump[(pairs[:, 0] == a) & (pairs[:, 1] == b)]) < params.depth_break:
                    uf.union(a, b)
    groups: dict[int, list[int]] = {}
    for k in good:
        groups.setdefault(uf.find(k), []).append(k)
    cands = []
    tl_grid = np.zeros(grid.shape, dtype=bool)
    tl_grid[nodes] = tl
    for members in groups.values():
        cells = np.isin(labels, members) & (labels >= 0)
        cells = _grow(cells, tl_grid, pts_grid, jh, jv, diag, params.depth_break, params.grow_steps)
        cands.append(Candidate(cells, tuple(members), grid, labels, scales))
    cands.sort(key=lambda c: -c.n_cells)
    if timings is not None:
        t2 = time.perf_counter()
        timings["features"] = timings.get("features", 0.0) + (t1 - t0) * 1e3
        timings["ncut"] = timings.get("ncut", 0.0) + (t2 - t1) * 1e3
    return Segmentation(grid, labels, cands, len(cuts), int(nodes.sum()), tl_grid)


def border_jumps(depth: np.ndarray, cell: int, grid_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth step (m) across the shared edge of each pair of 4-neighbour cells, at the pixel level.

    For every edge, the median over its ``cell`` pixel pairs of |z(left/top pixel) -
    z(right/bottom pixel)|; ``inf`` when most pairs have no depth (a structured-light
    sensor invalidates depth discontinuities). A steep face changes depth a little
    per pixel, an occlusion boundary jumps: cell means cannot tell them apart, the
    pixels at the edge can. Returns (horizontal (gh, gw-1), vertical (gh-1, gw)).
    """
    gh, gw = grid_shape
    d = depth[: gh * cell, : gw * cell].astype(np.float32)
    with np.errstate(invalid="ignore"):
        dh = np.abs(d[:, cell - 1 : (gw - 1) * cell : cell] - d[:, cell : gw * cell : cell])
        dv = np.abs(d[cell - 1 : (gh - 1) * cell : cell, :] - d[cell : gh * cell : cell, :])
    out = []
    for a, shape, axis in (
        (dh.reshape(gh, cell, gw - 1), (gh, gw - 1), 1),
        (dv.reshape(gh - 1, gw, cell), (gh - 1, gw), 2),
    ):
        valid = np.isfinite(a)
        filled = np.where(valid, a, np.inf)
        med = np.sort(filled, axis=axis).take(cell // 2, axis=axis)  # NaNs sort last: majority NaN -> inf
        out.append(med.reshape(shape))
    return out[0], out[1]


def _split_disconnected(labels: np.ndarray, jh: np.ndarray, jv: np.ndarray, depth_break: float) -> np.ndarray:
    """Relabel so that every leaf is one region connected without depth breaks (-1 stays -1).

    Two cells of a leaf are connected when they are 4-neighbours whose shared edge
    has a pixel-level depth step (``border_jumps``) below ``depth_break`` (m). A
    normalized cut may keep spatially separate pieces (two similar objects with
    background between them) on one side, or a similar-coloured object in front
    of the block together with it (same colour, overlapping in the image, a depth
    step between): those are different segments. (This is the exact Ncut = 0
    partition of the leaf's graph once the depth-break edges are removed.)
    """
    gh, gw = labels.shape
    # cells on the even sites of a (2 gh - 1, 2 gw - 1) lattice, the edges between them on
    # the odd sites: 4-connected components of that image are the wanted regions
    lat = np.zeros((2 * gh - 1, 2 * gw - 1), dtype=np.uint8)
    valid = labels >= 0
    lat[::2, ::2] = valid
    lat[::2, 1::2] = (labels[:, :-1] == labels[:, 1:]) & valid[:, :-1] & (jh < depth_break)
    lat[1::2, ::2] = (labels[:-1, :] == labels[1:, :]) & valid[:-1, :] & (jv < depth_break)
    _, comp = cv2.connectedComponents(lat, connectivity=4)
    out = np.full(labels.shape, -1, dtype=np.int64)
    _, out[valid] = np.unique(comp[::2, ::2][valid], return_inverse=True)
    return out


def _grow(
    cells: np.ndarray,
    target_like: np.ndarray,
    pts: np.ndarray,
    jh: np.ndarray,
    jv: np.ndarray,
    diag: float,
    depth_break: float,
    steps: int,
) -> np.ndarray:
    """Region growing of a candidate over target-coloured cells, depth-continuous and bounded in 3D.

    A cell joins when it is target-coloured, shares an edge without a depth step
    (``border_jumps`` < ``depth_break``) with a cell of the candidate, and its
    back-projected centre lies within ``diag`` (the block's space diagonal) of
    the candidate's centroid: a large, dark side face that the cut put with a dark
    background comes back, a similar-coloured object in front of the block or
    further away does not. At most ``steps`` rings are added.
    """
    if steps <= 0 or not np.any(cells):
        return cells
    centre = np.nanmean(pts[cells], axis=0)
    if not np.all(np.isfinite(centre)):
        return cells
    near = np.linalg.norm(np.nan_to_num(pts - centre, nan=1e3), axis=-1) < diag
    ok = target_like & near
    cont_h, cont_v = jh < depth_break, jv < depth_break
    out = cells.copy()
    for _ in range(steps):
        reach = np.zeros_like(out)
        reach[:, 1:] |= out[:, :-1] & cont_h  # from the left neighbour
        reach[:, :-1] |= out[:, 1:] & cont_h  # from the right
        reach[1:, :] |= out[:-1, :] & cont_v  # from above
        reach[:-1, :] |= out[1:, :] & cont_v  # from below
        grown = reach & ok & ~out
        if not np.any(grown):
            break
        out |= grown
    return out


def _prototypes(feat: np.ndarray, labels: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(K, 4) mean feature of each leaf over its cells in ``keep`` (leaves without such cells omitted)."""
    sel = keep & (labels >= 0)
    lab = labels[sel]
    if lab.size == 0:
        return np.zeros((0, feat.shape[-1]), dtype=np.float32)
    f = feat[sel].astype(np.float64)
    ok = np.isfinite(f).all(axis=1)
    lab, f = lab[ok], f[ok]
    if lab.size == 0:
        return np.zeros((0, feat.shape[-1]), dtype=np.float32)
    n = int(lab.max()) + 1
    cnt = np.bincount(lab, minlength=n)
    sums = np.stack([np.bincount(lab, weights=f[:, k], minlength=n) for k in range(f.shape[1])], axis=1)
    return (sums[cnt > 0] / cnt[cnt > 0, None]).astype(np.float32)


def _upsample_u8(cells: np.ndarray, c: int, shape: tuple[int, int]) -> np.ndarray:
    """uint8 cell map (gh, gw) -> pixel map of ``shape`` (cells are c x c px from the top-left, 0 beyond)."""
    gh, gw = cells.shape
    big = cv2.resize(cells, (gw * c, gh * c), interpolation=cv2.INTER_NEAREST)
    out = np.zeros(shape, dtype=np.uint8)
    h, w = min(shape[0], gh * c), min(shape[1], gw * c)
    out[:h, :w] = big[:h, :w]
    return out


def _cell_color_std(color: np.ndarray, c: int, grid_shape: tuple[int, int]) -> np.ndarray:
    """(gh, gw) RMS over R, G, B of the per-cell standard deviation (grey levels)."""
    gh, gw = grid_shape
    h, w = min(color.shape[0], gh * c), min(color.shape[1], gw * c)
    x = np.zeros((gh * c, gw * c, 3), np.float32)
    x[:h, :w] = color[:h, :w]
    m = cv2.resize(x, (gw, gh), interpolation=cv2.INTER_AREA)
    m2 = cv2.resize(x * x, (gw, gh), interpolation=cv2.INTER_AREA)
    return np.sqrt(np.maximum(m2 - m * m, 0.0).mean(axis=-1))


def refine_mask(
    cand: Candidate,
    color: np.ndarray,
    depth: np.ndarray,
    cue: TargetCue | None = None,
    depth_jump: float = 0.012,
    mixed_std: float = 6.0,
) -> tuple[np.ndarray, tuple[int, int]]:
    """The largest piece of ``refine_masks`` (the candidate's mask), and the window's origin (x, y)."""
    masks, origin = refine_masks(cand, color, depth, cue, depth_jump, mixed_std)
    return masks[0], origin


def refine_masks(
    cand: Candidate,
    color: np.ndarray,
    depth: np.ndarray,
    cue: TargetCue | None = None,
    depth_jump: float = 0.012,
    mixed_std: float = 6.0,
    min_second: float = 0.1,
) -> tuple[list[np.ndarray], tuple[int, int]]:
    """Full-resolution masks of a candidate, over a window of the crop ``color``/``depth``.

    Cells well inside (outside) the candidate keep their coarse label; pixels of
    the cells on the candidate's boundary (one cell either side) go to the target
    when they pass the ``cue`` (colour against the scene, off the support) and
    their depth is in the candidate's range (+- ``depth_jump``) or invalid -- a
    similar-coloured object in front of the block fails the depth test; without
    ``cue``, when they are nearer an inside leaf prototype in eq.-5 feature
    space (colour only where depth is NaN). Cells whose colour standard
    deviation is below ``mixed_std`` grey levels contain no boundary and are
    decided as a whole from their mean; uniform candidate cells that fail the
    cue are dropped.
    The largest 4-connected component is kept, then grown by the target-coloured
    pixels connected to it within one cell whose depth is invalid or within the
    candidate's depth range (+- ``depth_jump``). The second largest, when it has at
    least ``min_second`` of the largest's area, is returned after it (grown the same
    way): two same-coloured objects that nearly touch form one coarse candidate, and
    the smaller may be the block.

    Implementation: every cell of the window gets a code (0 out, 1 in, 2 decided
    per pixel), the codes are up-sampled once, and the per-pixel test is one
    vectorised pass over the window.
    """
    grid = cand.grid
    c = grid.cell
    h, w = depth.shape
    k3 = np.ones((3, 3), np.uint8)
    cm_full = cand.cells.astype(np.uint8)
    near_full = cv2.dilate(cm_full, np.ones((5, 5), np.uint8))
    bx, by, bw, bh = cv2.boundingRect(near_full)
    cy0, cy1, cx0, cx1 = by, by + bh, bx, bx + bw
    wx0, wy0 = int(cx0 * c), int(cy0 * c)
    wx1, wy1 = min(w, int(cx1 * c)), min(h, int(cy1 * c))
    col = color[wy0:wy1, wx0:wx1]
    dep = depth[wy0:wy1, wx0:wx1]
    shape = dep.shape
    cm = cm_full[cy0:cy1, cx0:cx1]
    cells = cm.astype(bool)
    labels = cand.labels[cy0:cy1, cx0:cx1]
    feat = grid.feat[cy0:cy1, cx0:cx1]
    has_depth = grid.valid_frac[cy0:cy1, cx0:cx1] > 0
    band = (cv2.dilate(cm, k3) - cv2.erode(cm, k3, borderValue=0)).astype(bool)
    interior = ~band & has_depth
    in_means = _prototypes(feat, labels, interior & cells)
    if len(in_means) == 0:  # thin candidate: use all its cells
        in_means = _prototypes(feat, labels, cells)
    # prototypes of the neighbouring leaves, from the full grid around the candidate
    near = near_full.astype(bool) & ~cand.cells
    out_means = _prototypes(grid.feat, cand.labels, near & (grid.valid_frac > 0))
    zc = grid.z[cand.cells]
    zc = zc[np.isfinite(zc)]
    z_lo, z_hi = (zc.min() - depth_jump, zc.max() + depth_jump) if len(zc) else (-np.inf, np.inf)
    uniform = _cell_color_std(col, c, band.shape) <= mixed_std
    code = cm.copy()  # 0 out, 1 in, 2 per pixel
    like = None  # per pixel: the target's colour, at the candidate's depth (or none)
    ox, oy = grid.origin
    if cue is not None:
        cell_ok = cue.likely(grid.rgb[cy0:cy1, cx0:cx1], grid.z[cy0:cy1, cx0:cx1], c, (ox + wx0, oy + wy0))
        code[cells & uniform & ~cell_ok] = 0  # a uniform cell not of the target's colour
        with np.errstate(invalid="ignore"):
            like = cue.likely(col, dep, 1, (ox + wx0, oy + wy0)) & (
                (dep > z_lo) & (dep < z_hi) | ~np.isfinite(dep)
            )
    if len(in_means) and len(out_means):
        bcells = band & has_depth
        mixed = bcells & ~uniform
        whole = bcells & uniform
        if np.any(whole):
            if cue is not None:
                zw = grid.z[cy0:cy1, cx0:cx1][whole]
                with np.errstate(invalid="ignore"):
                    inside_w = cell_ok[whole] & (((zw > z_lo) & (zw < z_hi)) | ~np.isfinite(zw))
            else:
                inside_w = _nearest_inside(feat[whole], in_means, out_means)
            code[whole] = inside_w
        code[mixed] = 2
    up = _upsample_u8(code, c, shape)
    mask = up == 1
    per_px = up == 2
    if np.any(per_px):
        if like is not None:
            mask |= per_px & like
        else:
            ys, xs = nonzero_yx(per_px)
            f = pixel_features(col[ys, xs][None], dep[ys, xs][None], cand.scales)[0]
            mask[ys, xs] = _nearest_inside(f, in_means, out_means)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=4)
    pieces = [mask]
    if n > 2:
        order = 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA])
        pieces = [lab == order[0]]
        if stats[order[1], cv2.CC_STAT_AREA] >= min_second * stats[order[0], cv2.CC_STAT_AREA]:
            pieces.append(lab == order[1])
    if like is not None and len(zc) and n > 1:
        pieces = [_grow_pixels(m, like, c) for m in pieces]
    if len(pieces) > 1 and np.any(pieces[0] & pieces[1]):
        pieces = pieces[:1]  # grown into one: the largest holds both
    return pieces, (wx0, wy0)


def _nearest_inside(f: np.ndarray, in_means: np.ndarray, out_means: np.ndarray) -> np.ndarray:
    """Bool per feature row: the nearest prototype (eq.-5 distance; depth only where finite) is inside."""
    protos = np.concatenate([in_means, out_means]).astype(np.float32)
    d = np.sum((f[:, None, :3] - protos[None, :, :3]) ** 2, axis=-1)
    d += np.nan_to_num((f[:, None, 3] - protos[None, :, 3]) ** 2)
    return np.argmin(d, axis=1) < len(in_means)


def _grow_pixels(mask: np.ndarray, like: np.ndarray, reach: int) -> np.ndarray:
    """The 4-connected ``mask`` plus the ``like`` pixels within ``reach`` px that are 8-connected to it.

    ``like``: target-coloured with depth in the candidate's range or invalid.
    Dark, steep side faces of the block are thin, often lose their depth at the
    silhouette edge (sensor edge invalidation) and get merged with a dark
    background by the cell-level cut; their chromaticity still says "target".
    """
    k = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)  # square: separable, fast
    m8 = mask.view(np.uint8)
    ring = (cv2.dilate(m8, k) > 0) & like
    if not np.any(ring & ~mask):
        return mask
    grown = ring | mask
    _, lab = cv2.connectedComponents(grown.view(np.uint8), connectivity=8)
    k0 = lab.ravel()[int(np.argmax(mask.ravel()))]  # the label of any mask pixel: the mask is connected
    return lab == k0


def depth_components(mask: np.ndarray, depth: np.ndarray, step: float, min_px: int) -> list[np.ndarray]:
    """Pieces of ``mask`` that are connected without a depth step, largest first.

    4-neighbour mask pixels are connected when both have depth and their depths
    differ by less than ``step`` (m). Mask pixels without depth join the piece
    of a labelled pixel within 2 px. Pieces smaller than ``min_px`` are dropped.
    """
    h, w = mask.shape
    z = np.where(mask, depth, np.nan).astype(np.float64)
    labelled = mask & np.isfinite(z)
    # pixels on the even sites of a (2h - 1, 2w - 1) lattice, the links between them on the
    # odd sites: the 4-connected components of that image are the pieces
    lat = np.zeros((2 * h - 1, 2 * w - 1), dtype=np.uint8)
    lat[::2, ::2] = labelled
    with np.errstate(invalid="ignore"):
        lat[::2, 1::2] = np.abs(z[:, :-1] - z[:, 1:]) < step
        lat[1::2, ::2] = np.abs(z[:-1, :] - z[1:, :]) < step
    n, comp = cv2.connectedComponents(lat, connectivity=4)
    comp = np.ascontiguousarray(comp[::2, ::2])
    counts = np.bincount(comp[labelled], minlength=n)
    k5 = np.ones((5, 5), np.uint8)
    no_depth = mask & ~np.isfinite(z)
    out = []
    for c in np.argsort(-counts, kind="stable"):
        if counts[c] < min_px or counts[c] == 0:
            break
        piece = comp == c
        piece |= (cv2.dilate(piece.view(np.uint8), k5) > 0) & no_depth
        out.append(piece)
    return out


def occluded_contour(
    contour: np.ndarray, mask: np.ndarray, depth: np.ndarray, step: float, radius: int = 3
) -> np.ndarray:
    """Bool per contour pixel (u, v in ``mask`` coordinates): something nearer lies just outside it.

    The mask outline there is an occluding object's edge, not the block's
    silhouette; the silhouette refinement must not pull the block onto it. In the
    (2 ``radius`` + 1)-px square around the contour pixel, the outside is nearer
    when the 25th percentile of its depths is more than ``step`` (m) in front of
    the median depth of the mask pixels. Percentile and median, not the extremes:
    flying pixels at a depth edge and a depth image shifted by a pixel or two
    against the colour one put single block depths outside the mask and table
    depths inside it.
    """
    if len(contour) == 0:
        return np.zeros(0, dtype=bool)
    h, w = mask.shape
    u = np.minimum(np.maximum(np.round(contour[:, 0]).astype(int), 0), w - 1)  # (np.clip is slower)
    v = np.minimum(np.maximum(np.round(contour[:, 1]).astype(int), 0), h - 1)
    # the (2 radius + 1)^2 square around each pixel (one column per contour pixel); the edge pixels
    # repeated beyond the border (as clipping the coordinates would), read from padded copies
    r = radius
    offs = np.arange(-r, r + 1)
    wp = w + 2 * r
    flat = (offs[:, None] * wp + offs[None, :]).reshape(-1, 1) + ((v + r) * wp + (u + r))[None, :]
    pad = cv2.BORDER_REPLICATE
    zsrc = depth if depth.dtype in (np.float32, np.float64) else np.asarray(depth, dtype=np.float64)
    z = cv2.copyMakeBorder(zsrc, r, r, r, r, pad).ravel()[flat]
    inside = cv2.copyMakeBorder(np.asarray(mask, dtype=np.uint8), r, r, r, r, pad).ravel()[flat].view(bool)
    # a pixel can be occluded only if its nearest outside depth is nearer than its farthest inside
    # one minus ``step`` (the quantiles lie between the extremes): the quantiles only for those
    with np.errstate(invalid="ignore"):
        z_max_in = np.fmax.reduce(np.where(inside, z, np.nan), axis=0)  # NaN: none
        z_min_out = np.fmin.reduce(np.where(inside, np.nan, z), axis=0)
        maybe = np.flatnonzero(z_min_out < z_max_in - step)
    occluded = np.zeros(len(u), dtype=bool)
    if len(maybe) == 0:
        return occluded
    z, inside = z[:, maybe].T, inside[:, maybe].T  # (n, (2 radius + 1)^2)
    with np.errstate(invalid="ignore"):
        positive = not np.any(z <= 0)
    if positive:  # one sort: outside depths negated (first), then inside depths, then NaN
        key = np.where(inside, z, -z)
        key.sort(axis=1)
        finite = np.isfinite(z)
        n_in = np.count_nonzero(finite & inside, axis=1)
        n_out = np.count_nonzero(finite, axis=1) - n_in
        rows = np.arange(len(maybe))
        last = key.shape[1] - 1
        k_in = np.minimum(np.maximum(np.floor(0.5 * (n_in - 1)).astype(int), 0), last)
        k_out = np.minimum(np.maximum(np.floor(0.25 * (n_out - 1)).astype(int), 0), last)
        z_in = np.where(n_in > 0, key[rows, np.minimum(n_out + k_in, last)], np.nan)
        z_out = np.where(n_out > 0, -key[rows, np.maximum(n_out - 1 - k_out, 0)], np.nan)
    else:
        z_in = _nan_quantile(np.where(inside, z, np.nan), 0.5)
        z_out = _nan_quantile(np.where(~inside, z, np.nan), 0.25)
    with np.errstate(invalid="ignore"):
        occluded[maybe] = z_out < z_in - step  # NaN (no depth on a side): not occluded
    return occluded


def _nan_quantile(x: np.ndarray, q: float) -> np.ndarray:
    """Per row of ``x`` (n, m): the ``q`` quantile of its finite values (lower), NaN when none."""
    srt = np.sort(x, axis=1)  # NaN last
    n = np.isfinite(srt).sum(axis=1)
    k = np.clip(np.floor(q * (n - 1)).astype(int), 0, x.shape[1] - 1)
    out = np.take_along_axis(srt, k[:, None], axis=1)[:, 0]
    return np.where(n > 0, out, np.nan)
