"""``MujocoCamera`` (backend ``mujoco``): a simulated camera of the shared ``SimWorld``.

Which camera is a config key: ``sr300`` (RGB-D, eye-in-hand), ``basler``
(planar, eye-in-hand, RGB or mono per ``sim.basler.mono``), ``stereo_left`` /
``stereo_right`` (fixed head, one side), or ``stereo``: both sides of the head as one
:class:`~drivers.types.StereoFrame` whose two images were rendered from the same
sim instant (paper 2's synchronised pair; ``color`` is the left view, and the frame
carries the right view, its intrinsics and the rig's ``T_left_right``).
``width``/``height`` override the model's
native resolution (intrinsics scale with ``Intrinsics.scaled``). Frame
timing, ``read``/``latest`` semantics in lockstep and realtime: see
``drivers.mujoco.world``. Ground truth is on ``world.truth``, not here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from drivers.camera import Camera, CameraCapabilities
from drivers.device import BackendContext, BackendParams
from drivers.errors import DeviceNotOpen, FrameTimeout
from drivers.mujoco.backend import SimWorldDevice
from drivers.mujoco.cameras import CameraName
from drivers.transforms import invert
from drivers.types import DeviceInfo, Frame, Intrinsics, StereoFrame

if TYPE_CHECKING:
    from drivers.mujoco.world import CameraStream, SimWorld

_MODELS = {
    "sr300": "Intel RealSense SR300 (MuJoCo)",
    "basler": "Basler acA640-90gc (MuJoCo)",
    "stereo_left": "stereo head left (MuJoCo)",
    "stereo_right": "stereo head right (MuJoCo)",
    "stereo": "stereo head, synchronised pair (MuJoCo)",
}

#: How long (s) a stereo read waits for the right image of a pair whose left one has arrived.
_PAIR_WAIT_S = 0.5


class MujocoCameraParams(BackendParams):
    """Config keys of the ``mujoco`` camera."""

    camera: CameraName | Literal["stereo"] = Field(
        "sr300",
        description="sr300 (RGB-D) | basler (planar) | stereo_left | stereo_right | stereo (both at once)",
    )
    width: int | None = Field(None, gt=0, le=1920, description="image width override (px); None = native")
    height: int | None = Field(None, gt=0, le=1440, description="image height override (px); None = native")

    @model_validator(mode="after")
    def _both_or_none(self) -> MujocoCameraParams:
        if (self.width is None) != (self.height is None):
            raise ValueError("give both width and height (px) or neither")
        return self


class MujocoCamera(SimWorldDevice, Camera):
    """A camera of the simulated world (see module doc)."""

    backend_name = "mujoco"
    Params = MujocoCameraParams
    params: MujocoCameraParams

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        name = params.camera if isinstance(params, MujocoCameraParams) else "sr300"
        return CameraCapabilities(has_depth=name == "sr300", images_any_scene=False)

    @classmethod
    def colour_only_params(cls, params: BackendParams | None = None) -> dict[str, Any] | None:
        """The hand's planar camera of the same world (the Basler-like one)."""
        return {"camera": "basler"}

    def __init__(self, params: MujocoCameraParams | None = None, context: BackendContext | None = None):
        super().__init__(params, context)
        self._p: MujocoCameraParams = self.params
        self.has_depth = self.capabilities(self._p).has_depth
        self._stream: CameraStream | None = None
        self._right: CameraStream | None = None  # stereo mode: the right camera's stream
        self._T_left_right = np.eye(4)

    @property
    def stereo(self) -> bool:
        """Frames are :class:`StereoFrame` pairs of the fixed head."""
        return self._p.camera == "stereo"

    def _on_attach(self, world: SimWorld) -> None:
        w, h = self._p.width, self._p.height
        if not self.stereo:
            self._stream = world.open_stream(self._p.camera, w, h)
            return
        st = world.params.stereo
        self._T_left_right = invert(st.T_base_camera("left")) @ st.T_base_camera("right")
        # opened together: both streams capture at the same sim instants with the same indices
        self._stream = world.open_stream("stereo_left", w, h)
        try:
            self._right = world.open_stream("stereo_right", w, h)
        except BaseException:
            world.close_stream(self._stream)
            self._stream = None
            raise

    def _on_detach(self, world: SimWorld) -> None:
        for stream in (self._stream, self._right):
            if stream is not None:
                world.close_stream(stream)
        self._stream = self._right = None

    def info(self) -> DeviceInfo:
        self._require_open()
        return DeviceInfo(
            backend=self.backend_name,
            model=_MODELS[self._p.camera],
            serial=f"sim-{self._p.camera}",
            firmware="mujoco",
        )

    @classmethod
    def find(cls) -> list[DeviceInfo]:
        return [DeviceInfo(backend=cls.backend_name, model=m, serial=f"sim-{n}") for n, m in _MODELS.items()]

    @property
    def intrinsics(self) -> Intrinsics:
        if self._stream is None:
            raise DeviceNotOpen("MujocoCamera is not open; intrinsics are known once open")
        return self._stream.intrinsics

    def _opened(self) -> tuple[SimWorld, CameraStream]:
        """The shared world and this camera's stream; raises ``DeviceNotOpen`` unless open."""
        if self._world is None or self._stream is None:
            raise DeviceNotOpen("MujocoCamera is not open; call open() or use 'with'")
        return self._world, self._stream

    def _read(self, timeout: float) -> Frame:
        world, stream = self._opened()
        left = world.wait_frame(stream, timeout)
        return self._pair(world, left) if self.stereo else left

    def _latest(self) -> Frame | None:
        world, stream = self._opened()
        left = world.take_frame(stream)
        if left is None or not self.stereo:
            return left
        return self._pair(world, left)

    def _pair(self, world: SimWorld, left: Frame) -> StereoFrame:
        """The right image captured with ``left`` (same index, same sim instant) and the pair as one frame.

        In lockstep both were rendered in the same step; in real time the right one is
        at most one render behind. A right image newer than ``left`` means ``left``'s
        partner was dropped: the pair is then rebuilt on the next left image.
        """
        assert self._right is not None and self._stream is not None, "stereo mode opens both streams"
        right = world.take_frame(self._right)
        while right is None or right.index != left.index:
            if right is not None and right.index > left.index:
                left = world.wait_frame(self._stream, _PAIR_WAIT_S)
                if left.index == right.index:
                    break
                right = None
                continue
            try:
                right = world.wait_frame(self._right, _PAIR_WAIT_S)
            except FrameTimeout:
                raise FrameTimeout(f"stereo head: no right image for frame {left.index}") from None
        return StereoFrame(
            color=left.color,
            depth=None,
            intrinsics=left.intrinsics,
            index=left.index,
            t_host=left.t_host,
            t_device=left.t_device,
            right_color=right.color,
            right_intrinsics=right.intrinsics,
            T_left_right=self._T_left_right.copy(),
        )
