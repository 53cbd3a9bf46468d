"""Basler planar camera (pylon through ``pypylon``): the paper's GigE acA640 / "AC-640".

``pypylon`` is imported lazily in ``open()``/``find()``. A planar camera has no
depth and no factory intrinsics:

* with ``intrinsics_file`` (YAML/JSON, see :mod:`drivers.intrinsics_file`) the
  frames carry that calibration (its size must match the images);
* without it the frames carry a **nominal** pinhole: ``fx = fy =
  nominal_focal_length_m / pixel_size_m`` (defaults: 8 mm lens, 7.4 um pixels
  of the acA640's 659 x 494 ICX424 sensor -> 1081 px), principal point at the
  image centre, no distortion; ``info().extra["calibration"]`` says
  ``"uncalibrated"``. Good enough for a demo, not for accurate pose.

Acquisition: pylon grabs in its own threads. ``grab_strategy="latest_only"``
(default, for servoing) keeps only the newest image, so ``read()`` never returns
a stale queued frame; ``"one_by_one"`` keeps every image in order (recording),
and ``latest()`` then drains the queue and returns the newest.

Emulation (no camera): ``emulated: N`` makes pylon's camera emulator provide N
cameras (serials ``0815-0000``..) by setting ``PYLON_CAMEMU`` (for the rest of
the process: pylon reads it again when it creates the device); ``image_dir``
makes the emulator serve that folder's PNGs in name order, cycling,
pixel-exact. With pypylon 26.10 the variable is read at every enumeration, so
it works even if pypylon was imported earlier; if the emulated cameras still
don't show up, open() says so. The emulator is not a GigE
transport: packet size / inter-packet delay nodes exist but do nothing.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import time
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from drivers._lazy import require
from drivers.camera import DeviceReportedCamera
from drivers.device import BackendParams
from drivers.device_select import describe, select_device
from drivers.errors import DeviceDisconnected, DeviceNotFound, DeviceNotOpen, DriverError, FrameTimeout
from drivers.intrinsics_file import IntrinsicsFileError, load_intrinsics
from drivers.types import DeviceInfo, Frame, Intrinsics
from drivers.vendor_conflicts import preload_librealsense

log = logging.getLogger(__name__)

EMULATOR_CLASS = "BaslerCamEmu"

#: our pixel format -> GenICam PixelFormat symbols, SFNC (USB3) name first, GigE "Packed" name second.
_PIXEL_FORMATS = {"RGB8": ("RGB8", "RGB8Packed"), "BGR8": ("BGR8", "BGR8Packed"), "Mono8": ("Mono8",)}

#: parameter -> GenICam nodes that implement it, in order of preference, and the factor
#: from our SI value to the node's unit.
_NODES: dict[str, tuple[tuple[str, ...], float]] = {
    "exposure_s": (("ExposureTimeAbs", "ExposureTime"), 1e6),  # microseconds
    "frame_rate_hz": (("AcquisitionFrameRateAbs", "AcquisitionFrameRate"), 1.0),
    "gain_db": (("Gain",), 1.0),  # SFNC gain, dB
    "gain_raw": (("GainRaw",), 1.0),  # ace GigE raw gain, device units
    "packet_size": (("GevSCPSPacketSize",), 1.0),  # bytes (GigE only)
    "inter_packet_delay": (("GevSCPD",), 1.0),  # timestamp ticks (GigE only)
}
_GIGE_ONLY = ("packet_size", "inter_packet_delay")


class FrameDropped(FrameTimeout):
    """pylon delivered a failed grab (e.g. an incomplete GigE frame); the frame is lost."""


def load_pylon() -> tuple[ModuleType, ModuleType]:
    """``(pypylon.pylon, pypylon.genicam)`` or ``BackendUnavailable`` naming the package.

    pyrealsense2 (if installed) is imported first: see :mod:`drivers.vendor_conflicts`.
    """
    preload_librealsense()
    require("pypylon", pip="pypylon", backend="basler")
    pylon = require("pypylon.pylon", pip="pypylon", backend="basler")
    genicam = require("pypylon.genicam", pip="pypylon", backend="basler")
    return pylon, genicam


def nominal_intrinsics(width: int, height: int, focal_length_m: float, pixel_size_m: float) -> Intrinsics:
    """Pinhole guess for an uncalibrated lens: fx = fy = f / pixel, centre principal point."""
    f_px = focal_length_m / pixel_size_m
    return Intrinsics(fx=f_px, fy=f_px, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)


def _ip_of(di: Any) -> str:
    try:
        return str(di.GetIpAddress()) if di.IsIpAddressAvailable() else ""
    except Exception:  # pylon raises generic genicam errors for non-GigE classes
        return ""


def _device_info(di: Any) -> DeviceInfo:
    extra = {"device_class": str(di.GetDeviceClass()), "friendly_name": str(di.GetFriendlyName())}
    ip = _ip_of(di)
    if ip:
        extra["ip"] = ip
    return DeviceInfo(
        backend="basler", model=str(di.GetModelName()), serial=str(di.GetSerialNumber()), extra=extra
    )


class BaslerCamera(DeviceReportedCamera):
    """Basler GigE/USB3 planar colour or mono camera (or pylon's emulator)."""

    backend_name: ClassVar[str] = "basler"
    has_depth = False
    hardware: ClassVar[bool] = True

    class Params(BackendParams):
        """Config keys of the ``basler`` camera backend (SI units)."""

        serial: str | None = Field(None, description="serial number; None = first camera (or the one at ip)")
        ip: str | None = Field(None, description="IPv4 address of a GigE camera (may be in another subnet)")
        emulated: int = Field(0, ge=0, le=64, description="provide this many pylon emulated cameras")
        pixel_format: Literal["RGB8", "BGR8", "Mono8"] = Field(
            "RGB8", description="camera pixel format; BGR8 is converted to RGB in the Frame"
        )
        exposure_s: float | None = Field(None, gt=0, description="exposure time (s); None = leave")
        frame_rate_hz: float | None = Field(None, gt=0, description="acquisition frame rate limit (1/s)")
        gain_db: float | None = Field(None, description="gain in dB (SFNC 'Gain' node)")
        gain_raw: int | None = Field(None, description="gain in device units (ace GigE 'GainRaw' node)")
        packet_size: int | None = Field(
            None, gt=0, description="GigE packet size (bytes); jumbo frames ~9000"
        )
        inter_packet_delay: int | None = Field(None, ge=0, description="GigE inter-packet delay (ticks)")
        grab_strategy: Literal["latest_only", "one_by_one"] = Field(
            "latest_only", description="latest_only: newest image only (servo); one_by_one: every image"
        )
        intrinsics_file: Path | None = Field(None, description="calibration YAML/JSON (required for pose)")
        nominal_focal_length_m: float = Field(
            0.008, gt=0, description="lens focal length if uncalibrated (m)"
        )
        pixel_size_m: float = Field(7.4e-6, gt=0, description="sensor pixel pitch (m); acA640: 7.4 um")
        image_dir: Path | None = Field(None, description="emulator only: serve the PNGs in this folder")

        @field_validator("ip")
        @classmethod
        def _ip(cls, v: str | None) -> str | None:
            if v is not None:
                try:
                    ipaddress.IPv4Address(v)
                except ValueError as exc:
                    raise ValueError(f"ip '{v}' is not an IPv4 address: {exc}") from None
            return v

        @field_validator("intrinsics_file")
        @classmethod
        def _intrinsics(cls, v: Path | None) -> Path | None:
            if v is not None:
                load_intrinsics(v)  # fail at config time, before any device opens
            return v

        @field_validator("image_dir")
        @classmethod
        def _images(cls, v: Path | None) -> Path | None:
            if v is not None:
                p = Path(v)
                if not p.is_dir():
                    raise ValueError(f"image_dir '{v}' is not a directory")
                if not sorted(p.glob("*.png")):
                    raise ValueError(f"image_dir '{v}' holds no .png files")
            return v

        @model_validator(mode="after")
        def _check(self) -> BaslerCamera.Params:
            if self.gain_db is not None and self.gain_raw is not None:
                raise ValueError("set gain_db or gain_raw, not both")
            return self

    params: Params

    def __init__(self, params: BackendParams | None = None, context: Any = None) -> None:
        super().__init__(params, context)
        self._pylon: ModuleType | None = None
        self._genicam: ModuleType | None = None
        self._cam: Any = None
        self._info: DeviceInfo | None = None
        self._intrinsics: Intrinsics | None = None
        self._calibrated = False
        self._tick_s = 1e-9
        self._skipped = 0

    # -- discovery ---------------------------------------------------------------------------
    @classmethod
    def find(cls) -> list[DeviceInfo]:
        """Cameras pylon enumerates now (emulated ones only if ``PYLON_CAMEMU`` is set)."""
        pylon, _ = load_pylon()
        return [_device_info(d) for d in pylon.TlFactory.GetInstance().EnumerateDevices()]

    def _enumerate(self, pylon: ModuleType) -> list[Any]:
        p = self.params
        if p.emulated == 0:
            return list(pylon.TlFactory.GetInstance().EnumerateDevices())
        # Stays set for the whole process: pylon needs it again to create/open the device.
        before = os.environ.get("PYLON_CAMEMU", "")
        if not before.isdigit() or int(before) < p.emulated:
            os.environ["PYLON_CAMEMU"] = str(p.emulated)
        devices = list(pylon.TlFactory.GetInstance().EnumerateDevices())
        if sum(str(d.GetDeviceClass()) == EMULATOR_CLASS for d in devices) < p.emulated:
            raise DriverError(
                f"basler: asked for {p.emulated} emulated camera(s) but pylon lists "
                f"{describe([_device_info(d) for d in devices])}; export PYLON_CAMEMU={p.emulated} "
                "before starting Python (some pylon versions read it only at start-up)"
            )
        return devices

    def _select(self, pylon: ModuleType) -> Any:
        p = self.params
        devices = self._enumerate(pylon)
        infos = [_device_info(d) for d in devices]
        if p.ip is not None:
            matches = [i for i, info in enumerate(infos) if info.extra.get("ip") == p.ip]
            if matches:
                di = devices[matches[0]]
            else:  # not in our subnet: GigE unicast discovery
                di = pylon.DeviceInfo()
                di.SetIpAddress(p.ip)
                di.SetDeviceClass("BaslerGigE")
            try:
                device = pylon.TlFactory.GetInstance().CreateDevice(di)
            except Exception as exc:
                raise DeviceNotFound(
                    f"basler: no GigE camera answers at {p.ip} ({exc}); attached: {describe(infos)}"
                ) from exc
            return device
        chosen = select_device(infos, backend="basler", serial=p.serial, what="Basler camera")
        return pylon.TlFactory.GetInstance().CreateDevice(devices[infos.index(chosen)])

    # -- lifecycle ---------------------------------------------------------------------------
    def _open(self) -> None:
        pylon, _ = self._pylon, self._genicam = load_pylon()
        p = self.params
        device = self._select(pylon)
        cam = pylon.InstantCamera(device)
        di = cam.GetDeviceInfo()
        if p.serial is not None and str(di.GetSerialNumber()) != p.serial:
            cam.DestroyDevice()
            raise DeviceNotFound(
                f"basler: the camera at {p.ip} has serial {di.GetSerialNumber()}, not {p.serial}"
            )
        try:
            cam.Open()
        except Exception as exc:
            raise DeviceNotFound(f"basler: cannot open camera: {exc} (in use by another process?)") from exc
        try:
            self._configure(cam, di, p)
            strategy = (
                pylon.GrabStrategy_LatestImageOnly
                if p.grab_strategy == "latest_only"
                else pylon.GrabStrategy_OneByOne
            )
            cam.StartGrabbing(strategy)
        except BaseException:
            cam.Close()
            self._cam = None
            raise
        self._cam = cam
        self._skipped = 0

    def _configure(self, cam: Any, di: Any, p: BaslerCamera.Params) -> None:
        is_emu = str(di.GetDeviceClass()) == EMULATOR_CLASS
        self._cam = cam
        width, height = int(self._node("Width").GetValue()), int(self._node("Height").GetValue())
        if p.image_dir is not None:
            if not is_emu:
                raise DriverError("basler: image_dir works only with the pylon camera emulator")
            width, height = self._serve_images(Path(p.image_dir))
        self._set_pixel_format(p.pixel_format)
        for key, (names, factor) in _NODES.items():
            value = getattr(p, key)
            if value is None:
                continue
            node = self._first_available(names)
            if node is None:
                if key in _GIGE_ONLY:
                    log.info("basler: %s ignored, camera has no %s node (not GigE)", key, names[0])
                    continue
                raise DriverError(f"basler: this camera has no {' / '.join(names)} node for {key}")
            if key == "frame_rate_hz":
                enable = self._first_available(("AcquisitionFrameRateEnable",))
                if enable is not None:
                    enable.SetValue(True)
            if key == "exposure_s":
                auto = self._first_available(("ExposureAuto",))
                if auto is not None and self._genicam_module().IsWritable(auto):
                    auto.SetValue("Off")
            self._set_number(node, key, value * factor)
        tick = self._first_available(("GevTimestampTickFrequency",))
        self._tick_s = 1.0 / float(tick.GetValue()) if tick is not None else 1e-9
        if p.intrinsics_file is not None:
            intr = load_intrinsics(p.intrinsics_file)
            if (intr.width, intr.height) != (width, height):
                raise IntrinsicsFileError(
                    f"intrinsics file {p.intrinsics_file} is for {intr.width}x{intr.height} but the camera "
                    f"delivers {width}x{height} images (ROI/binning changed?)"
                )
            self._intrinsics, self._calibrated = intr, True
        else:
            self._intrinsics = nominal_intrinsics(width, height, p.nominal_focal_length_m, p.pixel_size_m)
            self._calibrated = False
        self._info = self._make_info(di, p)

    def _serve_images(self, folder: Path) -> tuple[int, int]:
        """Point the emulator at ``folder``; returns the (common) PNG size."""
        import cv2  # opencv is a core dependency; only the emulator path needs it

        sizes = set()
        for png in sorted(folder.glob("*.png")):
            img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise DriverError(f"basler: cannot read emulator image {png}")
            sizes.add((img.shape[1], img.shape[0]))
        if len(sizes) != 1:
            raise DriverError(f"basler: emulator images in {folder} differ in size: {sorted(sizes)}")
        self._node("TestImageSelector").SetValue("Off")  # its test pattern would override the files
        self._node("ImageFileMode").SetValue("On")
        self._node("ImageFilename").SetValue(str(folder.resolve()))
        return sizes.pop()

    def _make_info(self, di: Any, p: BaslerCamera.Params) -> DeviceInfo:
        base = _device_info(di)
        fw = self._first_available(("DeviceFirmwareVersion",))
        extra = dict(base.extra)
        if self._calibrated:
            extra["calibration"] = f"file {p.intrinsics_file}"
        else:
            extra["calibration"] = (
                f"uncalibrated (nominal {p.nominal_focal_length_m * 1e3:g} mm lens, "
                f"{p.pixel_size_m * 1e6:g} um pixels)"
            )
        return DeviceInfo(
            backend="basler",
            model=base.model,
            serial=base.serial,
            firmware=str(fw.GetValue()) if fw is not None else "",
            extra=extra,
        )

    def _close(self) -> None:
        cam, self._cam = self._cam, None
        if cam is None:
            return
        try:
            if cam.IsGrabbing():
                cam.StopGrabbing()
        finally:
            cam.Close()

    # -- nodes ---------------------------------------------------------------------------------
    def _genicam_module(self) -> ModuleType:
        """``pypylon.genicam``, imported by ``open()``."""
        if self._genicam is None:
            raise DeviceNotOpen("basler: camera is not open; call open() or use 'with'")
        return self._genicam

    def _node(self, name: str) -> Any:
        node = self._first_available((name,))
        if node is None:
            raise DriverError(f"basler: camera has no '{name}' node")
        return node

    def _first_available(self, names: tuple[str, ...]) -> Any:
        nodemap = self._cam.GetNodeMap()
        for name in names:
            node = nodemap.GetNode(name)  # a proxy even for unknown names: check availability
            if self._genicam_module().IsAvailable(node):
                return node
        return None

    def _set_number(self, node: Any, key: str, value: float) -> None:
        genicam = self._genicam
        assert genicam is not None
        lo, hi = node.GetMin(), node.GetMax()
        if not lo <= value <= hi:
            raise DriverError(f"basler: {key} = {value:g} in node units is outside [{lo}, {hi}]")
        try:
            if isinstance(lo, int):
                inc = max(1, int(node.GetInc()))
                value = lo + round((value - lo) / inc) * inc
                node.SetValue(int(value))
            else:
                node.SetValue(float(value))
        except genicam.GenericException as exc:
            raise DriverError(f"basler: cannot set {key}: {exc}") from exc

    def _set_pixel_format(self, fmt: str) -> None:
        node = self._node("PixelFormat")
        symbols = list(node.GetSymbolics())
        for name in _PIXEL_FORMATS[fmt]:
            if name in symbols:
                node.SetValue(name)
                return
        raise DriverError(f"basler: camera has no {fmt} pixel format; it offers {', '.join(symbols)}")

    def settings(self) -> dict[str, float | int | str]:
        """Read back from the camera every configurable value it has (SI units)."""
        self._require_open()
        out: dict[str, float | int | str] = {"pixel_format": str(self._node("PixelFormat").GetValue())}
        for key, (names, factor) in _NODES.items():
            node = self._first_available(names)
            if node is not None:
                out[key] = node.GetValue() / factor if factor != 1.0 else node.GetValue()
        return out

    # -- information ---------------------------------------------------------------------------
    @property
    def calibrated(self) -> bool:
        """True when the intrinsics come from ``intrinsics_file``."""
        self._require_open()
        return self._calibrated

    # -- frames --------------------------------------------------------------------------------
    def _read(self, timeout: float) -> Frame:
        result = self._retrieve(max(1, round(timeout * 1000)))
        if result is None:
            self._check_alive()
            raise FrameTimeout(f"basler: no image within {timeout:.3f} s")
        return self._to_frame(result)

    def _latest(self) -> Frame | None:
        newest = None
        while True:
            result = self._retrieve(0)
            if result is None:
                break
            if newest is not None:
                newest.Release()
            newest = result
        if newest is None:
            self._check_alive()
            return None
        return self._to_frame(newest)

    def _retrieve(self, timeout_ms: int) -> Any:
        """A successful grab result, None on timeout; typed errors otherwise."""
        pylon = self._pylon
        assert pylon is not None
        if not self._cam.IsGrabbing():
            self._check_alive()
            raise DeviceDisconnected("basler: camera stopped grabbing")
        try:
            result = self._cam.RetrieveResult(timeout_ms, pylon.TimeoutHandling_Return)
        except Exception as exc:  # pylon raises genicam RuntimeException when the device goes away
            self._check_alive()
            raise DriverError(f"basler: grab error: {exc}") from exc
        if result is None or not result.IsValid():
            return None
        if not result.GrabSucceeded():
            code, text = result.GetErrorCode(), result.GetErrorDescription()
            result.Release()
            self._check_alive()
            raise FrameDropped(f"basler: grab failed (error 0x{code & 0xFFFFFFFF:08X}: {text})")
        return result

    def _check_alive(self) -> None:
        if self._cam is not None and self._cam.IsCameraDeviceRemoved():
            serial = self._info.serial if self._info else "?"
            raise DeviceDisconnected(f"basler: camera serial {serial} was removed (cable / power / network)")

    def _to_frame(self, result: Any) -> Frame:
        t_host = time.monotonic()
        p = self.params
        try:
            img = np.array(result.GetArray(), dtype=np.uint8, copy=True)
            self._skipped += int(result.GetNumberOfSkippedImages())
            index = int(result.GetImageNumber()) + self._skipped
            t_device = float(result.GetTimeStamp()) * self._tick_s
        finally:
            result.Release()
        if p.pixel_format == "BGR8":
            img = np.ascontiguousarray(img[..., ::-1])
        h, w = img.shape[:2]
        intr = self._intrinsics
        assert intr is not None
        if (w, h) != (intr.width, intr.height):
            if self._calibrated:
                raise IntrinsicsFileError(
                    f"basler: image is {w}x{h} but {p.intrinsics_file} is for {intr.width}x{intr.height}"
                )
            intr = self._intrinsics = nominal_intrinsics(w, h, p.nominal_focal_length_m, p.pixel_size_m)
        return Frame(color=img, depth=None, intrinsics=intr, index=index, t_host=t_host, t_device=t_device)


__all__ = ["BaslerCamera", "FrameDropped", "load_pylon", "nominal_intrinsics"]
