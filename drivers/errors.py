"""Typed errors raised by every device backend.

Callers (the servo loop, the CLI) catch these by type; the message is meant for
a human and always names the device and what to do next.
"""

from __future__ import annotations


class DriverError(Exception):
    """Base class of every error raised by ``drivers``."""


class BackendUnavailable(DriverError):
    """A backend's vendor package or system library is missing.

    Raised lazily, when the backend is opened, never at ``import drivers``.
    """


class DeviceNotFound(DriverError):
    """No device matches the requested model / serial / address."""


class FrameTimeout(DriverError):
    """No frame arrived within the requested timeout (seconds)."""


class DeviceDisconnected(DriverError):
    """The device went away (USB unplugged, link lost, emulator closed)."""


class DeviceNotOpen(DriverError):
    """A method that needs an open device was called before ``open()``."""


class NotActive(DriverError):
    """A motion command reached an arm that is open but not activated (or already deactivated).

    Call ``Robot.activate()`` first: only an active arm accepts commands.
    """


class RobotError(DriverError):
    """The arm is in an error state (reflex, limit violation, communication).

    ``recover()`` must be called before new motion is accepted.
    """


class LimitViolation(RobotError):
    """A command would exceed a joint limit; the command was not executed."""


class ProtocolError(DriverError):
    """Malformed bytes from a serial/network peer (the AGV link)."""
