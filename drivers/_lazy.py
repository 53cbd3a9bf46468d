"""Lazy import of vendor libraries with errors that say what to install."""

from __future__ import annotations

import importlib
from types import ModuleType

from drivers.errors import BackendUnavailable


def require(module: str, *, pip: str, backend: str, system_hint: str = "") -> ModuleType:
    """Import ``module`` or raise ``BackendUnavailable`` naming what is missing.

    Args:
        module: import name, e.g. ``"pyrealsense2"``.
        pip: the PyPI requirement that provides it, e.g. ``"pyrealsense2==2.54.2.5684"``.
        backend: the backend that needs it (for the message).
        system_hint: extra advice when a shared library is missing.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        text = str(exc)
        if ".so" in text or "shared object" in text:
            raise BackendUnavailable(
                f"backend '{backend}' needs the system library behind {module}: {text}. {system_hint}".strip()
            ) from exc
        raise BackendUnavailable(
            f"backend '{backend}' needs the Python package '{pip}' "
            f"(pip install '{pip}'); import {module} failed: {text}"
        ) from exc
