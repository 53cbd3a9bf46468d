"""Franka arms in joint-velocity control: ``PandaRobot`` (backend ``panda``) and ``FR3Robot`` (``fr3``).

Which library talks to which robot:

* Panda / FER (system >= 4.2.1) needs libfranka 0.9.x, shipped by the PyPI
  package ``panda-python`` (import ``panda_py``); libfranka >= 0.10 is FR3-only.
* FR3 uses the official bindings ``pylibfranka`` (libfranka 0.21 here).
  A wrong pairing fails at connect; the error says which backend to use.

Control design (both backends, shared in ``_FrankaArm``)
---------------------------------------------------------
The servo stack calls ``command_velocity`` at ~1 kHz with samples it already
jerk-limited. The backend runs the robot's 1 kHz loop in a dedicated thread
that is clocked by the robot, and ``command_velocity`` only queues the sample
(``drivers.velocity_follower.VelocityFollower``; O(1), no I/O, never blocks).
Each robot cycle the loop thread takes the next queued sample and sends it
unchanged when it is within the acceleration/jerk limits; a late or missing
sample is bridged with a ruckig jerk-limited step towards the last command, no
sample for ``command_timeout_s`` decelerates to zero, a jump is re-joined with
ruckig, and ``stop()`` is a ruckig deceleration to rest followed by
``motion_finished``. Every sample on the wire therefore meets libfranka's
necessary conditions (|dq|, |ddq|, |dddq| limits), whatever the caller does.
The 1 kHz loop checks that once more on the exact values it hands to libfranka
(``drivers.velocity_follower.WireCheck``, after every transformation, the zero
substitution included): a sample over a limit puts the arm in the error state
``wire_limit_violation`` and starts the jerk-limited stop. ``wire_stats()``
reports the largest velocity / acceleration / jerk ratio of the last motion.

Panda: why ``libfranka.Robot.control_joint_velocity(callback)`` and not
``panda_py.controllers.IntegratedVelocity``:

* ``control_joint_velocity`` uses libfranka's joint-velocity motion generator,
  the interface the servo stack's jerk-limited samples are made for, with
  libfranka's own ``limit_rate`` and low-pass filter (``cutoff_frequency_hz``)
  as a second safety net. ``IntegratedVelocity`` instead integrates velocities
  into a joint-impedance torque controller (different dynamics, gains to tune,
  no rate limiting of the commanded stream).
* Safe behaviour on a missing/late sample needs logic *every* cycle.
  ``IntegratedVelocity`` keeps integrating the last velocity in C++ forever if
  Python stalls, so it cannot implement ``command_timeout_s``; the callback can.
* The cost is that the callback runs Python once per millisecond; it does
  ~35-50 us of work (measured here, wire check included; no I/O, no locks
  held by the caller). To keep the GIL from delaying it, opening the arm lowers
  ``sys.setswitchinterval`` to ``gil_switch_interval_s`` (default 0.2 ms;
  restored on close), and heavy perception belongs in another process. A
  missed cycle surfaces as ``communication_constraints_violation`` with advice.

FR3: pylibfranka's ``start_joint_velocity_control`` + ``readOnce``/``writeOnce``
loop in the same dedicated thread, with the same follower.

Errors: libfranka exceptions become ``DeviceNotFound`` (cannot connect, wrong
robot generation, FCI not active), ``DeviceDisconnected`` (network lost while
moving) or ``RobotError`` with the libfranka error name (``error()``) and advice;
``recover()`` runs automatic error recovery.

Exact zeros are sent as ``ZERO_VELOCITY_EPS`` while a motion is active (franka_ros
users report that holding an exact zero velocity triggered communication errors);
the final sample of a motion is exactly zero. The follower applies the
substitution itself, decides tracking on the substituted values and plans its
own steps with room for it, so the substitution cannot push a sample over a
limit (see ``drivers.velocity_follower``).
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Iterator
from types import ModuleType
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from drivers._lazy import require
from drivers.device import BackendContext, BackendParams
from drivers.errors import (
    BackendUnavailable,
    DeviceDisconnected,
    DeviceNotFound,
    DeviceNotOpen,
    DriverError,
    RobotError,
)
from drivers.robot import Robot
from drivers.types import PANDA_JOINT_NAMES, PANDA_LIMITS, DeviceInfo, RobotLimits, RobotState
from drivers.velocity_follower import StreamStats, VelocityFollower, WireCheck, WireStats

log = logging.getLogger(__name__)

#: Sent instead of an exact zero joint velocity while a motion runs (rad/s).
ZERO_VELOCITY_EPS = 1e-6
#: libfranka's control cycle (s).
CONTROL_PERIOD_S = 1e-3
#: Error name of a sample that broke a limit on the wire (the backend's own last check).
WIRE_LIMIT_VIOLATION = "wire_limit_violation"

#: FR3 joint limits, "Limits for Franka Research 3" table of the FCI docs
#: (frankarobotics.github.io/docs/robot_specifications.html). The nominal
#: velocity limits only hold away from the position limits (position-based
#: velocity limits), so ``FR3Robot`` defaults to the documented *rectangular*
#: box, inside which the velocity limits hold everywhere. Both share the
#: acceleration (10 rad/s^2) and jerk (5000 rad/s^3) limits.
FR3_LIMITS_NOMINAL = RobotLimits(
    q_min=np.array([-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508]),
    q_max=np.array([2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508]),
    dq_max=np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]),
    ddq_max=np.full(7, 10.0),
    dddq_max=np.full(7, 5000.0),
)
FR3_LIMITS_RECTANGULAR = dataclasses.replace(
    FR3_LIMITS_NOMINAL,
    q_min=np.array([-2.3476, -1.5454, -2.4937, -2.7714, -2.5100, 0.7773, -2.7045]),
    q_max=np.array([2.3476, 1.5454, 2.4937, -0.4226, 2.5100, 4.2841, 2.7045]),
    dq_max=np.array([2.0, 1.0, 1.5, 1.25, 3.0, 1.5, 3.0]),
)
FR3_JOINT_NAMES = tuple(f"fr3_joint{i}" for i in range(1, 8))


# -- libfranka error translation -----------------------------------------------------------------

_ERROR_HINTS: dict[str, str] = {
    "joint_motion_generator_velocity_discontinuity": (
        "the commanded joint velocity jumped between two 1 ms cycles; every sample must respect the "
        "acceleration and jerk limits"
    ),
    "joint_motion_generator_acceleration_discontinuity": (
        "the commanded joint acceleration jumped between two 1 ms cycles (jerk limit exceeded)"
    ),
    "joint_motion_generator_velocity_limits_violation": "a commanded joint velocity exceeded its limit",
    "joint_velocity_violation": "a joint moved faster than its velocity limit",
    "joint_motion_generator_position_limits_violation": "a joint was commanded beyond its position limit",
    "joint_position_limits_violation": "a joint reached its position limit; move it back in guiding mode",
    "communication_constraints_violation": (
        "the 1 kHz loop missed cycles (a cycle may take ~0.5 ms): keep perception out of the control "
        "process, use a PREEMPT_RT kernel with realtime_config='enforce', a direct Ethernet link, and "
        "check with libfranka's communication_test"
    ),
    "cartesian_reflex": "collision/contact reflex (external force above the collision thresholds)",
    "joint_reflex": "collision/contact reflex (joint torque above the collision thresholds)",
    "self_collision_avoidance_violation": "the arm would collide with itself",
    "power_limit_violation": "the power limit was exceeded",
    "tau_j_range_violation": "a joint torque left its range (singularity or heavy load?)",
    "instability_detected": "instability detected (check load / impedance settings)",
}

_INCOMPATIBLE = re.compile(r"server version:\s*(\d+),\s*library version:\s*(\d+)")
_NAMES = re.compile(r"\[([^\]]*)\]")


def _error_names(message: str) -> list[str]:
    m = _NAMES.search(message)
    return re.findall(r'"?([a-z][a-z0-9_]+)"?', m.group(1)) if m else []


def translate_franka_error(
    exc: BaseException, *, backend: str, ip: str, during: str
) -> tuple[DriverError, str]:
    """Map a libfranka exception to ``(driver error, libfranka-style error name)``.

    Args:
        exc: the exception raised by panda_py / pylibfranka (RuntimeError subclasses).
        backend: ``"panda"`` or ``"fr3"`` (selects the wrong-generation hint).
        ip: robot address (for the message).
        during: ``"connect"`` or ``"control"``.
    """
    msg = str(exc)
    other = "fr3" if backend == "panda" else "panda"
    where = f"Franka at {ip} (backend '{backend}')"
    server = getattr(exc, "server_version", None)
    m = _INCOMPATIBLE.search(msg)
    if m:
        server = int(m.group(1))
    if server is not None or "incompatible library version" in msg.lower() or "incorrect object size" in msg:
        is_fr3 = (server is None and backend == "panda") or (server is not None and server >= 6)
        robot = "an FR3 (libfranka >= 0.10)" if is_fr3 else "a Panda/FER (libfranka 0.9.x)"
        version = (
            f"server protocol version {server}" if server is not None else "a different protocol version"
        )
        return DeviceNotFound(
            f"{where} speaks {version}: this robot looks like {robot}; use backend '{other}' "
            f"(libfranka: {msg})"
        ), "incompatible_version"
    low = msg.lower()
    if "realtime" in low or "real-time" in low:
        return BackendUnavailable(
            f"{where}: {msg}. Run on a PREEMPT_RT kernel with realtime privileges, or set "
            "realtime_config: ignore (testing only)"
        ), "realtime_unavailable"
    if "fci refused" in low or "enable fci" in low:
        return DeviceNotFound(
            f"{where} refused the FCI connection: unlock the joints and activate FCI in Desk "
            f"(libfranka: {msg})"
        ), "fci_refused"
    network = type(exc).__name__ == "NetworkException" or any(
        k in low for k in ("connection", "host not found", "timeout", "network", "udp receive", "tcp")
    )
    if during == "connect" and network:
        return DeviceNotFound(
            f"no {where}: {msg}. Check the IP shown in Desk, the Ethernet cable and 'ping {ip}'"
        ), "network_error"
    names = _error_names(msg)
    if names:
        name = names[0]
        hint = _ERROR_HINTS.get(name, "see the libfranka error list")
        return RobotError(f"{where}: {name}: {hint}; call recover() (libfranka: {msg})"), name
    if network:
        return DeviceDisconnected(f"lost the connection to the {where}: {msg}"), "network_error"
    if "still moving" in low:
        return RobotError(
            f"{where}: motion ended while the robot was still moving; call recover() ({msg})"
        ), ("finished_while_moving")
    return RobotError(f"{where}: {msg}; call recover()"), "control_exception"


# -- parameters ----------------------------------------------------------------------------------


class CollisionThresholds(BackendParams):
    """libfranka ``setCollisionBehavior``: contact (lower) and collision (upper) thresholds."""

    lower_torque_nm: tuple[float, float, float, float, float, float, float] = Field(
        description="joint torque contact thresholds J1..J7 (N m)"
    )
    upper_torque_nm: tuple[float, float, float, float, float, float, float] = Field(
        description="joint torque collision thresholds J1..J7 (N m); reflex above these"
    )
    lower_force: tuple[float, float, float, float, float, float] = Field(
        description="Cartesian contact thresholds x, y, z (N), roll, pitch, yaw (N m)"
    )
    upper_force: tuple[float, float, float, float, float, float] = Field(
        description="Cartesian collision thresholds x, y, z (N), roll, pitch, yaw (N m)"
    )


class FrankaParams(BackendParams):
    """Config keys common to both Franka backends."""

    ip: str = Field(min_length=1, description="robot (FCI) IP address or hostname")
    control_mode: Literal["joint_impedance", "cartesian_impedance"] = Field(
        "joint_impedance", description="internal controller tracking the commanded joint velocities"
    )
    realtime_config: Literal["enforce", "ignore"] = Field(
        "enforce", description="require a realtime kernel ('ignore' only for testing)"
    )
    safety_factor: float = Field(
        1.0,
        ge=0.01,
        le=1,
        description="scales the velocity/acceleration/jerk limits enforced by the backend (0.01..1)",
    )
    command_timeout_s: float = Field(
        0.02, gt=0, le=1.0, description="no new command for this long (s) -> decelerate to zero"
    )
    max_queue_samples: int = Field(
        4, ge=1, le=50, description="samples buffered between caller and robot clock (latency bound, ms)"
    )
    stop_timeout_s: float = Field(2.0, gt=0, description="stop() waits at most this long (s) for rest")
    collision: CollisionThresholds | None = Field(
        None, description="collision behaviour; None keeps the robot's current setting"
    )
    gil_switch_interval_s: float | None = Field(
        2e-4, gt=0, description="sys.setswitchinterval while open (s); None leaves it unchanged"
    )


# -- shared implementation -----------------------------------------------------------------------


class _FrankaArm(Robot):
    """Common code of the Franka backends; subclasses provide the vendor calls."""

    hardware: ClassVar[bool] = True

    _module: ClassVar[str]
    _pip: ClassVar[str]
    _model: ClassVar[str]
    _joint_names: ClassVar[tuple[str, ...]]
    params: FrankaParams

    def __init__(self, params: FrankaParams, context: BackendContext | None = None) -> None:
        super().__init__(params, context)
        self._limits = self._base_limits().scaled(params.safety_factor)
        self._follower = VelocityFollower(
            self._limits,
            CONTROL_PERIOD_S,
            params.command_timeout_s,
            params.max_queue_samples,
            zero_substitute=ZERO_VELOCITY_EPS,
        )
        self._wire = WireCheck(self._limits, CONTROL_PERIOD_S, joint_names=self._joint_names)
        self._lib: ModuleType | None = None
        self._robot: Any = None
        self._thread: threading.Thread | None = None
        self._motion_active = False
        self._error_name: str | None = None
        self._error_exc: DriverError | None = None
        self._cached: tuple[np.ndarray, np.ndarray, float] | None = None
        self._cycle = 0
        self._cycle_cond = threading.Condition()
        self._lifecycle = threading.Lock()
        self._saved_switch: float | None = None
        self._server_version: int | None = None

    # -- to implement per vendor (PandaRobot, FR3Robot) -------------------------------------------
    @abc.abstractmethod
    def _base_limits(self) -> RobotLimits:
        """The vendor's joint limits before ``safety_factor``."""

    @abc.abstractmethod
    def _connect(self, lib: ModuleType) -> Any:
        """Connect to the control box and return the vendor robot object."""

    def _read_once(self) -> tuple[Any, Any]:
        """One state read outside motion: measured (q, dq); both vendors' ``read_once``."""
        s = self._robot.read_once()
        return s.q, s.dq

    @abc.abstractmethod
    def _run_motion(self) -> None:
        """Run the 1 kHz loop, calling ``self._on_cycle`` each cycle, until it reports finished."""

    def _vendor_recover(self) -> None:
        self._robot.automatic_error_recovery()

    def _vendor_stop(self) -> None:
        self._robot.stop()

    # -- Robot interface ------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._joint_names

    @property
    def limits(self) -> RobotLimits:
        return self._limits

    def _open(self) -> None:
        p = self.params
        self._lib = require(self._module, pip=self._pip, backend=self.backend_name)
        try:
            with keep_thread_scheduling():
                self._robot = self._connect(self._lib)
            if p.collision is not None:
                c = p.collision
                self._robot.set_collision_behavior(
                    list(c.lower_torque_nm), list(c.upper_torque_nm), list(c.lower_force), list(c.upper_force)
                )
            q, dq = self._read_once()
        except Exception as exc:
            self._robot = None
            raise self._translate(exc, "connect")[0] from exc
        self._cached = (np.array(q, dtype=float), np.array(dq, dtype=float), time.monotonic())
        self._error_name, self._error_exc = None, None
        if p.gil_switch_interval_s is not None and sys.getswitchinterval() > p.gil_switch_interval_s:
            self._saved_switch = sys.getswitchinterval()
            sys.setswitchinterval(p.gil_switch_interval_s)

    def _close(self) -> None:
        try:
            self.stop()
        except DriverError:
            pass
        finally:
            self._join(self.params.stop_timeout_s)
            self._robot = None
            if self._saved_switch is not None:
                sys.setswitchinterval(self._saved_switch)
                self._saved_switch = None

    def info(self) -> DeviceInfo:
        self._require_open()
        extra = {"libfranka_module": self._module}
        if self._server_version is not None:
            extra["server_version"] = str(self._server_version)
        return DeviceInfo(backend=self.backend_name, model=self._model, serial=self.params.ip, extra=extra)

    def command_velocity(self, dq: np.ndarray) -> None:
        """Queue one joint-velocity sample (rad/s); starts the 1 kHz motion on first use.

        Raises the stored libfranka-derived error (``RobotError`` / ``DeviceDisconnected``,
        with advice) while the arm is in an error state.
        """
        if self._error_exc is not None:
            raise type(self._error_exc)(str(self._error_exc))
        super().command_velocity(dq)

    def _command_velocity(self, dq: np.ndarray) -> None:
        if not self._motion_active:
            self._start_motion()
        self._follower.push(dq)

    def _state(self) -> RobotState:
        if self._error_name == "network_error":
            raise DeviceDisconnected(str(self._error_exc))
        if not self._motion_active:
            try:
                q, dq = self._read_once()
            except Exception as exc:
                err, name = self._translate(exc, "control")
                self._enter_error(err, name)
                raise err from exc
            self._cached = (np.array(q, dtype=float), np.array(dq, dtype=float), time.monotonic())
        if self._cached is None:  # set by _open(); only None before the first open
            raise DeviceNotOpen(f"{type(self).__name__} is not open; call open() or use 'with'")
        q, dq, t = self._cached
        return RobotState(q=q.copy(), dq=dq.copy(), t=t, error=self._error_name)

    def stop(self) -> None:
        """Jerk-limited deceleration to rest (ruckig), then end the motion; blocks until done."""
        self._require_open()
        if not self._motion_active:
            return
        self._follower.request_stop()
        if not self._join(self.params.stop_timeout_s):
            try:
                self._vendor_stop()
            finally:
                self._enter_error(
                    RobotError(f"{self._model} did not come to rest within {self.params.stop_timeout_s} s"),
                    "stop_timeout",
                )
            raise RobotError(f"{self._model} did not come to rest within {self.params.stop_timeout_s} s")

    def error(self) -> str | None:
        return self._error_name

    def recover(self) -> None:
        """End any motion, run libfranka's automatic error recovery, clear the error state."""
        self._require_open()
        if self._motion_active:
            self._follower.request_stop()
            self._join(self.params.stop_timeout_s)
        try:
            self._vendor_recover()
        except Exception as exc:
            raise self._translate(exc, "control")[0] from exc
        self._error_name, self._error_exc = None, None
        self._follower.reset()

    def _set_error(self, name: str) -> None:
        self._enter_error(RobotError(f"{self._model}: {name}; call recover()"), name)

    # -- extras ---------------------------------------------------------------------------------
    def stream_stats(self) -> StreamStats:
        """Counters of the command stream (tracked / held / dropped samples, resyncs, timeouts)."""
        return self._follower.stats()

    def wire_stats(self) -> WireStats:
        """The check of the exact values sent to libfranka in the current or last motion.

        Largest velocity / acceleration / jerk ratio to the backend's limits (after
        ``safety_factor``), the number of samples over a limit and the first of them.
        """
        return self._wire.stats()

    @property
    def motion_active(self) -> bool:
        """True while the 1 kHz motion loop runs."""
        return self._motion_active

    def wait_cycle(self, timeout_s: float = 0.1) -> bool:
        """Block until the robot's next control cycle (lets a caller clock itself on the robot).

        Returns False on timeout (no motion running, or the robot stalled).
        """
        with self._cycle_cond:
            start = self._cycle
            return self._cycle_cond.wait_for(lambda: self._cycle != start, timeout_s)

    # -- internals ------------------------------------------------------------------------------
    def _vendor_lib(self) -> ModuleType:
        """The vendor module (``panda_py`` / ``pylibfranka``) imported by ``open()``."""
        if self._lib is None:
            raise DeviceNotOpen(f"{type(self).__name__} is not open; call open() or use 'with'")
        return self._lib

    def _translate(self, exc: BaseException, during: str) -> tuple[DriverError, str]:
        return translate_franka_error(exc, backend=self.backend_name, ip=self.params.ip, during=during)

    def _enter_error(self, err: DriverError, name: str) -> None:
        if self._error_name is None:
            self._error_name, self._error_exc = name, err
        if self._motion_active:
            self._follower.request_stop()

    def _start_motion(self) -> None:
        with self._lifecycle:
            if self._motion_active:
                return
            self._join(self.params.stop_timeout_s)  # a finished thread may still be unwinding
            self._follower.reset()
            self._wire.reset()
            self._motion_active = True
            self._thread = threading.Thread(
                target=self._motion_main, name=f"{self.backend_name}-1kHz", daemon=True
            )
            self._thread.start()

    def _motion_main(self) -> None:
        try:
            self._run_motion()
        except Exception as exc:
            err, name = self._translate(exc, "control")
            self._enter_error(err, name)
        finally:
            self._motion_active = False
            with self._cycle_cond:
                self._cycle += 1
                self._cycle_cond.notify_all()

    def _join(self, timeout_s: float) -> bool:
        t = self._thread
        if t is None or t is threading.current_thread():
            return True
        t.join(timeout_s)
        if t.is_alive():
            return False
        self._thread = None
        return True

    def _controller_mode(self, joint_impedance: Any, cartesian_impedance: Any) -> Any:
        """The vendor's ``ControllerMode`` value (one of the two given) selected by ``control_mode``."""
        return joint_impedance if self.params.control_mode == "joint_impedance" else cartesian_impedance

    def _cycle_command(self, velocities: Any, state: Any, duration: Any) -> tuple[Any, bool]:
        """One robot cycle (:meth:`_on_cycle`) as the vendor command: ``(velocities(dq), motion_finished)``.

        ``velocities`` is the vendor's ``JointVelocities`` class, ``state`` its robot
        state (measured ``q`` rad, ``dq`` rad/s), ``duration`` the time since the last cycle.
        """
        dq, finished = self._on_cycle(state.q, state.dq, duration.to_sec())
        cmd = velocities(dq)
        cmd.motion_finished = finished
        return cmd, finished

    def _on_cycle(self, q: Any, dq: Any, dt_s: float) -> tuple[list[float], bool]:
        """One robot cycle: cache the measured state, return (command rad/s, motion_finished).

        The command is the follower's output unchanged (zero substitution applied,
        exact zeros once finished), checked by the wire check as it is returned.
        """
        cycles = round(dt_s / CONTROL_PERIOD_S)
        try:
            self._cached = (np.array(q, dtype=float), np.array(dq, dtype=float), time.monotonic())
            out = self._follower.tick(cycles)
        except Exception as exc:  # never let a bug throw into libfranka mid-motion
            self._enter_error(
                RobotError(f"{self._model}: internal error in the control cycle: {exc!r}"), "internal"
            )
            self._follower.request_stop()
            out = self._follower.tick(1)
        command = [float(v) for v in out]
        problem = self._wire.send(command, cycles)
        if problem is not None:
            self._wire_violation(problem)
        with self._cycle_cond:
            self._cycle += 1
            self._cycle_cond.notify_all()
        return command, self._follower.finished

    def _wire_violation(self, problem: str) -> None:
        """A sample already handed to libfranka broke a limit: error state and jerk-limited stop.

        The follower makes this impossible by construction; if it happens anyway,
        libfranka's own checks (or ``limit_rate``) see the same sample, so the motion
        is ended from here on rather than continued.
        """
        if self._error_name is None:
            log.error("%s: command over a limit on the wire: %s", self._model, problem)
        self._enter_error(
            RobotError(
                f"{self._model}: {WIRE_LIMIT_VIOLATION}: a command sent to the robot broke a limit "
                f"({problem}); stopping; call recover()"
            ),
            WIRE_LIMIT_VIOLATION,
        )


