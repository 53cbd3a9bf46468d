"""A fake ``panda_py`` (panda-python's libfranka 0.9 bindings) for the Panda backend tests.

libfranka 0.9 cannot run here, so ``drivers.franka.PandaRobot`` is tested against
this stand-in. It mirrors the ``panda_py.libfranka`` API the backend uses and,
like libfranka, aborts with the real error strings when a sample breaks the
velocity / acceleration / jerk limits (finite differences of the samples it
receives, exactly as received). ``max_ratio`` keeps the largest ratio to the
limits it saw, ``aborted`` the error name of an abort. It is clocked by the test (lockstep,
``step(n)``) or free-running (``free_run()``).

The ``fake_libfranka`` fixture (``tests/drivers/conftest.py``) installs it in
``sys.modules`` for one test.
"""

from __future__ import annotations

import enum
import threading
import types

import numpy as np

from drivers.types import PANDA_LIMITS, PANDA_Q_READY

#: libfranka's control cycle (s).
CYCLE_S = 1e-3

#: ``PandaRobot.Params`` for a run against the fake (no realtime kernel, GIL interval untouched).
PANDA_FAKE_PARAMS = {
    "ip": "172.16.0.2",
    "realtime_config": "ignore",
    "command_timeout_s": 0.02,
    "gil_switch_interval_s": None,
}


class FakeLibfranka:
    """State shared by the fake module's classes (one per test)."""

    def __init__(self) -> None:
        self.connect_error: Exception | None = None
        self.reflex_at: tuple[int, str] | None = None  # (cycle, libfranka error message)
        self.lockstep = True
        self.sent: list[np.ndarray] = []
        self.finished_flags: list[bool] = []
        #: Largest |value| / limit over every received sample: velocity, acceleration, jerk.
        self.max_ratio = {"velocity": 0.0, "acceleration": 0.0, "jerk": 0.0}
        #: libfranka error name of the abort of the last motion (None: it ran to its end).
        self.aborted: str | None = None
        self.control_calls: list[tuple] = []
        self.collision_calls: list[tuple] = []
        self.recover_calls = 0
        self.q = PANDA_Q_READY.copy()
        self.dq = np.zeros(7)
        self._tick = threading.Semaphore(0)
        self._done = threading.Semaphore(0)
        self.in_control = threading.Event()

    def step(self, n: int = 1) -> None:
        """Lockstep: let the robot run ``n`` cycles and wait until they are done."""
        for _ in range(n):
            self._tick.release()
            assert self._done.acquire(timeout=2.0), "fake robot cycle did not complete"

    def free_run(self) -> None:
        self.lockstep = False
        self._tick.release()  # unblock a cycle that is waiting

    def module(self) -> tuple[types.ModuleType, types.ModuleType]:
        fake = self
        lf = types.ModuleType("panda_py.libfranka")

        class RealtimeConfig(enum.Enum):
            kEnforce = 0
            kIgnore = 1

        class ControllerMode(enum.Enum):
            kJointImpedance = 0
            kCartesianImpedance = 1

        class JointVelocities:
            def __init__(self, dq):
                dq = [float(x) for x in dq]
                if len(dq) != 7:
                    raise TypeError("JointVelocities needs 7 values")
                self.dq = dq
                self.motion_finished = False

        class Duration:
            def __init__(self, ms: int) -> None:
                self._ms = ms

            def to_sec(self) -> float:
                return self._ms / 1000.0

        class RobotState:
            def __init__(self, q, dq) -> None:
                self.q, self.dq = list(q), list(dq)

        class Robot:
            def __init__(self, address, realtime_config=RealtimeConfig.kIgnore, log_size=50):
                if fake.connect_error is not None:
                    raise fake.connect_error
                assert isinstance(realtime_config, RealtimeConfig)
                self.address = address

            def server_version(self) -> int:
                return 5

            def read_once(self):
                if fake.in_control.is_set():
                    raise RuntimeError("libfranka: attempted to read while a motion is running")
                return RobotState(fake.q, fake.dq)

            def set_collision_behavior(self, *args):
                fake.collision_calls.append(args)

            def automatic_error_recovery(self):
                fake.recover_calls += 1

            def stop(self):
                pass

            def control_joint_velocity(
                self, callback, controller_mode, limit_rate=True, cutoff_frequency=100.0
            ):
                assert isinstance(controller_mode, ControllerMode)
                fake.control_calls.append((controller_mode, limit_rate, cutoff_frequency))
                fake.aborted = None
                fake.in_control.set()
                try:
                    fake._control(callback, Duration, RobotState, JointVelocities)
                finally:
                    fake.in_control.clear()

        lf.RealtimeConfig, lf.ControllerMode, lf.JointVelocities = (
            RealtimeConfig,
            ControllerMode,
            JointVelocities,
        )
        lf.Duration, lf.RobotState, lf.Robot = Duration, RobotState, Robot
        pkg = types.ModuleType("panda_py")
        pkg.libfranka = lf
        return pkg, lf

    def _control(self, callback, duration_cls, state_cls, velocities_cls) -> None:
        """libfranka's joint-velocity loop with its necessary-condition checks."""
        v_prev, a_prev = np.zeros(7), np.zeros(7)
        cycle = 0
        L, tol = PANDA_LIMITS, 1 + 1e-6
        while True:
            if self.lockstep:
                self._tick.acquire()
            try:
                cmd = callback(state_cls(self.q, self.dq), duration_cls(0 if cycle == 0 else 1))
                assert isinstance(cmd, velocities_cls)
                v = np.array(cmd.dq)
                self.sent.append(v)
                self.finished_flags.append(cmd.motion_finished)
                a = (v - v_prev) / CYCLE_S
                j = (a - a_prev) / CYCLE_S
                if self.reflex_at is not None and cycle == self.reflex_at[0]:
                    self.aborted = "reflex"
                    raise RuntimeError(self.reflex_at[1])
                for key, value, limit, name in (
                    ("velocity", v, L.dq_max, "joint_motion_generator_velocity_limits_violation"),
                    ("acceleration", a, L.ddq_max, "joint_motion_generator_velocity_discontinuity"),
                    ("jerk", j, L.dddq_max, "joint_motion_generator_acceleration_discontinuity"),
                ):
                    ratio = float(np.max(np.abs(value) / limit))
                    self.max_ratio[key] = max(self.max_ratio[key], ratio)
                    if ratio > tol:
                        self.aborted = name
                        raise RuntimeError(
                            f'libfranka: Move command aborted: motion aborted by reflex! ["{name}"]'
                        )
                self.q = self.q + v * CYCLE_S
                self.dq = v
                v_prev, a_prev = v, a
                cycle += 1
                if cmd.motion_finished:
                    if np.any(np.abs(v) > 1e-6):
                        self.aborted = "finished_while_moving"
                        raise RuntimeError(
                            "libfranka: Motion finished commanded, but the robot is still moving!"
                        )
                    return
            finally:
                if self.lockstep:
                    self._done.release()
