"""Headless OpenGL for MuJoCo: pick ``egl`` or ``osmesa`` and explain failures.

MuJoCo's Python renderer needs an OpenGL context. On a machine without a
display there are two headless options (both are software llvmpipe on a CPU
machine):

* ``egl``: Debian packages ``libegl1`` + ``libegl-mesa0`` + ``libgl1`` (present on a
  stock image), loaded through PyOpenGL's EGL platform;
* ``osmesa``: Debian package ``libosmesa6`` (``libOSMesa.so.8``).

``select_backend()`` honours ``MUJOCO_GL`` when it names one of them, otherwise
tries ``egl`` then ``osmesa``. A candidate is usable when its shared libraries
load (cheap ``ctypes`` probes without side effects). The choice is written to
``MUJOCO_GL`` and ``PYOPENGL_PLATFORM`` (PyOpenGL binds its platform at first
import, so once ``OpenGL`` is imported only that platform is possible). When
nothing works, ``BackendUnavailable`` names every missing library and the
Debian package that provides it.

``gl_context_class()`` returns the ``GLContext`` class of the chosen backend by
importing ``mujoco.egl`` / ``mujoco.osmesa`` directly, so it works whatever
``MUJOCO_GL`` was when ``mujoco`` itself was first imported.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Callable
from typing import Literal

from drivers.errors import BackendUnavailable

GLBackend = Literal["egl", "osmesa"]

#: Libraries each backend loads, as (soname candidates, Debian package).
REQUIRED_LIBS: dict[str, list[tuple[tuple[str, ...], str]]] = {
    "egl": [
        (("libEGL.so.1", "libEGL.so"), "libegl1 (and libegl-mesa0 for the Mesa driver)"),
        (("libOpenGL.so.0", "libGL.so.1", "libOpenGL.so", "libGL.so"), "libopengl0 or libgl1"),
    ],
    "osmesa": [
        (("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"), "libosmesa6"),
    ],
}

#: Search order when ``MUJOCO_GL`` does not name a headless backend.
DEFAULT_ORDER: tuple[GLBackend, ...] = ("egl", "osmesa")

#: ``MUJOCO_GL`` / ``PYOPENGL_PLATFORM`` value -> the headless backend it names.
_BY_NAME: dict[str, GLBackend] = {"egl": "egl", "osmesa": "osmesa"}


def _load_any(sonames: tuple[str, ...]) -> str | None:
    """Load the first loadable soname; ``None`` on success, else the last error text."""
    last = ""
    for name in sonames:
        try:
            ctypes.CDLL(name)
            return None
        except OSError as exc:
            last = str(exc)
    return last or f"none of {', '.join(sonames)} could be loaded"


def _probe_libs(backend: str) -> str | None:
    """``None`` when every library of ``backend`` loads, else why not (names the package)."""
    missing = []
    for sonames, package in REQUIRED_LIBS[backend]:
        err = _load_any(sonames)
        if err is not None:
            missing.append(f"{sonames[0]} not loadable ({err}); Debian package: {package}")
    return "; ".join(missing) if missing else None


def _probe_egl() -> str | None:
    return _probe_libs("egl")


def _probe_osmesa() -> str | None:
    return _probe_libs("osmesa")


#: name -> probe returning ``None`` (usable) or a human-readable reason. Tests monkeypatch this.
PROBES: dict[str, Callable[[], str | None]] = {"egl": _probe_egl, "osmesa": _probe_osmesa}

_selected: GLBackend | None = None


def select_backend(force: bool = False) -> GLBackend:
    """Choose the headless GL backend (cached); see the module docstring.

    Args:
        force: ignore the cached choice and probe again.

    Raises:
        BackendUnavailable: ``MUJOCO_GL`` names an unsupported value, or no
            candidate's libraries load (the message names them).
    """
    global _selected
    if _selected is not None and not force:
        return _selected
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    locked = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower() if "OpenGL" in sys.modules else ""
    if requested in _BY_NAME:
        candidates: tuple[GLBackend, ...] = (_BY_NAME[requested],)
    elif requested in ("", "enable", "enabled", "on", "true", "1"):
        candidates = DEFAULT_ORDER
    else:
        raise BackendUnavailable(
            f"MUJOCO_GL={requested!r} is not a headless backend; the simulator renders with "
            "MUJOCO_GL=egl (Debian libegl1) or MUJOCO_GL=osmesa (Debian libosmesa6)"
        )
    if locked:
        if locked not in candidates:
            raise BackendUnavailable(
                f"PyOpenGL was already imported with PYOPENGL_PLATFORM={locked!r}, which is not "
                f"among {list(candidates)}; set MUJOCO_GL before anything imports OpenGL"
            )
        candidates = (_BY_NAME[locked],)
    reasons: dict[str, str] = {}
    for name in candidates:
        reason = PROBES[name]()
        if reason is None:
            os.environ.setdefault("MUJOCO_GL", name)
            os.environ.setdefault("PYOPENGL_PLATFORM", name)
            _selected = name
            return _selected
        reasons[name] = reason
    detail = " | ".join(f"{k}: {v}" for k, v in reasons.items())
    raise BackendUnavailable(
        "no headless OpenGL for MuJoCo rendering: " + detail + ". Install libegl1 + libgl1 (for "
        "MUJOCO_GL=egl) or libosmesa6 (for MUJOCO_GL=osmesa)."
    )


def gl_context_class() -> type:
    """The ``GLContext`` class of the selected backend (imports ``mujoco.egl``/``mujoco.osmesa``)."""
    backend = select_backend()
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
    except ImportError as exc:
        hint = "libegl1 libgl1" if backend == "egl" else "libosmesa6"
        raise BackendUnavailable(
            f"MuJoCo {backend} rendering failed to initialise: {exc}. Debian package(s): {hint}; "
            "or try the other backend with MUJOCO_GL=osmesa / MUJOCO_GL=egl."
        ) from exc
    return GLContext


def create_context(width: int, height: int):
    """Create and return a current ``GLContext`` of at least ``width`` x ``height`` px."""
    cls = gl_context_class()
    try:
        ctx = cls(width, height)
        ctx.make_current()
    except Exception as exc:  # EGL/OSMesa raise ImportError/RuntimeError/GLError
        backend = select_backend()
        other = "osmesa" if backend == "egl" else "egl"
        raise BackendUnavailable(
            f"could not create a MuJoCo {backend} OpenGL context ({type(exc).__name__}: {exc}); "
            f"try MUJOCO_GL={other}"
        ) from exc
    return ctx
