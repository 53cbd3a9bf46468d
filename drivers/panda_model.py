"""Where the Panda URDF lives (the ``example-robot-data`` wheel; no downloads).

The wheel installs the robot descriptions under
``<site-packages>/cmeel.prefix/share/example-robot-data/robots/``. The URDF uses
``package://example-robot-data/robots/...`` mesh paths, so pass
``package_dirs()`` to pinocchio (``pin.buildModelsFromUrdf(urdf, package_dirs=...)``).
"""

from __future__ import annotations

import functools
import site
import sys
from pathlib import Path

from drivers.errors import BackendUnavailable

#: Name of the flange link (where the camera is mounted) in the URDF.
FLANGE_LINK = "panda_link8"
#: Name of the robot base link in the URDF.
BASE_LINK = "panda_link0"
#: The 7 arm joints (the two finger joints are locked by the kinematics code).
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")


@functools.cache
def share_dir() -> Path:
    """``.../cmeel.prefix/share`` of the installed example-robot-data wheel."""
    candidates = [*sys.path, *site.getsitepackages(), site.getusersitepackages()]
    for base in candidates:
        p = Path(base) / "cmeel.prefix" / "share"
        if (p / "example-robot-data" / "robots" / "panda_description").is_dir():
            return p
    raise BackendUnavailable(
        "Panda URDF not found: install the Python package 'example-robot-data' "
        "(pip install example-robot-data); it ships panda_description/urdf/panda.urdf"
    )


def panda_urdf_path() -> Path:
    """Absolute path of ``panda_description/urdf/panda.urdf``."""
    return share_dir() / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda.urdf"


def package_dirs() -> list[str]:
    """Package search dirs that resolve the URDF's ``package://`` mesh paths."""
    return [str(share_dir())]