@contextlib.contextmanager
def keep_thread_scheduling() -> Iterator[None]:
    """Restore the calling thread's scheduling policy and priority on exit.

    libfranka's ``Robot`` constructor raises the *calling* thread to SCHED_FIFO
    priority 99 whenever the OS allows it, even with ``RealtimeConfig.kIgnore``
    (measured here with pylibfranka 0.21 against franky-sim). Left alone, the
    application's main thread -- and every thread or process it starts later
    (vision, the perception process) -- would run at the top real-time
    priority, above the 1 kHz control threads. Only libfranka's own motion
    thread (``_motion_main``) is meant to be real-time.
    """
    if not hasattr(os, "sched_getscheduler"):
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) != (policy, param.sched_priority):
            try:
                os.sched_setscheduler(0, policy, param)
            except OSError as exc:  # dropping priority is always allowed; log rather than fail open()
                log.warning("franka: could not restore thread scheduling: %s", exc)


def _realtime(lib: Any, setting: str) -> Any:
    return lib.RealtimeConfig.kEnforce if setting == "enforce" else lib.RealtimeConfig.kIgnore


# -- backends ------------------------------------------------------------------------------------


class PandaRobot(_FrankaArm):
    """Franka Emika Panda (FER) through panda-python's libfranka 0.9.2 bindings."""

    backend_name = "panda"
    _module = "panda_py"
    _pip = "panda-python"
    _model = "Franka Emika Panda (FER)"
    _joint_names = PANDA_JOINT_NAMES

    class Params(FrankaParams):
        cutoff_frequency_hz: float = Field(
            100.0,
            gt=0,
            le=1000.0,
            description="libfranka low-pass on the commanded velocity (Hz); 1000 = off",
        )
        limit_rate: bool = Field(True, description="libfranka's own rate limiter as a second safety net")

    params: Params

    def _base_limits(self) -> RobotLimits:
        return PANDA_LIMITS

    def _libfranka(self) -> Any:
        return require("panda_py.libfranka", pip=self._pip, backend=self.backend_name)

    def _connect(self, lib: ModuleType) -> Any:
        lf = self._libfranka()
        robot = lf.Robot(self.params.ip, _realtime(lf, self.params.realtime_config))
        self._server_version = int(robot.server_version())
        return robot

    def _run_motion(self) -> None:
        lf = self._libfranka()
        mode = self._controller_mode(lf.ControllerMode.kJointImpedance, lf.ControllerMode.kCartesianImpedance)
        velocities = lf.JointVelocities

        def callback(state: Any, duration: Any) -> Any:
            return self._cycle_command(velocities, state, duration)[0]

        self._robot.control_joint_velocity(
            callback, mode, self.params.limit_rate, self.params.cutoff_frequency_hz
        )


