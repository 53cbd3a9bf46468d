"""Keep pylon and librealsense loadable in one process.

Measured here (pypylon 26.10, pyrealsense2 2.54.2): once pylon has enumerated
devices, its USB transport has loaded pylon's own ``pylon-libusb-1.0.27.so``,
and a *later* ``import pyrealsense2`` then dies with a segmentation fault while
loading its extension (it links the system ``libusb-1.0.so.0``). The other
order works. So the Basler backend imports pyrealsense2 (if installed) before
pylon enumerates, and the SR300 backend refuses to import it, with an
explanation, if pylon's libusb is already mapped into the process.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

PYLON_LIBUSB = "pylon-libusb"


def pylon_libusb_loaded() -> bool:
    """True if pylon's bundled libusb is mapped into this process (Linux ``/proc``)."""
    try:
        with open("/proc/self/maps") as maps:
            return any(PYLON_LIBUSB in line for line in maps)
    except OSError:  # not Linux: the conflict was only seen with Linux shared objects
        return False


def preload_librealsense() -> None:
    """Import pyrealsense2 now if it is installed, so it can still be used after pylon."""
    if "pyrealsense2" in sys.modules or pylon_libusb_loaded():
        return
    try:
        if importlib.util.find_spec("pyrealsense2") is None:
            return
        importlib.import_module("pyrealsense2")
    except ImportError:  # broken install (e.g. no libusb): the sr300 backend reports it
        pass
