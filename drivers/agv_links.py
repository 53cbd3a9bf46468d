"""Byte links for the AGV end of the serial protocol: a raw fd (pty master), a pyserial port, a pty pair.

Used by the AGV program (``drivers.agv_pi``, on a serial port) and the firmware
simulator (``drivers.agv_firmware_sim``, usually on a pseudo-terminal).
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import time
import tty
from dataclasses import dataclass
from typing import Protocol

#: Line speeds (baud) both ends accept.
STANDARD_BAUDS = (
    1200,
    2400,
    4800,
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    921600,
    1000000,
)


class ByteLink(Protocol):
    """What the AGV end needs from its end of the line."""

    def read_available(self, timeout_s: float) -> bytes:
        """Bytes received so far, waiting up to ``timeout_s`` (s) for the first one; b"" if none."""
        ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class FdLink:
    """A raw file descriptor (pty master, or any tty fd)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def read_available(self, timeout_s: float) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], max(timeout_s, 0.0))
        if not ready:
            return b""
        try:
            return os.read(self.fd, 4096)
        except OSError as exc:
            if exc.errno != errno.EIO:  # EIO: no process has the slave open right now
                raise
            time.sleep(max(timeout_s, 0.001))
            return b""

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


class SerialLink:
    """A pyserial port (the Raspberry Pi's UART, or a USB-serial adapter)."""

    def __init__(self, port: str, baud: int) -> None:
        import serial  # pyserial is a core dependency; imported here to keep the module light

        self._ser = serial.Serial(port, baud, timeout=0.0)

    def read_available(self, timeout_s: float) -> bytes:
        if not self._ser.in_waiting:
            select.select([self._ser.fileno()], [], [], max(timeout_s, 0.0))
        data: bytes = self._ser.read(self._ser.in_waiting)
        return data

    def write(self, data: bytes) -> None:
        self._ser.write(data)

    def close(self) -> None:
        self._ser.close()


@dataclass
class PtyPair:
    """A pseudo-terminal in raw mode: ``master_fd`` for the AGV end, ``path`` for the host.

    The slave end is kept open here (``slave_fd``) so the master never sees EIO
    while the host has not opened it yet or reopens it.
    """

    master_fd: int
    slave_fd: int
    path: str

    def close_slave(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.slave_fd)


def open_pty_pair() -> PtyPair:
    """Create a raw-mode pty (no echo, no line editing) before anyone opens the slave.

    Raw mode matters: with the default canonical mode the slave would echo the
    AGV end's output back to it.
    """
    master_fd, slave_fd = os.openpty()
    tty.setraw(slave_fd)
    return PtyPair(master_fd, slave_fd, os.ttyname(slave_fd))
