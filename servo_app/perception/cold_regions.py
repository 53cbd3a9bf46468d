"""Cold start: where the block may be, from one coarse grid of the whole frame (bounded work).

1. A grid of ``cell_px`` cells: mean colour and depth (``features.cell_grid``).
2. The support plane (``support_plane.support_cells``) and the frame's
   :class:`~servo_app.perception.target_cue.TargetCue`.
3. Groups of target-like cells joined without a depth step (``depth_groups``:
   the block's faces are shaded differently and its edges lose depth; a
   same-coloured object in front of or behind it is another group).
4. Each group is measured in square metres at its depth (a cell of ``c`` px at
   depth ``z`` covers ``(c z / f)^2``). A group larger than ``max_area`` times
   the block's largest silhouette is split at a planar surface that is most of
   it and larger than any block face (a cloth, a wall or a second table of the
   block's colour), then dropped if it is still too large: it is never passed
   on as the target. A
   group smaller than ``min_area`` times the block's smallest face is dropped.
5. The rest, largest first, become regions of interest, grown by the margins
   and merged where they overlap, at most ``max_regions``.

The cost is one grid of the frame plus, per region, work bounded by the block's
size at its depth: it does not grow with the background's area.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from pydantic import Field

from drivers.types import Intrinsics
from servo_app.params import Float, Int, StageParams
from servo_app.perception.colour_model import TargetColour
from servo_app.perception.fast_arrays import nonzero_yx
from servo_app.perception.support_plane import Plane, cell_points, fit_support_plane, support_cells
from servo_app.perception.target_cue import TargetCue

Roi = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), pixels of the full frame


class RegionParams(StageParams):
    """``perception.rgbd.regions``: the cold-start search for block-sized target-like regions."""

    cell_px: Int = Field(8, ge=2, le=64, description="grid cell of the whole-frame search, px")
    plane_tol_m: Float = Field(
        0.005, gt=0, le=0.1, description="closer to the support plane is the support, not the target, m"
    )
    support_min_faces: Float = Field(
        1.5, gt=0, le=1000, description="a support plane covers this many block largest faces or more"
    )
    max_area: Float = Field(
        1.6, gt=0, le=100, description="largest region, multiple of the block's largest silhouette area"
    )
    depth_step_m: Float = Field(
        0.02, gt=0, le=1, description="neighbour cells farther apart in depth are different objects, m/cell"
    )
    min_area: Float = Field(
        0.3, gt=0, le=10, description="smallest region, fraction of the block's smallest face area"
    )
    roi_margin: Float = Field(0.35, ge=0, le=5, description="region growth, fraction of the region's size")
    roi_margin_px: Int = Field(12, ge=0, le=500, description="extra region growth, px")
    max_regions: Int = Field(3, ge=1, le=64, description="at most this many regions are segmented")


@dataclass(frozen=True)
class BlockAreas:
    """The block's projected areas (m^2): its smallest face, largest face and largest silhouette."""

    min_face: float
    max_face: float
    max_silhouette: float

    @classmethod
    def of(cls, size: tuple[float, float, float]) -> BlockAreas:
        a, b, c = sorted(size)
        faces = (a * b, a * c, b * c)
        return cls(min(faces), max(faces), math.sqrt(sum(f * f for f in faces)))


@dataclass(frozen=True)
class Region:
    """A block-sized group of target-like cells: its grown ROI, area (m^2) and median depth (m)."""

    roi: Roi
    area_m2: float
    z_m: float


@dataclass
class ColdStart:
    """What the whole-frame search found: the frame's target cue and the regions, best first."""

    cue: TargetCue
    regions: list[Region] = field(default_factory=list)
    oversized: int = 0  # groups too large for the block even after splitting at planes
    undersized: int = 0
    at_border: bool = False  # a target-like group touches the image border

    def reason(self) -> str:
        """Why there is no region (for ``ObjectPose.not_found``)."""
        if self.oversized:
            return (
                f"size_mismatch: {self.oversized} target-coloured region(s) larger than the block "
                "(no block-sized region)"
            )
        if self.at_border:
            return "target_leaving_image: target-coloured region at the image border"
        return "empty_mask: no target-coloured region in the image"


