"""``MujocoCamera`` (backend ``mujoco``): a simulated camera of the shared ``SimWorld``.

Which camera is a config key: ``sr300`` (RGB-D, eye-in-hand), ``basler``
(planar, eye-in-hand, RGB or mono per ``sim.basler.mono``), ``stereo_left`` /
``stereo_right`` (fixed head). ``width``/``height`` override the model's
native resolution (intrinsics scale with ``Intrinsics.scaled``). Frame
timing, ``read``/``latest`` semantics in lockstep and realtime: see
``drivers.mujoco.world``. Ground truth is on ``world.truth``, not here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import Field, model_validator

from drivers.camera import Camera, CameraCapabilities
from drivers.device import BackendContext, BackendParams
from drivers.errors import DeviceNotOpen
from drivers.mujoco.backend import SimWorldDevice
from drivers.mujoco.cameras import CameraName
from drivers.types import DeviceInfo, Frame, Intrinsics

if TYPE_CHECKING:
    from drivers.mujoco.world import CameraStream, SimWorld

_MODELS = {
    "sr300": "Intel RealSense SR300 (MuJoCo)",
    "basler": "Basler acA640-90gc (MuJoCo)",
    "stereo_left": "stereo head left (MuJoCo)",
    "stereo_right": "stereo head right (MuJoCo)",
}


class MujocoCameraParams(BackendParams):
    """Config keys of the ``mujoco`` camera."""

    camera: CameraName = Field(
        "sr300", description="sr300 (RGB-D) | basler (planar) | stereo_left | stereo_right"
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

    def _on_attach(self, world: SimWorld) -> None:
        self._stream = world.open_stream(self._p.camera, self._p.width, self._p.height)

    def _on_detach(self, world: SimWorld) -> None:
        stream, self._stream = self._stream, None
        if stream is not None:
            world.close_stream(stream)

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
        return world.wait_frame(stream, timeout)

    def _latest(self) -> Frame | None:
        world, stream = self._opened()
        return world.take_frame(stream)
