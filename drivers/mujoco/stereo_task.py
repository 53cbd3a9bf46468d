"""Paper 2's scene in the simulated cell: coloured cylinders on the table and a coloured gripper marker.

``sim.stereo_task`` (off by default, so the PBVS worlds are unchanged): with
``enabled``, ``objects`` are upright cylinders standing on the table (base frame,
z up, table top at z = 0; ``xy`` is the centre of the cylinder's foot, m) and
``marker`` is a sphere fixed to ``panda_link8`` at ``offset`` (flange frame, m) --
the coloured end-effector that the fixed stereo head (``sim.stereo``) sees. The
Panda stands in for paper 2's 7-DoF arm.

Colours are sRGB 0..255, chosen far apart in hue so an H-S classifier separates
them (paper 2: four coloured objects and a coloured gripper).
"""

from __future__ import annotations

import mujoco
import numpy as np
from pydantic import Field, field_validator

from drivers.device import BackendParams
from drivers.panda_model import FLANGE_LINK

#: Body / geom name prefixes in the compiled model.
OBJECT_PREFIX = "stereo_object_"
MARKER_GEOM = "gripper_marker"


class StereoObject(BackendParams):
    """One upright cylinder of paper 2's scene."""

    name: str = Field(..., min_length=1, description="class name (used by --object)")
    rgb: tuple[int, int, int] = Field(..., description="sRGB colour 0..255")
    xy: tuple[float, float] = Field(..., description="centre of its foot on the table, base frame, m")
    radius: float = Field(0.025, gt=0.005, le=0.1, description="m")
    height: float = Field(0.08, gt=0.01, le=0.3, description="m")

    @field_validator("rgb")
    @classmethod
    def _rgb(cls, v: tuple[int, int, int]) -> tuple[int, int, int]:
        if not all(0 <= c <= 255 for c in v):
            raise ValueError(f"got {list(v)}; expected three values in 0..255")
        return v

    def centre(self) -> np.ndarray:
        """The cylinder's centre in the base frame (m)."""
        return np.array([self.xy[0], self.xy[1], self.height / 2])

    def top(self) -> np.ndarray:
        """The centre of its top face in the base frame (m)."""
        return np.array([self.xy[0], self.xy[1], self.height])


def _default_objects() -> list[StereoObject]:
    return [
        StereoObject(name="red", rgb=(200, 40, 35), xy=(0.34, -0.32)),
        StereoObject(name="green", rgb=(40, 160, 60), xy=(0.46, -0.38)),
        StereoObject(name="blue", rgb=(40, 70, 200), xy=(0.58, -0.32)),
        StereoObject(name="cyan", rgb=(40, 190, 200), xy=(0.46, -0.24)),
    ]


class MarkerParams(BackendParams):
    """The coloured sphere on the gripper."""

    name: str = Field("marker", min_length=1, description="class name of the marker")
    rgb: tuple[int, int, int] = Field((120, 40, 200), description="sRGB colour 0..255 (violet)")
    radius: float = Field(0.018, gt=0.005, le=0.05, description="m")
    offset: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.16),
        description="sphere centre in the flange frame (panda_link8), m: between the fingers",
    )


class StereoTaskParams(BackendParams):
    """``sim.stereo_task``: paper 2's objects and gripper marker (off by default)."""

    enabled: bool = Field(False, description="add the cylinders and the gripper marker to the world")
    objects: list[StereoObject] = Field(default_factory=_default_objects, description="the cylinders")
    marker: MarkerParams = Field(default_factory=MarkerParams, description="the gripper marker")

    @field_validator("objects")
    @classmethod
    def _unique(cls, v: list[StereoObject]) -> list[StereoObject]:
        names = [o.name for o in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"object names must be unique, got {dup} more than once")
        return v

    def object(self, name: str) -> StereoObject:
        """The object called ``name``; ``KeyError`` naming the choices otherwise."""
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"no object {name!r}; the scene has {[o.name for o in self.objects]}")


def add_stereo_task(spec: mujoco.MjSpec, p: StereoTaskParams, rgba) -> None:
    """Add the cylinders (static, no collisions) and the marker (on the flange) to ``spec``.

    ``rgba``: the scene's colour helper (sRGB 0..255 -> MuJoCo rgba).
    """
    if not p.enabled:
        return
    for o in p.objects:
        g = spec.worldbody.add_geom()
        g.name = OBJECT_PREFIX + o.name
        g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        g.size = [o.radius, o.height / 2, 0.0]
        g.pos = [float(v) for v in o.centre()]
        g.rgba = rgba(o.rgb)
        g.contype, g.conaffinity = 0, 0
    m = p.marker
    g = spec.body(FLANGE_LINK).add_geom()
    g.name = MARKER_GEOM
    g.type = mujoco.mjtGeom.mjGEOM_SPHERE
    g.size = [m.radius, 0.0, 0.0]
    g.pos = [float(v) for v in m.offset]
    g.rgba = rgba(m.rgb)
    g.contype, g.conaffinity = 0, 0
