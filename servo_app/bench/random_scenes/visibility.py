"""The block's visibility, measured on segmentation renders, and the clutter fixed to keep it.

A visible fraction is the block's pixels with clutter over the block's pixels without
(the clutter-free render is made only when clutter shows up inside the block's
projected bounding box). Poses are ``T_world_camera`` (4x4, m, OpenCV optical frame).
"""

from __future__ import annotations

import numpy as np

from drivers.transforms import invert
from drivers.types import BoxTarget
from servo_app.bench.random_scenes.camera_path import _trajectory
from servo_app.bench.random_scenes.geometry import block_corners_px
from servo_app.bench.random_scenes.mjscene import GROUP_HIDDEN, _Built, _render_seg, _set_camera
from servo_app.bench.random_scenes.params import RandomSceneParams


def _clutter_near(target: BoxTarget, b: _Built, seg: np.ndarray, T_co: np.ndarray) -> bool:
    """Whether any shown clutter is rendered inside the block's projected bounding box (+3 px)."""
    ids = [gid for gid, hdn in zip(b.clutter_gids, b.hidden, strict=True) if not hdn]
    if not ids:
        return False
    uv = block_corners_px(T_co, target.size, b.plan.K)
    h, w = seg.shape
    x0, y0 = (max(int(np.floor(v)) - 3, 0) for v in uv.min(axis=0))
    x1, y1 = int(np.ceil(uv[:, 0].max())) + 4, int(np.ceil(uv[:, 1].max())) + 4
    window = seg[y0 : min(y1, h), x0 : min(x1, w)]
    return bool(np.isin(window, ids).any())


def _visible_at(
    p: RandomSceneParams, target: BoxTarget, b: _Built, T_wc: np.ndarray, full: dict[int, int], key: int
) -> float:
    """Visible fraction of the block's silhouette from ``T_wc`` (segmentation renders).

    The clutter-free silhouette (``full[key]``, cached) is rendered only when clutter
    shows up inside the block's bounding box.
    """
    _set_camera(b, T_wc)
    seg = _render_seg(p, b)
    n = int(np.count_nonzero(seg == b.block_gid))
    if not _clutter_near(target, b, seg, invert(T_wc) @ b.plan.T_world_object):
        return 1.0
    if key not in full:
        full[key] = int(np.count_nonzero(_render_seg(p, b, hide_clutter=True) == b.block_gid))
    return n / max(full[key], 1)


def _visibility(
    p: RandomSceneParams,
    target: BoxTarget,
    b: _Built,
    poses: list[np.ndarray],
    full: dict[int, int],
    stop: float,
) -> list[float]:
    """Visible fractions from ``poses``, stopping after the first one below ``stop``."""
    out = []
    for k, T in enumerate(poses):
        out.append(_visible_at(p, target, b, T, full, k))
        if out[-1] < stop:
            break
    return out


def _hide(b: _Built, i: int) -> None:
    """Hide clutter object ``i`` (its geom moves to the hidden group: no render shows it)."""
    b.model.geom_group[b.clutter_gids[i]] = GROUP_HIDDEN
    b.hidden[i] = True


def _settle(p: RandomSceneParams, target: BoxTarget, b: _Built) -> None:
    """Check the block's visibility over the first ``visibility_horizon`` steps and fix the clutter.

    The occluder goes to the first candidate position that hides some of the block but
    keeps >= ``min_visible`` (+1 % margin) visible; then any clutter that still hides too
    much is hidden (largest overlap first). Deterministic: same seed, same result.
    """
    plan = b.plan
    if not plan.has_block or not plan.clutter:
        return
    horizon = _trajectory(p, target, plan, max(1, p.visibility_horizon))
    poses = [horizon[0]] if len(horizon) == 1 else [horizon[0], horizon[-1]]
    full: dict[int, int] = {}
    floor = p.min_visible + 0.01
    for i, g in enumerate(plan.clutter):
        if not g.occluder:
            continue
        gid = b.clutter_gids[i]
        fallback = chosen = None
        for cand in g.candidates:
            b.model.geom_pos[gid] = cand
            v = _visibility(p, target, b, poses, full, floor)
            if min(v) >= floor:
                if min(v) < 0.985:
                    chosen = cand
                    break
                fallback = cand if fallback is None else fallback
        pick = chosen if chosen is not None else fallback
        if pick is None:
            _hide(b, i)
        else:
            b.model.geom_pos[gid] = pick
            g.pos = np.asarray(pick, float).copy()
    for _ in range(len(plan.clutter) + 1):
        v = _visibility(p, target, b, poses, full, p.min_visible + 0.005)
        b.visibility_checked = v
        if min(v) >= p.min_visible + 0.005:
            return
        worst = len(v) - 1
        _set_camera(b, poses[worst])
        silhouette = _render_seg(p, b, hide_clutter=True) == b.block_gid
        seg = _render_seg(p, b)[silhouette]
        overlap = [
            0 if b.hidden[i] else int(np.count_nonzero(seg == gid)) for i, gid in enumerate(b.clutter_gids)
        ]
        _hide(b, int(np.argmax(overlap)))
