"""Read and write camera intrinsics files (YAML or JSON).

A planar camera (the Basler) has no factory calibration, so pose estimation
needs a file produced by a calibration. Two layouts are accepted:

* **flat** (what :func:`save_intrinsics` writes)::

      fx: 1081.1        # pixels
      fy: 1081.1
      cx: 329.0         # pixels, OpenCV convention (centre of the top-left pixel is 0,0)
      cy: 246.5
      width: 659        # pixels
      height: 494
      model: plumb_bob  # none | plumb_bob | brown_conrady | inverse_brown_conrady
      coeffs: [k1, k2, p1, p2, k3]   # OpenCV order; "distortion" is accepted as an alias

  ``model`` defaults to ``plumb_bob`` when coefficients are given, else ``none``.

* **ROS camera_info / OpenCV calibration YAML**::

      image_width: 659
      image_height: 494
      camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
      distortion_model: plumb_bob
      distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}

The file type is chosen by suffix: ``.json`` is JSON, anything else YAML.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError, model_validator

from drivers.device import BackendParams
from drivers.errors import DriverError
from drivers.types import Intrinsics


class IntrinsicsFileError(DriverError, ValueError):
    """An intrinsics file is missing, unreadable, or does not describe a valid camera."""


_ROS_MODELS = {"plumb_bob": "plumb_bob", "rational_polynomial": "plumb_bob", "none": "none"}


class PinholeParams(BackendParams):
    """The pinhole part of a camera's parameters (pixels, OpenCV convention: pixel centres at integers).

    Backends and test cameras that take intrinsics as config keys inherit these
    fields (``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy``; defaults: a
    nominal SR300 colour stream at 640x480) and get :meth:`intrinsics`.
    """

    width: int = Field(640, gt=0, description="image width (px)")
    height: int = Field(480, gt=0, description="image height (px)")
    fx: float = Field(617.0, gt=0, description="focal length along x (px)")
    fy: float = Field(617.0, gt=0, description="focal length along y (px)")
    cx: float = Field(319.5, description="principal point x (px)")
    cy: float = Field(239.5, description="principal point y (px)")

    def intrinsics(self) -> Intrinsics:
        """These fields as distortion-free :class:`~drivers.types.Intrinsics`."""
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height)

    @classmethod
    def of(cls, intrinsics: Intrinsics) -> dict[str, Any]:
        """Keyword arguments of these fields for ``intrinsics`` (to build a params model)."""
        return {k: getattr(intrinsics, k) for k in ("width", "height", "fx", "fy", "cx", "cy")}


class _FlatIntrinsics(PinholeParams):
    width: int = Field(gt=0, description="image width (pixels)")
    height: int = Field(gt=0, description="image height (pixels)")
    fx: float = Field(gt=0, description="focal length along x (pixels)")
    fy: float = Field(gt=0, description="focal length along y (pixels)")
    cx: float = Field(description="principal point x (pixels)")
    cy: float = Field(description="principal point y (pixels)")
    model: Literal["none", "plumb_bob", "brown_conrady", "inverse_brown_conrady"] | None = None
    coeffs: list[float] | None = Field(default=None, description="distortion, OpenCV order")
    distortion: list[float] | None = Field(default=None, description="alias of coeffs")

    @model_validator(mode="after")
    def _check(self) -> _FlatIntrinsics:
        if self.coeffs is not None and self.distortion is not None:
            raise ValueError("give either 'coeffs' or 'distortion', not both")
        coeffs = self.coeffs if self.coeffs is not None else self.distortion
        if coeffs is not None and len(coeffs) not in (4, 5, 8, 12, 14):
            raise ValueError(f"distortion needs 4, 5, 8, 12 or 14 coefficients (OpenCV), got {len(coeffs)}")
        if not (0 <= self.cx < self.width and 0 <= self.cy < self.height):
            raise ValueError(
                f"principal point ({self.cx}, {self.cy}) px lies outside the {self.width}x{self.height} image"
            )
        return self

    def to_intrinsics(self) -> Intrinsics:
        coeffs = self.coeffs if self.coeffs is not None else self.distortion
        model = self.model or ("plumb_bob" if coeffs and any(coeffs) else "none")
        dist = tuple(float(c) for c in coeffs) if coeffs is not None else (0.0,) * 5
        return replace(self.intrinsics(), model=model, coeffs=dist)


def _from_ros(doc: dict[str, Any]) -> dict[str, Any]:
    """Flatten a ROS camera_info / OpenCV YAML document into the flat layout."""
    try:
        k = doc["camera_matrix"]["data"]
        if len(k) != 9:
            raise ValueError(f"camera_matrix.data must have 9 numbers, got {len(k)}")
        flat: dict[str, Any] = {
            "fx": k[0],
            "fy": k[4],
            "cx": k[2],
            "cy": k[5],
            "width": doc["image_width"],
            "height": doc["image_height"],
        }
    except (KeyError, TypeError) as exc:
        raise ValueError(f"ROS camera_info layout is missing {exc}") from None
    if "distortion_coefficients" in doc:
        flat["coeffs"] = doc["distortion_coefficients"]["data"]
    ros_model = doc.get("distortion_model")
    if ros_model is not None:
        if ros_model not in _ROS_MODELS:
            raise ValueError(
                f"distortion_model '{ros_model}' not supported; use one of {sorted(_ROS_MODELS)}"
            )
        flat["model"] = _ROS_MODELS[ros_model]
    return flat


def load_intrinsics(path: str | Path) -> Intrinsics:
    """Intrinsics from a YAML/JSON file (either layout above).

    Raises:
        IntrinsicsFileError: naming the file and the bad key/value.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise IntrinsicsFileError(f"intrinsics file {p}: cannot read it ({exc.strerror or exc})") from exc
    try:
        doc = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise IntrinsicsFileError(f"intrinsics file {p}: not valid {p.suffix or 'YAML'}: {exc}") from exc
    if not isinstance(doc, dict):
        raise IntrinsicsFileError(
            f"intrinsics file {p}: expected a mapping of keys, got {type(doc).__name__}"
        )
    try:
        return intrinsics_from_dict(doc)
    except ValueError as exc:
        raise IntrinsicsFileError(f"intrinsics file {p}: {str(exc).removeprefix('intrinsics: ')}") from None


