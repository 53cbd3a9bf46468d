"""Mock differential-drive AGV: a unicycle with acceleration limits on a mock clock.

Time model: the AGV lives on the mock clock (``drivers.frame_clock``, shared
by the mocks of one ``BackendContext``). Its state is integrated on a fixed
grid ``t_open + k * integration_step`` up to the clock's current time
whenever any method is called, so the motion does not depend on how often it
is queried. Time passes through ``step(dt)`` (advances the clock by ``dt``),
or through whatever else moves a shared clock (e.g. 1 ms per mock-robot
command). A command takes effect from the next grid step.

Per step ``h``: the speeds approach the commanded ones at most at ``a_max``
(m/s^2) / ``alpha_max`` (rad/s^2); the pose advances with the mean speeds
over the step (midpoint heading). ``odometry()`` between grid points
extrapolates the partial step without committing it.

Battery: the charge fraction drains at ``battery_drain_idle + battery_drain_per_mps * |v|``
(1/s); the voltage is linear between ``battery_v_empty`` and ``battery_v_full``.
Below ``battery_low_frac`` status reports ``battery_low``; at 0 ``battery_empty``
and the AGV brakes to rest.

Faults (``faults:``, ``drivers.faults.AGVFaultParams``): during link loss
``stop()`` is not delivered and a motion ``command()`` raises
``DeviceDisconnected`` (as on the serial link); the AGV keeps the last
delivered command, or brakes once ``watchdog_timeout`` has passed.
``odometry()`` returns the last odometry received before the loss (telemetry
arrives every grid step while the link is up, so it is the state at the
loss's start; stale ``t``), and ``status()`` reports ``link_ok=False``,
``link_fault`` and fault ``link_lost``, and the age of the last message. When
the link comes back, the stop the host kept sending during the loss arrives:
the AGV brakes to rest (``stopped_by_link_loss``) and moves again only on a
new motion command, like the serial AGV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import Field, model_validator

from drivers.agv import AGV, AGVLinkStatus
from drivers.device import BackendContext, BackendParams, FixedIdentity
from drivers.errors import DeviceDisconnected
from drivers.faults import AGVFaultInjector, AGVFaultParams
from drivers.frame_clock import ClockParam, shared_clock
from drivers.types import AGVOdometry, PlanarMotion

DEFAULT_SERIAL = "mock-agv-0"
FIRMWARE = "mock-agv-1"
MODEL = "Mock differential-drive AGV"
_EPS = 1e-9


class MockAGVParams(BackendParams):
    """Config keys of the ``mock`` AGV (m, rad, s, V)."""

    v_max: float = Field(0.5, gt=0.0, description="Largest accepted |v| (m/s).")
    omega_max: float = Field(2.0, gt=0.0, description="Largest accepted |omega| (rad/s).")
    a_max: float = Field(0.5, gt=0.0, description="Linear acceleration limit (m/s^2).")
    alpha_max: float = Field(2.0, gt=0.0, description="Angular acceleration limit (rad/s^2).")
    x0: float = Field(0.0, description="Initial x in the odometry frame (m).")
    y0: float = Field(0.0, description="Initial y in the odometry frame (m).")
    theta0: float = Field(0.0, description="Initial heading (rad).")
    integration_step: float = Field(1e-3, gt=0.0, le=0.1, description="Integration grid step (s).")
    watchdog_timeout: float | None = Field(
        None,
        gt=0.0,
        description="Brake to rest after this long without a delivered command (s); None = never.",
    )
    battery_frac0: float = Field(1.0, ge=0.0, le=1.0, description="Initial charge fraction.")
    battery_v_full: float = Field(25.2, gt=0.0, description="Voltage at full charge (V).")
    battery_v_empty: float = Field(21.0, gt=0.0, description="Voltage at zero charge (V).")
    battery_drain_idle: float = Field(2e-5, ge=0.0, description="Charge fraction drained per second at rest.")
    battery_drain_per_mps: float = Field(1e-4, ge=0.0, description="Extra drain per second per m/s of |v|.")
    battery_low_frac: float = Field(
        0.15, ge=0.0, le=1.0, description="Report 'battery_low' below this fraction."
    )
    clock: ClockParam = "sim"
    serial: str = Field(DEFAULT_SERIAL, description="Serial number reported by info().")
    faults: AGVFaultParams = Field(default_factory=AGVFaultParams, description="Fault injection.")

    @model_validator(mode="after")
    def _check(self) -> MockAGVParams:
        if not self.battery_v_empty < self.battery_v_full:
            raise ValueError(
                f"battery_v_empty {self.battery_v_empty} V must be < battery_v_full {self.battery_v_full} V"
            )
        return self


@dataclass(frozen=True)
class AGVCommand:
    """One ``command`` call: clock time (s), v (m/s), omega (rad/s), whether the link delivered it."""

    t: float
    v: float
    omega: float
    delivered: bool


@dataclass(frozen=True)
class _State(PlanarMotion):
    battery: float  # charge fraction [0, 1]


class MockAGV(FixedIdentity, AGV):
    """Deterministic unicycle AGV (see module doc).

    Extra API for tests: ``step(dt)``, ``commands`` (log of ``AGVCommand``),
    ``faults`` (an ``AGVFaultInjector``), ``lose_link(duration)``, ``clock``.
    """

    backend_name = "mock"
    device_model = MODEL
    default_serial = DEFAULT_SERIAL
    firmware = FIRMWARE
    Params = MockAGVParams
    params: MockAGVParams

    def __init__(self, params: MockAGVParams | None = None, context: BackendContext | None = None):
        super().__init__(params, context)
        self._p: MockAGVParams = self.params
        self.v_max = self._p.v_max
        self.omega_max = self._p.omega_max
        self.clock = shared_clock(self._p.clock, self.context)
        self.faults = AGVFaultInjector(self._p.faults)
        self.commands: list[AGVCommand] = []
        self._t0, self._k = 0.0, 0
        self._s = self._initial_state(0.0)
        self._target = (0.0, 0.0)
        self._last_cmd_t = 0.0
        self._last_rx: AGVOdometry = self._odom_of(self._s)
        self._reset_link_state()

    def _reset_link_state(self) -> None:
        self._link_was_up = True
        self._link_losses = 0
        self._stopped_by_loss = False

    def _initial_state(self, t: float) -> _State:
        p = self._p
        return _State(t=t, x=p.x0, y=p.y0, theta=p.theta0, v=0.0, omega=0.0, battery=p.battery_frac0)

    # -- Device ------------------------------------------------------------------
    def _serial(self) -> str:
        return self._p.serial

    def _open(self) -> None:
        now = self.clock.now()
        self._t0, self._k = now, 0
        self._s = self._initial_state(now)
        self._target = (0.0, 0.0)
        self._last_cmd_t = now
        self._last_rx = self._odom_of(self._s)
        self._reset_link_state()

    def _close(self) -> None:
        pass

    # -- time --------------------------------------------------------------------
    def step(self, dt: float) -> AGVOdometry:
        """Let ``dt`` seconds pass (advances the shared clock) and return the odometry."""
        self._require_open()
        self.clock.sleep(dt)
        return self.odometry()

    def _sync(self) -> float:
        """Integrate up to the clock's now; return now."""
        now = self.clock.now()
        h = self._p.integration_step
        while self._t0 + (self._k + 1) * h <= now + _EPS:
            self._k += 1
            self._s = self._integrate(self._s, h, t=self._t0 + self._k * h)  # grid time: no round-off
            up = self.faults.link_up(self._s.t)
            if up:  # telemetry received at every grid step
                self._last_rx = self._odom_of(self._s)
            if up != self._link_was_up:
                self._link_was_up = up
                if up:  # the host's re-sent stop arrives
                    self._target = (0.0, 0.0)
                else:
                    self._link_losses += 1
                    self._stopped_by_loss = True
        return now

    def _target_now(self, t: float) -> tuple[float, float]:
        wd = self._p.watchdog_timeout
        if self._s.battery <= 0.0 or (wd is not None and t - self._last_cmd_t > wd):
            return (0.0, 0.0)
        return self._target

    def _integrate(self, s: _State, h: float, t: float | None = None) -> _State:
        """State after ``h`` seconds from ``s``, stamped ``t`` (default ``s.t + h``)."""
        p = self._p
        v_t, w_t = self._target_now(s.t)
        v1 = s.v + min(max(v_t - s.v, -p.a_max * h), p.a_max * h)
        w1 = s.omega + min(max(w_t - s.omega, -p.alpha_max * h), p.alpha_max * h)
        v_m, w_m = 0.5 * (s.v + v1), 0.5 * (s.omega + w1)
        th_m = s.theta + 0.5 * w_m * h
        drain = (p.battery_drain_idle + p.battery_drain_per_mps * abs(v_m)) * h
        return _State(
            t=s.t + h if t is None else t,
            x=s.x + v_m * h * math.cos(th_m),
            y=s.y + v_m * h * math.sin(th_m),
            theta=s.theta + w_m * h,
            v=v1,
            omega=w1,
            battery=max(0.0, s.battery - drain),
        )

    @staticmethod
    def _odom_of(s: _State) -> AGVOdometry:
        return AGVOdometry(x=s.x, y=s.y, theta=s.theta, v=s.v, omega=s.omega, t=s.t)

    # -- AGV ---------------------------------------------------------------------
    def _command(self, v: float, omega: float) -> None:
        now = self._sync()
        delivered = self.faults.link_ok(now)
        if not delivered and (v, omega) != (0.0, 0.0):
            raise DeviceDisconnected(
                f"mock AGV link lost: motion command v={v} m/s, omega={omega} rad/s refused"
            )
        self.commands.append(AGVCommand(now, v, omega, delivered))
        if delivered:
            self._target = (v, omega)
            self._last_cmd_t = now
            if (v, omega) != (0.0, 0.0):
                self._stopped_by_loss = False

    def _odometry(self) -> AGVOdometry:
        now = self._sync()
        s = self._s
        if now - s.t > _EPS:
            s = self._integrate(s, now - s.t)
        if self.faults.link_ok(now):
            self._last_rx = self._odom_of(s)
        return self._last_rx

    def _status(self) -> AGVLinkStatus:
        now = self._sync()
        p = self._p
        self._odometry()  # refreshes the last received telemetry when the link is up
        link = self.faults.link_ok(now)
        frac = self._s.battery
        faults = list(self.faults.active_faults(now))
        if frac <= 0.0:
            faults.append("battery_empty")
        elif frac < p.battery_low_frac:
            faults.append("battery_low")
        if not link:
            faults.append("link_lost")
        return AGVLinkStatus(
            battery_v=p.battery_v_empty + frac * (p.battery_v_full - p.battery_v_empty),
            battery_frac=frac,
            faults=tuple(faults),
            link_ok=link,
            last_rx_age=now - self._last_rx.t,
            link_fault=None if link else "link_lost",
            stopped_by_link_loss=self._stopped_by_loss,
            link_losses=self._link_losses,
            last_link_fault="link_lost" if self._link_losses else None,
        )

    # -- fault helpers -----------------------------------------------------------
    def lose_link(self, duration: float | None = None) -> None:
        """Lose the link from now for ``duration`` seconds (None = until ``restore_link``)."""
        now = self.clock.now()
        self.faults.lose_link(now, None if duration is None else now + duration)

    def restore_link(self) -> None:
        """End a link loss now."""
        self.faults.restore_link(self.clock.now())
