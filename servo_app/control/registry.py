"""``LAWS``: the servo laws by config name (``servo.law``), resolved lazily.

Each law is a :class:`~servo_app.control.law.PoseServoLaw` subclass with a
``Params`` model; the config validates ``servo.<name>`` against it. Adding a law
is its own module, one line here, and its tests (see the README's worked example).
"""

from __future__ import annotations

from drivers.registry import Registry
from servo_app.control.law import PoseServoLaw

LAWS: Registry[type[PoseServoLaw]] = Registry(
    "law",
    {
        "pbvs": "servo_app.control.pbvs:PBVS",
        "pid": "servo_app.control.pid:PID",
        "fuzzy": "servo_app.control.fuzzy:Fuzzy",
    },
)