def intrinsics_to_dict(intrinsics: Intrinsics) -> dict[str, Any]:
    """``intrinsics`` as plain data in the flat layout (what :func:`save_intrinsics` writes)."""
    return {
        "fx": float(intrinsics.fx),
        "fy": float(intrinsics.fy),
        "cx": float(intrinsics.cx),
        "cy": float(intrinsics.cy),
        "width": int(intrinsics.width),
        "height": int(intrinsics.height),
        "model": intrinsics.model,
        "coeffs": [float(c) for c in intrinsics.coeffs],
    }


def intrinsics_from_dict(data: Mapping[str, Any]) -> Intrinsics:
    """Inverse of :func:`intrinsics_to_dict` (either layout above).

    Raises:
        ValueError: naming the bad key and value.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"intrinsics: expected a mapping of fx, fy, cx, cy, width, height, got {data!r:.60}")
    try:
        flat = _from_ros(dict(data)) if "camera_matrix" in data else dict(data)
        return _FlatIntrinsics.model_validate(flat).to_intrinsics()
    except ValidationError as exc:
        problems = []
        for e in exc.errors():
            key = ".".join(str(x) for x in e["loc"]) or "(mapping)"
            if e["type"] == "missing":
                problems.append(f"missing key {key!r}")
            else:
                problems.append(f"{key}: {e['msg']} (got {e.get('input')!r})")
        raise ValueError(f"intrinsics: {'; '.join(problems)}") from None


def save_intrinsics(path: str | Path, intrinsics: Intrinsics) -> Path:
    """Write ``intrinsics`` in the flat layout (JSON if the suffix is ``.json``, else YAML)."""
    p = Path(path)
    doc = intrinsics_to_dict(intrinsics)
    p.write_text(
        json.dumps(doc, indent=2) if p.suffix.lower() == ".json" else yaml.safe_dump(doc, sort_keys=False)
    )
    return p