def coarse_grid(
    color: np.ndarray, depth: np.ndarray, cell: int, depth_range: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Cell means of a whole frame: rgb (gh, gw, 3) float32 0..255 and depth (gh, gw) m (``coarse_depth``)."""
    gh, gw = depth.shape[0] // cell, depth.shape[1] // cell
    rgb = cv2.resize(color[: gh * cell, : gw * cell], (gw, gh), interpolation=cv2.INTER_AREA)
    return rgb.astype(np.float32), coarse_depth(depth, cell, depth_range)


def coarse_depth(depth: np.ndarray, cell: int, depth_range: tuple[float, float]) -> np.ndarray:
    """(gh, gw) cell depth (m): the mean over its pixels inside ``depth_range``, NaN when under half are.

    The frame is cropped to a multiple of ``cell``.
    """
    gh, gw = depth.shape[0] // cell, depth.shape[1] // cell
    d = depth[: gh * cell, : gw * cell]
    with np.errstate(invalid="ignore"):
        valid = (d > depth_range[0]) & (d < depth_range[1])
    vf = cv2.resize(valid.astype(np.float32), (gw, gh), interpolation=cv2.INTER_AREA)
    z0 = cv2.copyTo(np.asarray(d, dtype=np.float32), valid.view(np.uint8))  # 0 where invalid
    zs = cv2.resize(z0, (gw, gh), interpolation=cv2.INTER_AREA)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(vf >= 0.5, zs / np.maximum(vf, 1e-6), np.nan).astype(np.float32)


def frame_support(
    depth: np.ndarray,
    K: Intrinsics,
    block: BlockAreas,
    params: RegionParams,
    depth_range: tuple[float, float],
) -> Plane | None:
    """The support plane of a frame's depth alone (as :func:`frame_cue` finds it), or None."""
    z = coarse_depth(depth, params.cell_px, depth_range)
    return support_cells(
        z, params.cell_px, K, params.support_min_faces * block.max_face, tol=params.plane_tol_m
    )[1]


def frame_cue(
    color: np.ndarray,
    depth: np.ndarray,
    K: Intrinsics,
    colour: TargetColour,
    block: BlockAreas,
    params: RegionParams,
    depth_range: tuple[float, float],
    window: tuple[int, int, int, int] | None = None,
    prior: Plane | None = None,
) -> tuple[TargetCue, np.ndarray, np.ndarray]:
    """The frame's target cue and its coarse grid: (cue, cell rgb (gh, gw, 3), cell depth (gh, gw) m).

    ``depth``: metres (0 or NaN invalid); pixels outside ``depth_range`` count as invalid.
    ``window`` (x0, y0, x1, y1): only that part of the frame (tracking: around the
    previous pose) gives the grid, the support plane and the background colours.
    ``prior``: the previous frame's support plane (camera frame), reused by a
    least-squares refit while it still fits (``support_cells``).
    """
    c = params.cell_px
    x0, y0, x1, y1 = window if window is not None else (0, 0, depth.shape[1], depth.shape[0])
    rgb, z = coarse_grid(color[y0:y1, x0:x1], depth[y0:y1, x0:x1], c, depth_range)
    support, plane = support_cells(
        z,
        c,
        K,
        params.support_min_faces * block.max_face,
        tol=params.plane_tol_m,
        origin=(x0, y0),
        prior=prior,
    )
    cue = TargetCue(
        colour.for_scene(rgb, support if plane is not None else None), plane, params.plane_tol_m, K
    )
    return cue, rgb, z


def find_regions(
    cue: TargetCue,
    rgb: np.ndarray,
    z: np.ndarray,
    K: Intrinsics,
    block: BlockAreas,
    params: RegionParams,
    border_px: int = 2,
) -> ColdStart:
    """The cold-start search of the module docstring over the coarse grid of :func:`frame_cue`."""
    c = params.cell_px
    hit = cue.likely(rgb, z, c)
    out = ColdStart(cue)
    if not np.any(hit):
        return out
    n, lab = depth_groups(hit, z, params.depth_step_m)
    cell_area = (c / K.fx) * (c / K.fy)
    pts = cell_points(z, c, K)
    groups: list[np.ndarray] = []
    for k in range(1, n):
        cells = lab == k
        if np.any(cells):
            groups.extend(_split_oversized(cells, z, pts, cell_area, block, params))
    gh, gw = hit.shape
    b = border_px + c
    kept: list[tuple[float, float, tuple[float, float, float, float]]] = []
    for cells in groups:
        zs = z[cells]
        zs = zs[np.isfinite(zs)]
        if len(zs) == 0:
            continue
        z_med = float(np.median(zs))
        area = float(cells.sum()) * cell_area * z_med**2
        ys, xs = nonzero_yx(cells)
        box = (xs.min() * c, ys.min() * c, (xs.max() + 1) * c, (ys.max() + 1) * c)
        if box[0] <= b or box[1] <= b or box[2] >= gw * c - b or box[3] >= gh * c - b:
            out.at_border = True
        if area > params.max_area * block.max_silhouette:
            out.oversized += 1
        elif area < params.min_area * block.min_face:
            out.undersized += 1
        else:
            kept.append((area, z_med, box))
    kept.sort(key=lambda k: -k[0])
    for area, z_med, box in kept[: params.max_regions]:
        roi = grow_box(box, K, params.roi_margin, params.roi_margin_px)
        if roi is not None:
            out.regions.append(Region(roi, area, z_med))
    return out


#: Neighbour offsets (dy, dx) of a cell that may join its group: up to one cell apart (a 1-cell gap).
_LINKS = tuple((dy, dx) for dy in range(0, 3) for dx in range(-2, 3) if (dy, dx) > (0, 0))


def depth_groups(cells: np.ndarray, z: np.ndarray, step: float) -> tuple[int, np.ndarray]:
    """(n + 1, labels) of the groups of ``cells`` (gh, gw) joined without a depth step (0 = none).

    Two cells with depth within 2 cells of each other (a one-cell gap, e.g. a dark
    edge, is bridged) join when their depths (m) differ by less than ``step`` per
    cell of distance: the faces of one block are joined, a same-coloured object in
    front of it or behind it is not, even where the two touch in the image. A cell
    without depth joins the group of a cell with depth next to it (the nearest
    first) -- it never joins two groups -- or, with none, the group of its own
    depthless neighbours.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    gh, gw = cells.shape
    has_z = cells & np.isfinite(z)
    idx = np.arange(gh * gw).reshape(gh, gw)
    rows, cols = [], []
    for dy, dx in _LINKS:
        a = (slice(0, gh - dy), slice(max(0, -dx), gw - max(0, dx)))
        b = (slice(dy, gh), slice(max(0, dx), gw - max(0, -dx)))
        with np.errstate(invalid="ignore"):
            near = np.abs(z[a] - z[b]) < step * max(abs(dy), abs(dx))
        both = has_z[a] & has_z[b] & near
        none = cells[a] & cells[b] & ~has_z[a] & ~has_z[b]  # depthless cells join each other
        ok = both | none
        rows.append(idx[a][ok])
        cols.append(idx[b][ok])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(gh * gw, gh * gw))
    _, comp = connected_components(graph, directed=False)
    comp = comp.reshape(gh, gw)
    # a depthless cell next to a cell with depth takes that cell's group (the nearest, then the first)
    orphan = cells & ~has_z
    for dist in (1, 2):
        if not np.any(orphan):
            break
        for dy in range(-dist, dist + 1):
            for dx in range(-dist, dist + 1):
                if max(abs(dy), abs(dx)) != dist:
                    continue
                src = np.zeros_like(has_z)
                src[max(0, -dy) : gh - max(0, dy), max(0, -dx) : gw - max(0, dx)] = has_z[
                    max(0, dy) : gh - max(0, -dy), max(0, dx) : gw - max(0, -dx)
                ]
                take = orphan & src
                if np.any(take):
                    ys, xs = nonzero_yx(take)
                    comp[ys, xs] = comp[ys + dy, xs + dx]
                    orphan &= ~take
    labels = np.zeros((gh, gw), dtype=np.int64)
    _, labels[cells] = np.unique(comp[cells], return_inverse=True)
    labels[cells] += 1
    return int(labels.max()) + 1, labels


def _split_oversized(
    cells: np.ndarray,
    z: np.ndarray,
    pts: np.ndarray,
    cell_area: float,
    block: BlockAreas,
    params: RegionParams,
    depth: int = 2,
) -> list[np.ndarray]:
    """``cells`` as it is, or -- when larger than the block -- its pieces off planar surfaces."""
    zz = np.where(cells, z, np.nan)
    area = float(np.nansum(zz**2)) * cell_area
    if area <= params.max_area * block.max_silhouette or depth == 0:
        return [cells]
    plane = fit_support_plane(np.where(cells[..., None], pts, np.nan), tol=params.plane_tol_m, min_inliers=20)
    if plane is None:
        return [cells]
    with np.errstate(invalid="ignore"):
        on = cells & (np.abs(plane.height(pts)) < params.plane_tol_m)
    on_area = float(np.nansum(np.where(on, z, np.nan) ** 2)) * cell_area
    if on_area < max(0.5 * area, params.support_min_faces * block.max_face):
        return [cells]  # no plane that is most of it and larger than a block face
    rest = cells & ~on
    n, lab = depth_groups(rest, z, params.depth_step_m)
    pieces: list[np.ndarray] = []
    for k in range(1, n):
        pieces.extend(_split_oversized(lab == k, z, pts, cell_area, block, params, depth - 1))
    return pieces


def grow_box(box: tuple[float, float, float, float], K: Intrinsics, frac: float, px: int) -> Roi | None:
    """``box`` (x0, y0, x1, y1) grown by ``frac`` of its size + ``px`` each side, clipped to the image."""
    x0, y0, x1, y1 = box
    mx = frac * (x1 - x0) + px
    my = frac * (y1 - y0) + px
    X0, Y0 = max(0, math.floor(x0 - mx)), max(0, math.floor(y0 - my))
    X1, Y1 = min(K.width, math.ceil(x1 + mx)), min(K.height, math.ceil(y1 + my))
    if X1 - X0 < 8 or Y1 - Y0 < 8:
        return None
    return X0, Y0, X1, Y1
