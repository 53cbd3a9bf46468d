"""``RandomSceneGenerator``: seeded random scenes rendered by MuJoCo into RGB-D frames with their truth.

A scene is planned (``planner``), built and checked for the block's visibility
(``mjscene``, ``visibility``) once, then each frame of a sequence is rendered from its
camera pose and passed through the colour camera and depth sensor models. Poses are
4x4 float64 (m): world = table frame, camera = OpenCV optical frame; a frame depends
only on (seed, step) and the parameters.
"""

from __future__ import annotations

import math
import os
from typing import Any

import cv2
import numpy as np

from drivers.transforms import invert
from drivers.types import DEFAULT_TARGET, BoxTarget, Frame
from servo_app.bench.random_scenes.camera_path import _trajectory
from servo_app.bench.random_scenes.colour_camera import camera_colour
from servo_app.bench.random_scenes.depth_sensor import sr300_depth
from servo_app.bench.random_scenes.mjscene import _Built, _compile, _render_rgbd, _render_seg, _set_camera
from servo_app.bench.random_scenes.noise_field import WindowBank, _noise_fields
from servo_app.bench.random_scenes.params import (
    _NOISE,
    FAMILIES,
    RandomFrame,
    RandomSceneParams,
    family_of,
    has_block_for,
)
from servo_app.bench.random_scenes.planner import _Planner
from servo_app.bench.random_scenes.visibility import _clutter_near, _settle