class FR3Robot(_FrankaArm):
    """Franka Research 3 through the official pylibfranka bindings."""

    backend_name = "fr3"
    _module = "pylibfranka"
    _pip = "pylibfranka"
    _model = "Franka Research 3 (FR3)"
    _joint_names = FR3_JOINT_NAMES

    class Params(FrankaParams):
        limits_profile: Literal["rectangular", "nominal"] = Field(
            "rectangular",
            description="'rectangular': the FCI box inside which the velocity limits hold everywhere; "
            "'nominal': the full range (velocity limits then shrink near position limits)",
        )

    params: Params

    def _base_limits(self) -> RobotLimits:
        return FR3_LIMITS_RECTANGULAR if self.params.limits_profile == "rectangular" else FR3_LIMITS_NOMINAL

    def _connect(self, lib: ModuleType) -> Any:
        return lib.Robot(self.params.ip, _realtime(lib, self.params.realtime_config))

    def _run_motion(self) -> None:
        lib = self._vendor_lib()
        mode = self._controller_mode(lib.ControllerMode.JointImpedance, lib.ControllerMode.CartesianImpedance)
        ctl = self._robot.start_joint_velocity_control(mode)
        while True:
            state, duration = ctl.readOnce()
            cmd, finished = self._cycle_command(lib.JointVelocities, state, duration)
            ctl.writeOnce(cmd)
            if finished:
                return
