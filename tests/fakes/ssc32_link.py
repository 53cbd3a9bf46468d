"""The SSC-32 emulator on a real pseudo-terminal, for the ``ssc32`` tests and the robot contract rig.

``EmulatorOnPty`` is what the ``ssc32_board`` fixture (``tests/drivers/conftest.py``)
yields: the emulator on the pty master and the slave path for ``SSC32Robot``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.agv_links import PtyPair, open_pty_pair
from drivers.ssc32 import SSC32Robot
from drivers.ssc32_emulator import EmulatorConfig, SSC32Emulator


def ssc32_params(port: str, **kw: Any) -> SSC32Robot.Params:
    """``SSC32Robot.Params`` for the test link: replies may take 1 s and open() 5 s (a loaded machine)."""
    base: dict[str, Any] = {
        "port": port,
        "reply_timeout_s": 1.0,
        "connect_timeout_s": 5.0,
        "readback_period_s": 0.05,
        "hold_timeout_s": 5.0,
    }
    return SSC32Robot.Params.model_validate(base | kw)


@dataclass
class EmulatorOnPty:
    """The emulator running on a pty master; ``path`` is the slave for ``SSC32Robot``."""

    emu: SSC32Emulator
    pty: PtyPair

    @property
    def path(self) -> str:
        return self.pty.path

    def close(self) -> None:
        self.emu.close()
        self.pty.close_slave()


def start_emulator(config: EmulatorConfig | None = None) -> EmulatorOnPty:
    """A new pty with the emulator running on its master."""
    pty = open_pty_pair()
    emu = SSC32Emulator(pty.master_fd, config)
    emu.start()
    return EmulatorOnPty(emu, pty)