class RandomSceneGenerator:
    """Renders random scenes (see the package docstring); one GL context, used on this thread only.

    Args:
        target: the block (size m, sRGB colour); same-colour clutter uses its colour.
        params: the randomisation ranges.

    Use as a context manager or call :meth:`close`. The last built scene is kept, so
    the frames of one sequence share its model.
    """

    def __init__(self, target: BoxTarget = DEFAULT_TARGET, params: RandomSceneParams | None = None) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        # mujoco reads MUJOCO_GL when first imported (the renders in ``mjscene`` import it again)
        import mujoco  # noqa: F401

        from drivers.mujoco import gl

        self.params = params or RandomSceneParams()
        self.target = target
        p = self.params
        self._ctx = gl.create_context(p.width, p.height)
        self._planner = _Planner(self.params, target)
        self._field, self._field3 = _noise_fields(p.width, p.height)
        self._built: _Built | None = None
        self._key: tuple | None = None

    # -- lifecycle ---------------------------------------------------------------------
    def close(self) -> None:
        """Free the scene's GL resources and the GL context."""
        self._free()
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None

    def __enter__(self) -> RandomSceneGenerator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _free(self) -> None:
        if self._built is not None:
            self._built.mjr.free()
            self._built = None
            self._key = None

    # -- public ------------------------------------------------------------------------
    def sequence(
        self,
        seed: int,
        length: int = 1,
        *,
        family: str | None = None,
        has_block: bool | None = None,
        sequence: int | None = None,
    ) -> list[RandomFrame]:
        """Frames 0..``length``-1 of scene ``seed``: a cold-start frame, then servo steps.

        Args:
            seed: the scene (with the step, it determines every pixel and the truth).
            length: number of frames (>= 1).
            family: table family; default ``family_of(seed)``.
            has_block: default ``has_block_for(seed, params.no_block_fraction)``.
            sequence: label stored in the frames (default the seed).
        """
        if length < 1:
            raise ValueError(f"a sequence has at least one frame, got length={length}")
        family = family_of(seed) if family is None else family
        if family not in FAMILIES:
            raise ValueError(f"unknown scene family {family!r}; known: {', '.join(FAMILIES)}")
        if has_block is None:
            has_block = has_block_for(seed, self.params.no_block_fraction)
        b = self._scene(int(seed), family, bool(has_block))
        poses = _trajectory(self.params, self.target, b.plan, length)
        label = int(seed) if sequence is None else int(sequence)
        return [self._render_frame(b, T, k, label) for k, T in enumerate(poses)]

    def frame(self, seed: int, step: int = 0, **kwargs: Any) -> RandomFrame:
        """Frame ``step`` of scene ``seed`` (keyword arguments as :meth:`sequence`)."""
        return self.sequence(seed, step + 1, **kwargs)[-1]

    # -- scene ---------------------------------------------------------------------------
    def _scene(self, seed: int, family: str, has_block: bool) -> _Built:
        key = (seed, family, has_block)
        if self._key == key and self._built is not None:
            return self._built
        self._free()
        plan = self._planner.plan(seed, family, has_block)
        self._built = _compile(self.params, plan)
        self._key = key
        _settle(self.params, self.target, self._built)
        return self._built

    # -- frames ------------------------------------------------------------------------
    def _render_frame(self, b: _Built, T_wc: np.ndarray, step: int, label: int) -> RandomFrame:
        plan, p = b.plan, self.params
        _set_camera(b, T_wc)
        rgb, z = _render_rgbd(p, b)
        h, w = z.shape
        if plan.has_block:
            seg = _render_seg(p, b)
            mask = seg == b.block_gid
            n_mask = int(np.count_nonzero(mask))
            n_full = n_mask
            if _clutter_near(self.target, b, seg, invert(T_wc) @ plan.T_world_object):
                n_full = int(np.count_nonzero(_render_seg(p, b, hide_clutter=True) == b.block_gid))
            visible = n_mask / max(n_full, 1)
            T_co: np.ndarray | None = invert(T_wc) @ plan.T_world_object
        else:
            mask = np.zeros((h, w), dtype=bool)
            visible, T_co = 0.0, None
        rng = np.random.default_rng([_NOISE, plan.seed, step])
        bank = WindowBank(self._field, rng)
        blur = None
        if rng.random() < p.blur_fraction:
            blur = (float(rng.uniform(1.0, max(1.0, p.blur_max_px))), float(rng.uniform(0.0, np.pi)))
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        depth, dstats = sr300_depth(z, plan.K.fx, plan.depth, rng, bank, grey)
        colour, wander = camera_colour(rgb, plan.colour, rng, WindowBank(self._field3, rng), blur)
        frame = Frame(colour, depth.astype(np.float32), plan.K, index=step, t_host=step / p.fps)
        T_wo = plan.T_world_object
        view = T_wc[:3, 3] - T_wo[:3, 3]
        shown = [g for g, hdn in zip(plan.clutter, b.hidden, strict=True) if not hdn]
        meta: dict[str, Any] = {
            "has_block": plan.has_block,
            "visible_fraction": round(visible, 4),
            "occluded": bool(plan.has_block and visible < 0.98),
            "below_min_visible": bool(plan.has_block and visible < p.min_visible),
            "depth_scale_error": round(plan.depth.scale_error, 6),
            "misregistration_px": list(plan.depth.shift_px),
            "ir_baseline_m": plan.depth.baseline_m,
            "motion_blur_px": 0.0 if blur is None else round(blur[0], 2),
            "motion_blur_deg": 0.0 if blur is None else round(math.degrees(blur[1]), 1),
            "exposure_wander": round(wander, 4),
            "camera_distance_m": round(float(np.linalg.norm(view)), 4),
            "view_tilt_deg": round(
                math.degrees(math.acos(np.clip(view[2] / np.linalg.norm(view), -1, 1))), 2
            ),
            "intrinsics": {"fx": plan.K.fx, "fy": plan.K.fy, "cx": plan.K.cx, "cy": plan.K.cy},
            "table": plan.texture_info | {"edge_in_scene": plan.table_edge},
            "lights": {
                "n": len(plan.lights),
                "kinds": [lt.kind for lt in plan.lights],
                "kelvin": [round(lt.kelvin) for lt in plan.lights],
                "scale": [round(lt.scale, 3) for lt in plan.lights],
                "shadows": any(lt.castshadow for lt in plan.lights),
                "ambient": round(plan.ambient, 3),
            },
            "camera": plan.colour_meta,
            "clutter": [
                {
                    "kind": g.kind,
                    "role": g.role,
                    "touching": g.touching,
                    "occluder": g.occluder,
                    "floating": g.floating,
                    "size_m": [round(float(s), 4) for s in g.size],
                    "rgb": [round(float(c)) for c in g.rgb],
                }
                for g in shown
            ],
            "similar_clutter": sum(g.role == "similar" for g in shown),
            "touching": any(g.touching for g in shown),
            "depth_artefacts": dstats,
        }
        return RandomFrame(frame, T_co, mask, plan.family, plan.seed, label, step, meta)
