"""Headless GL backend choice (drivers.mujoco.gl) with monkeypatched library probes."""

from __future__ import annotations

import sys

import pytest

from drivers.errors import BackendUnavailable
from drivers.mujoco import gl


@pytest.fixture
def clean(monkeypatch):
    """No cached choice, no MUJOCO_GL/PYOPENGL_PLATFORM, PyOpenGL 'not imported yet'."""
    monkeypatch.setattr(gl, "_selected", None)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.delitem(sys.modules, "OpenGL", raising=False)
    return monkeypatch


def _probes(monkeypatch, egl: str | None, osmesa: str | None) -> None:
    monkeypatch.setitem(gl.PROBES, "egl", lambda: egl)
    monkeypatch.setitem(gl.PROBES, "osmesa", lambda: osmesa)


def test_prefers_egl_and_exports_the_choice(clean):
    _probes(clean, None, None)
    assert gl.select_backend() == "egl"
    import os

    assert os.environ["MUJOCO_GL"] == "egl"
    assert os.environ["PYOPENGL_PLATFORM"] == "egl"


def test_falls_back_to_osmesa_when_egl_is_missing(clean):
    _probes(clean, "libEGL.so.1 not loadable; Debian package: libegl1", None)
    assert gl.select_backend() == "osmesa"


def test_neither_names_the_missing_libraries(clean):
    _probes(
        clean,
        "libEGL.so.1 not loadable (x); Debian package: libegl1",
        "libOSMesa.so.8 not loadable (y); Debian package: libosmesa6",
    )
    with pytest.raises(BackendUnavailable) as exc:
        gl.select_backend()
    text = str(exc.value)
    assert "libEGL.so.1" in text and "libOSMesa.so.8" in text and "libosmesa6" in text and "libegl1" in text


def test_requested_backend_is_honoured_and_not_replaced(clean):
    clean.setenv("MUJOCO_GL", "osmesa")
    _probes(clean, None, "libOSMesa.so.8 not loadable; Debian package: libosmesa6")
    with pytest.raises(BackendUnavailable, match="libosmesa6"):
        gl.select_backend()


def test_unsupported_mujoco_gl_value(clean):
    clean.setenv("MUJOCO_GL", "glfw")
    _probes(clean, None, None)
    with pytest.raises(BackendUnavailable, match="not a headless backend"):
        gl.select_backend()


def test_pyopengl_platform_already_bound(clean):
    import types

    clean.setitem(sys.modules, "OpenGL", types.ModuleType("OpenGL"))
    clean.setenv("PYOPENGL_PLATFORM", "osmesa")
    _probes(clean, None, None)
    assert gl.select_backend() == "osmesa"  # egl would be preferred, but OpenGL is bound to osmesa
    clean.setattr(gl, "_selected", None)
    clean.setenv("MUJOCO_GL", "egl")
    with pytest.raises(BackendUnavailable, match="already imported"):
        gl.select_backend()


def test_real_probe_reports_a_missing_soname(monkeypatch):
    monkeypatch.setitem(gl.REQUIRED_LIBS, "osmesa", [(("libdoesnotexist_rgbd.so.9",), "libfake0")])
    reason = gl._probe_libs("osmesa")
    assert reason is not None and "libdoesnotexist_rgbd.so.9" in reason and "libfake0" in reason
