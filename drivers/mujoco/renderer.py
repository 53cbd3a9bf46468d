"""Offscreen rendering of the world on one thread that owns the GL context.

An EGL/OSMesa context is current on one thread only, so every render of a
world runs on its ``RenderThread`` (in lockstep mode the caller simply waits
for the result). ``SceneRenderer`` lives on that thread: one GL context, one
``MjrContext`` whose offscreen buffer grows to the largest requested image
(and one more per multisample count a camera asks for), one ``MjvScene``. A
single ``mjr_render`` pass yields both colour and depth.

Depth: MuJoCo 4 uses a reversed-Z depth buffer; the metric z-depth along the
optical axis is ``z = n f / (raw (f - n) + n)`` with the near/far planes
``n = znear * extent`` and ``f = zfar * extent``.
Background pixels come out at ``f`` (10 m), i.e. out of any sensor range.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import cv2
import mujoco
import numpy as np

from drivers.errors import BackendUnavailable, DriverError
from drivers.mujoco import gl


class SceneRenderer:
    """Renders cameras of one model (create and use on the GL thread only)."""

    def __init__(self, model: mujoco.MjModel, shadows: bool = False) -> None:
        self.model = model
        w, h = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        self._ctx = gl.create_context(w, h)
        self._samples = int(model.vis.quality.offsamples)
        self._mjr = self._make_context(self._samples)
        #: further MjrContexts by multisample count, made on first use (``render(samples=...)``)
        self._others: dict[int, mujoco.MjrContext] = {}
        self.scene = mujoco.MjvScene(model, maxgeom=max(256, 2 * model.ngeom))
        self.option = mujoco.MjvOption()
        flags = self.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        flags[mujoco.mjtRndFlag.mjRND_FOG] = False
        flags[mujoco.mjtRndFlag.mjRND_HAZE] = False
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        extent = float(model.stat.extent)
        self.znear = float(model.vis.map.znear) * extent
        self.zfar = float(model.vis.map.zfar) * extent

    def _make_context(self, samples: int) -> mujoco.MjrContext:
        """An ``MjrContext`` whose offscreen buffer has ``samples`` multisamples (the model's own
        ``offsamples`` is set for the call and restored)."""
        q = self.model.vis.quality
        saved, q.offsamples = int(q.offsamples), int(samples)
        try:
            mjr = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        finally:
            q.offsamples = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, mjr)
        mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        return mjr

    def _context(self, samples: int | None) -> mujoco.MjrContext:
        """The context rendering with ``samples`` multisamples (None: the model's), made current."""
        if samples is None or samples == self._samples:
            mjr = self._mjr
        else:
            mjr = self._others.get(samples)
            if mjr is None:
                mjr = self._others[samples] = self._make_context(samples)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, mjr)
        return mjr

    def _ensure_size(self, mjr: mujoco.MjrContext, width: int, height: int) -> None:
        """Grow ``mjr``'s offscreen buffer to hold ``width`` x ``height`` (px); ``mjr`` stays current."""
        bw, bh = int(mjr.offWidth), int(mjr.offHeight)
        if width > bw or height > bh:
            mujoco.mjr_resizeOffscreen(max(width, bw), max(height, bh), mjr)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, mjr)

    def render(
        self,
        data: mujoco.MjData,
        cam_id: int,
        width: int,
        height: int,
        *,
        rgb: bool = True,
        depth: bool = False,
        samples: int | None = None,
        supersample: int = 1,
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(HxWx3 uint8 RGB or None, HxW float32 metric z-depth in m or None) of camera ``cam_id``.

        ``samples``: multisample anti-aliasing samples per pixel (None: the model's ``offsamples``;
        the GL driver may grant fewer, Mesa's llvmpipe at most 4).
        ``supersample``: k > 1 renders the colour at k·width x k·height and gives each pixel the
        mean of its k x k sub-pixels (each multisampled), so a pixel cut by an edge takes k²·samples
        samples of it; the camera's sensor size, not the viewport, sets the frustum, so the
        geometry is that of the ``width`` x ``height`` image. Colour only (``depth`` must be False).
        """
        if supersample > 1:
            if depth:
                raise ValueError("supersampling renders colour only, not depth")
            big, _ = self.render(data, cam_id, supersample * width, supersample * height, samples=samples)
            assert big is not None
            return cv2.resize(big, (width, height), interpolation=cv2.INTER_AREA), None
        mjr = self._context(samples)
        self._ensure_size(mjr, width, height)
        self._cam.fixedcamid = cam_id
        mujoco.mjv_updateScene(
            self.model, data, self.option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )
        rect = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(rect, self.scene, mjr)
        out_rgb = np.empty((height, width, 3), dtype=np.uint8) if rgb else None
        raw = np.empty((height, width), dtype=np.float32) if depth else None
        mujoco.mjr_readPixels(out_rgb, raw, rect, mjr)
        if mjr is not self._mjr:
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr)
        z = None
        if raw is not None:
            n, f = np.float32(self.znear), np.float32(self.zfar)
            raw = raw[::-1]
            z = np.empty_like(raw)
            np.multiply(raw, f - n, out=z)
            z += n
            np.divide(n * f, z, out=z)
        if out_rgb is not None:
            out_rgb = out_rgb[::-1].copy()
        return out_rgb, z

    def render_segmentation(self, data: mujoco.MjData, cam_id: int, width: int, height: int) -> np.ndarray:
        """HxW int32 geom id per pixel (-1 = background) of camera ``cam_id``."""
        flags = self.scene.flags
        saved = flags.copy()
        self._ensure_size(self._mjr, width, height)
        self._cam.fixedcamid = cam_id
        mujoco.mjv_updateScene(
            self.model, data, self.option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            rect = mujoco.MjrRect(0, 0, width, height)
            mujoco.mjr_render(rect, self.scene, self._mjr)
            img = np.empty((height, width, 3), dtype=np.uint8)
            mujoco.mjr_readPixels(img, None, rect, self._mjr)
        finally:
            np.copyto(flags, saved)
        seg = img[::-1].astype(np.int32)
        segid = seg[..., 0] + (seg[..., 1] << 8) + (seg[..., 2] << 16)
        lut = np.full(self.scene.ngeom + 1, -1, dtype=np.int32)
        for g in self.scene.geoms[: self.scene.ngeom]:
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[g.segid + 1] = g.objid
        return lut[np.clip(segid, 0, len(lut) - 1)]

    def close(self) -> None:
        for other in self._others.values():
            other.free()
        self._others.clear()
        if self._mjr is not None:
            self._mjr.free()
            self._mjr = None
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None


class RenderThread:
    """A daemon thread that owns a ``SceneRenderer``; jobs are ``fn(renderer) -> result``."""

    def __init__(self, model: mujoco.MjModel, shadows: bool = False, name: str = "mujoco-render") -> None:
        self._jobs: queue.Queue[tuple[Callable[[SceneRenderer], Any], Future] | None] = queue.Queue()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(model, shadows), name=name, daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            err = self._error
            if isinstance(err, DriverError):
                raise err
            raise BackendUnavailable(f"MuJoCo renderer failed to start: {type(err).__name__}: {err}") from err

    def _run(self, model: mujoco.MjModel, shadows: bool) -> None:
        try:
            renderer = SceneRenderer(model, shadows=shadows)
        except BaseException as exc:  # reported to the constructor
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            while True:
                item = self._jobs.get()
                if item is None:
                    break
                fn, fut = item
                if not fut.set_running_or_notify_cancel():
                    continue
                try:
                    fut.set_result(fn(renderer))
                except BaseException as exc:
                    fut.set_exception(exc)
        finally:
            renderer.close()

    def submit(self, fn: Callable[[SceneRenderer], Any]) -> Future:
        """Queue ``fn`` for the GL thread; returns its future."""
        if not self._thread.is_alive():
            raise DriverError("the MuJoCo render thread has stopped")
        fut: Future = Future()
        self._jobs.put((fn, fut))
        return fut

    def call(self, fn: Callable[[SceneRenderer], Any], timeout: float | None = 30.0) -> Any:
        """Run ``fn`` on the GL thread and wait for its result (re-raises its exception)."""
        return self.submit(fn).result(timeout)

    def close(self) -> None:
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join(timeout=5.0)
