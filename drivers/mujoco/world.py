"""``SimWorld``: the one MuJoCo world shared by the camera, robot and AGV backends.

Get it like the backends do (one world per ``BackendContext``)::

    world = shared_world(context)   # SimWorld(context.get("mujoco.world_params") or WorldParams())

Physics: 1 kHz (``WorldParams.timestep``), implicitfast integrator, gravity
compensation on the arm. Each arm joint has a position servo on a reference
``q_ref`` that integrates the commanded velocity plus a velocity servo on the
commanded velocity (torque = kp (q_ref - q) + kv (dq_cmd - dq)), so the arm
follows both the commanded velocity and its integral without drift. The AGV's
three planar joints follow the commanded (v, omega) after an acceleration
limiter (differential drive: velocity along the current heading only).

Clock (``WorldParams.clock``):

* ``lockstep``: simulated time advances only through ``step(n)`` (also called
  by ``MujocoRobot.command_velocity``, one control period per command, and by
  ``MujocoCamera.read``, see below). ``now()`` is the simulated time, which is
  also what ``RobotState.t``, ``Frame.t_host``/``t_device`` carry. Same seed +
  same calls = bit-identical results.
* ``realtime``: a daemon thread steps physics against ``time.monotonic()``
  (catching up in bursts, slipping if more than 0.1 s behind); ``now()`` is
  ``time.monotonic()``. Commands only set targets.

Cameras: an opened camera captures frame ``k`` at the first physics step at or
after ``k / fps`` s of simulated time (``Frame.index = k``, ``t_device`` = the
sim time of the rendered state). In lockstep the capture happens inside that
step (the step waits for the render); in realtime the physics thread copies
the state and the render thread renders it while physics continues (a capture
that finds the previous render still running is dropped). Delivery keeps the
newest frame only (like a camera queue of 1):

* ``latest()`` returns the newest captured frame not yet returned, or None;
  it never advances time;
* ``read(timeout)`` returns it if there is one, else in lockstep it advances
  time step by step (holding the current arm/AGV commands, as a real robot's
  controller holds its last velocity) until the next capture, or raises
  ``FrameTimeout`` after ``timeout`` s of simulated time; in realtime it waits
  up to ``timeout`` wall seconds.

So a single-threaded 1 kHz loop calls ``robot.command_velocity`` every
iteration and ``camera.latest()`` whenever it likes: frames appear exactly
every 33-34 commands at 30 Hz, deterministically.

Ground truth: ``world.truth`` (``drivers.mujoco.truth.Truth``), never the drivers.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers._lazy import require
from drivers.device import BackendContext
from drivers.errors import DriverError, FrameTimeout
from drivers.mujoco.cameras import CAMERA_NAMES
from drivers.mujoco.depth_noise import (
    ColorNoiseParams,
    DepthNoiseParams,
    NormalBank,
    apply_color_noise,
    apply_depth_noise,
)
from drivers.mujoco.params import WorldParams
from drivers.mujoco.truth import FrameTruth, Truth
from drivers.types import Frame, Intrinsics

if TYPE_CHECKING:
    from drivers.mujoco.renderer import RenderThread, SceneRenderer

__all__ = ["SimWorld", "WorldParams", "shared_world"]

CONTEXT_KEY = "mujoco.world"
PARAMS_KEY = "mujoco.world_params"

_TRUTH_KEEP = 256
_EPS = 1e-9
_REALTIME_MAX_LAG = 0.1  # s of backlog before the realtime clock slips


def shared_world(context: BackendContext) -> SimWorld:
    """The ``SimWorld`` of ``context`` (built on first use from ``"mujoco.world_params"``).

    The parameters are read *before* ``context.shared``: its lock is not
    re-entrant, so a factory calling ``context.get`` would deadlock.
    """
    raw = context.get(PARAMS_KEY)
    params = WorldParams.model_validate(raw) if isinstance(raw, dict) else (raw or WorldParams())
    return context.shared(CONTEXT_KEY, lambda: SimWorld(params))


@dataclass
class _Ids:
    """Indices into the compiled model."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    arm_pos_act: np.ndarray
    arm_vel_act: np.ndarray
    arm_ff_act: np.ndarray
    agv_qpos: np.ndarray
    agv_dof: np.ndarray
    agv_act: np.ndarray
    target_qpos: int
    target_dof: int
    target_body: int
    target_geom: int
    agv_body: int
    flange_body: int
    cameras: dict[str, int]

    def camera(self, name: str) -> int:
        try:
            return self.cameras[name]
        except KeyError:
            raise ValueError(f"unknown camera '{name}'; known: {', '.join(self.cameras)}") from None


Index = slice | np.ndarray


def _as_slice(ix: np.ndarray) -> Index:
    """``ix`` as the equivalent slice when its indices are consecutive and ascending (cheaper than
    fancy indexing on every physics step), else ``ix`` itself."""
    if len(ix) and np.array_equal(ix, np.arange(ix[0], ix[0] + len(ix))):
        return slice(int(ix[0]), int(ix[0]) + len(ix))
    return ix


@dataclass(frozen=True)
class _StepIds:
    """The indices the physics step uses (``_Ids``), as slices where they are contiguous."""

    arm_qpos: Index
    arm_dof: Index
    arm_pos_act: Index
    arm_vel_act: Index
    arm_ff_act: Index
    agv_act: Index
    agv_theta_qpos: int

    @staticmethod
    def of(ids: _Ids) -> _StepIds:
        return _StepIds(
            arm_qpos=_as_slice(ids.arm_qpos),
            arm_dof=_as_slice(ids.arm_dof),
            arm_pos_act=_as_slice(ids.arm_pos_act),
            arm_vel_act=_as_slice(ids.arm_vel_act),
            arm_ff_act=_as_slice(ids.arm_ff_act),
            agv_act=_as_slice(ids.agv_act),
            agv_theta_qpos=int(ids.agv_qpos[2]),
        )


@dataclass
class CameraStream:
    """Capture state of one opened camera (internal to ``SimWorld``)."""

    name: str
    cam_id: int
    intrinsics: Intrinsics
    fps: float
    depth_noise: DepthNoiseParams | None
    color_noise: ColorNoiseParams
    mono: bool
    rng: np.random.Generator
    bank: NormalBank
    next_index: int = 0
    newest: Frame | None = None
    fresh: bool = False
    busy: bool = False
    captured: int = 0
    dropped: int = 0
    cond: threading.Condition = field(default_factory=threading.Condition)
    truths: OrderedDict[int, FrameTruth] = field(default_factory=OrderedDict)
    snapshot: Any = None
    #: Multisample anti-aliasing samples per pixel of the render (0 = the pixel centre only).
    pixel_samples: int = 0
    #: Colour rendered at k times the resolution, each pixel the mean of its k x k sub-pixels.
    supersample: int = 1

    @property
    def has_depth(self) -> bool:
        return self.depth_noise is not None


class SimWorld:
    """The simulated cell (see module doc). Thread-safe: every access takes ``lock``."""

    def __init__(self, params: WorldParams | None = None) -> None:
        self.mj = require("mujoco", pip="mujoco>=3.2,<5", backend="mujoco")
        from drivers.mujoco.scene import compile_world

        self.params = params if params is not None else WorldParams()
        p = self.params
        self.lock = threading.RLock()
        self.model = compile_world(p, np.random.default_rng([p.seed, 0]))
        self.data = self.mj.MjData(self.model)
        self.ids = self._lookup_ids()
        self._step_ids = _StepIds.of(self.ids)
        self._has_pos_act = len(self.ids.arm_pos_act) > 0
        self.dt = float(self.model.opt.timestep)
        self.truth = Truth(self)
        self._streams: dict[str, CameraStream] = {}
        self._render: RenderThread | None = None
        self._epoch = 0  # teleports so far (``set_arm_q``): frames rendered before one are dropped
        self._owners: set[int] = set()
        self._rt_thread: threading.Thread | None = None
        self._rt_stop = threading.Event()
        self.realtime_slips = 0
        self.reset()

    # -- model lookups -------------------------------------------------------------
    def _lookup_ids(self) -> _Ids:
        from drivers.mujoco.scene import AGV_BODY, AGV_JOINTS, TARGET_BODY, TARGET_GEOM
        from drivers.panda_model import ARM_JOINTS, FLANGE_LINK

        m, mj = self.model, self.mj

        def jid(name: str) -> int:
            return mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, name)

        def aid(name: str) -> int:
            return mj.mj_name2id(m, mj.mjtObj.mjOBJ_ACTUATOR, name)

        arm_j = [jid(n) for n in ARM_JOINTS]
        agv_j = [jid(n) for n in AGV_JOINTS]
        tb = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, TARGET_BODY)
        tj = int(m.body_jntadr[tb])
        has_kp = any(k > 0 for k in self.params.arm.kp)
        return _Ids(
            arm_qpos=np.array([m.jnt_qposadr[j] for j in arm_j]),
            arm_dof=np.array([m.jnt_dofadr[j] for j in arm_j]),
            arm_pos_act=np.array([aid(f"{n}_pos") for n in ARM_JOINTS]) if has_kp else np.zeros(0, int),
            arm_vel_act=np.array([aid(f"{n}_vel") for n in ARM_JOINTS]),
            arm_ff_act=np.array([aid(f"{n}_ff") for n in ARM_JOINTS]),
            agv_qpos=np.array([m.jnt_qposadr[j] for j in agv_j]),
            agv_dof=np.array([m.jnt_dofadr[j] for j in agv_j]),
            agv_act=np.array([aid(f"{n}_vel") for n in AGV_JOINTS]),
            target_qpos=int(m.jnt_qposadr[tj]),
            target_dof=int(m.jnt_dofadr[tj]),
            target_body=tb,
            target_geom=mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, TARGET_GEOM),
            agv_body=mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, AGV_BODY),
            flange_body=mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, FLANGE_LINK),
            cameras={n: mj.mj_name2id(m, mj.mjtObj.mjOBJ_CAMERA, n) for n in CAMERA_NAMES},
        )

    # -- state -------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial state (time 0, arm at ``arm.q0``, AGV at its start, block on it)."""
        with self.lock:
            mj = self.mj
            mj.mj_resetData(self.model, self.data)
            q0 = np.asarray(self.params.arm.q0, dtype=np.float64)
            self.data.qpos[self.ids.arm_qpos] = q0
            self._q_ref = q0.copy()
            self._dq_cmd = np.zeros(7)
            self._ddq_cmd = np.zeros(7)
            self._acc_full = np.zeros(self.model.nv)
            self._ff_left = 0
            self._tau_full = np.zeros(self.model.nv)
            self._agv_cmd = (0.0, 0.0)
            self._agv_vel = (0.0, 0.0)
            self._steps = 0
            self._apply_controls()
            mj.mj_forward(self.model, self.data)
            self._kin_dirty = False
            for s in self._streams.values():
                s.next_index = 0
                s.newest, s.fresh = None, False

    @property
    def time(self) -> float:
        """Simulated time (s) since the last ``reset``."""
        return self._steps * self.dt

    @property
    def lockstep(self) -> bool:
        return self.params.clock == "lockstep"

    def now(self) -> float:
        """The run's clock (s): simulated time in lockstep, ``time.monotonic()`` in realtime."""
        return self.time if self.lockstep else time.monotonic()

    # -- stepping ----------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps holding the current commands (lockstep only)."""
        if not self.lockstep:
            raise DriverError("SimWorld.step() is for lockstep mode; in realtime a thread steps physics")
        if n < 0:
            raise ValueError(f"cannot step a negative number of steps ({n})")
        with self.lock:
            for _ in range(int(n)):
                self._step_once()

    def run_for(self, seconds: float) -> None:
        """Advance ``seconds`` of simulated time (rounded to whole steps; lockstep only)."""
        self.step(round(seconds / self.dt))

    def _apply_controls(self) -> None:
        d, ids = self.data, self._step_ids
        if self._has_pos_act:
            d.ctrl[ids.arm_pos_act] = self._q_ref
        d.ctrl[ids.arm_vel_act] = self._dq_cmd
        if self.params.arm.feedforward:
            # computed-torque feedforward: M(q) ddq_cmd + Coriolis (gravity is compensated by gravcomp)
            acc = self._acc_full
            acc[ids.arm_dof] = self._ddq_cmd
            self.mj.mj_mulM(self.model, d, self._tau_full, acc)
            tau = self._tau_full[ids.arm_dof] + d.qfrc_bias[ids.arm_dof] - d.qfrc_gravcomp[ids.arm_dof]
            d.ctrl[ids.arm_ff_act] = tau
        v, w = self._agv_vel
        th = float(d.qpos[ids.agv_theta_qpos])
        d.ctrl[ids.agv_act] = (v * math.cos(th), v * math.sin(th), w)

    def _step_once(self) -> None:
        dt = self.dt
        self._q_ref += self._dq_cmd * dt
        if self._ff_left > 0:
            self._ff_left -= 1
        elif self._ddq_cmd.any():
            self._ddq_cmd[:] = 0.0
        a = self.params.agv
        v, w = self._agv_vel
        vc, wc = self._agv_cmd
        if v != vc or w != wc:
            dv, dw = a.accel_max * dt, a.alpha_max * dt
            v = min(max(vc, v - dv), v + dv)
            w = min(max(wc, w - dw), w + dw)
            self._agv_vel = (v, w)
        self._apply_controls()
        self.mj.mj_step(self.model, self.data)
        self._steps += 1
        self._kin_dirty = True
        if self._streams:
            self._capture_due()

    def ensure_kinematics(self) -> None:
        """Make positions (bodies, geoms, cameras) match ``qpos`` (``mj_step`` leaves them one step old)."""
        if self._kin_dirty:
            m, d, mj = self.model, self.data, self.mj
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            mj.mj_camlight(m, d)
            self._kin_dirty = False

    # -- realtime ------------------------------------------------------------------------
    def start(self) -> None:
        """Start the realtime physics thread (no-op in lockstep or if running)."""
        if self.lockstep or (self._rt_thread is not None and self._rt_thread.is_alive()):
            return
        self._rt_stop.clear()
        self._rt_thread = threading.Thread(target=self._realtime_loop, name="mujoco-physics", daemon=True)
        self._rt_thread.start()

    def stop(self) -> None:
        """Stop the realtime physics thread (state is kept)."""
        t = self._rt_thread
        if t is not None:
            self._rt_stop.set()
            t.join(timeout=5.0)
            self._rt_thread = None

    def _realtime_loop(self) -> None:
        dt = self.dt
        t0 = time.monotonic()
        with self.lock:
            base = self._steps
        max_lag = max(1, int(_REALTIME_MAX_LAG / dt))
        while not self._rt_stop.is_set():
            with self.lock:
                due = base + int((time.monotonic() - t0) / dt)
                n = due - self._steps
                if n > max_lag:
                    self.realtime_slips += 1
                    t0 += (n - 1) * dt
                    n = 1
                for _ in range(max(n, 0)):
                    self._step_once()
                t_next = t0 + (self._steps - base + 1) * dt
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    # -- owners (backends) ---------------------------------------------------------------
    def attach(self, owner: object) -> None:
        """Register an open backend; starts the realtime thread if needed."""
        with self.lock:
            self._owners.add(id(owner))
        self.start()

    def detach(self, owner: object) -> None:
        """Unregister a backend; the last one out stops the threads (state is kept)."""
        with self.lock:
            self._owners.discard(id(owner))
            last = not self._owners
        if last:
            self.stop()
            self._close_renderer()

    def close(self) -> None:
        """Stop every thread and free the GL context (the world stays inspectable)."""
        self.stop()
        with self.lock:
            self._owners.clear()
            self._streams.clear()
        self._close_renderer()

    def __enter__(self) -> SimWorld:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- arm -------------------------------------------------------------------------------
    def arm_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (q rad, dq rad/s) of the 7 arm joints."""
        with self.lock:
            return self.data.qpos[self.ids.arm_qpos].copy(), self.data.qvel[self.ids.arm_dof].copy()

    def arm_reference(self) -> np.ndarray:
        """The integrated position reference ``q_ref`` (rad)."""
        with self.lock:
            return self._q_ref.copy()

    def arm_command(self, dq: np.ndarray, steps: int = 0, period: float = 1e-3) -> None:
        """Set the commanded joint velocity (rad/s), one sample of ``period`` s; then
        advance ``steps`` physics steps (lockstep). The sample-to-sample change over
        ``period`` is the acceleration feedforward while this sample is held (its first period)."""
        with self.lock:
            dq = np.asarray(dq, dtype=np.float64)
            np.subtract(dq, self._dq_cmd, out=self._ddq_cmd)
            self._ddq_cmd /= period
            self._dq_cmd[:] = dq
            self._ff_left = max(1, round(period / self.dt))
            if steps and self.lockstep:
                for _ in range(steps):
                    self._step_once()

    def arm_tracking_error(self) -> float:
        """Largest ``|q_ref - q|`` (rad): how far the arm lags its integrated command."""
        with self.lock:
            return float(np.abs(self._q_ref - self.data.qpos[self._step_ids.arm_qpos]).max())

    def arm_hold(self) -> None:
        """Stop at once where the arm is (reflex): zero velocity, reference = measured q."""
        with self.lock:
            self._dq_cmd[:] = 0.0
            self._ddq_cmd[:] = 0.0
            self._q_ref[:] = self.data.qpos[self.ids.arm_qpos]

    def set_arm_q(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (rad) at rest (set-up and tests; no physics in between).

        Frames captured before the teleport, or still rendering, are discarded: the
        next frame of every camera shows the arm where it now is.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (7,):
            raise ValueError(f"q must have 7 entries, got {q.shape}")
        with self.lock:
            self.data.qpos[self.ids.arm_qpos] = q
            self.data.qvel[self.ids.arm_dof] = 0.0
            self._q_ref[:] = q
            self._dq_cmd[:] = 0.0
            self._ddq_cmd[:] = 0.0
            self._apply_controls()
            self.mj.mj_forward(self.model, self.data)
            self._kin_dirty = False
            self._epoch += 1
            for s in self._streams.values():
                with s.cond:
                    s.newest, s.fresh = None, False

    # -- AGV ---------------------------------------------------------------------------------
    def agv_command(self, v: float, omega: float) -> None:
        """Set the commanded forward speed (m/s) and yaw rate (rad/s); the limiter ramps to it."""
        with self.lock:
            self._agv_cmd = (float(v), float(omega))

    def agv_odometry(self) -> tuple[float, float, float, float, float]:
        """(x m, y m, theta rad, v m/s, omega rad/s) in the odometry (start-pose) frame."""
        with self.lock:
            d, ids = self.data, self.ids
            x, y, th = (float(v) for v in d.qpos[ids.agv_qpos])
            vx, vy, w = (float(v) for v in d.qvel[ids.agv_dof])
            return x, y, th, vx * math.cos(th) + vy * math.sin(th), w

    def set_agv_pose(self, x: float, y: float, theta: float) -> None:
        """Teleport the AGV (odometry frame, at rest) carrying the block along (test helper)."""
        with self.lock:
            d, ids, mj = self.data, self.ids, self.mj
            T_before = self.truth.T_base_agv()
            T_obj = self.truth.T_base_object()
            d.qpos[ids.agv_qpos] = (x, y, theta)
            d.qvel[ids.agv_dof] = 0.0
            self._agv_cmd = self._agv_vel = (0.0, 0.0)
            mj.mj_kinematics(self.model, d)
            T_after = self.truth.T_base_agv()
            T_new = T_after @ np.linalg.inv(T_before) @ T_obj
            self._set_free_pose(T_new)
            self._apply_controls()
            mj.mj_forward(self.model, d)

    def set_target_pose(self, T_base_object: np.ndarray) -> None:
        """Teleport the block (free body, at rest) to ``T_base_object`` (test helper)."""
        with self.lock:
            self._set_free_pose(np.asarray(T_base_object, dtype=np.float64))
            self.mj.mj_forward(self.model, self.data)

    def _set_free_pose(self, T: np.ndarray) -> None:
        from drivers.transforms import quat_xyzw_from_R

        a, d = self.ids.target_qpos, self.data
        x, y, z, w = quat_xyzw_from_R(T[:3, :3])
        d.qpos[a : a + 3] = T[:3, 3]
        d.qpos[a + 3 : a + 7] = (w, x, y, z)
        d.qvel[self.ids.target_dof : self.ids.target_dof + 6] = 0.0

    # -- lighting -------------------------------------------------------------------------------
    def set_light_level(self, level: float) -> None:
        """Scale every light to ``level`` x nominal (takes effect at the next render)."""
        from drivers.mujoco import scene

        if not level >= 0:
            raise ValueError(f"light level must be >= 0, got {level}")
        with self.lock:
            m, mj = self.model, self.mj
            for name, nominal in (
                (scene.KEY_LIGHT, scene.KEY_DIFFUSE),
                (scene.FILL_LIGHT, scene.FILL_DIFFUSE),
            ):
                lid = mj.mj_name2id(m, mj.mjtObj.mjOBJ_LIGHT, name)
                m.light_diffuse[lid] = nominal * level
            m.vis.headlight.ambient = [scene.AMBIENT * level] * 3
            m.vis.headlight.diffuse = [scene.HEAD_DIFFUSE * level] * 3

    # -- cameras -------------------------------------------------------------------------------
    def _renderer(self) -> RenderThread:
        """The GL thread of this world, started on first use."""
        if self._render is None:
            from drivers.mujoco.renderer import RenderThread

            self._render = RenderThread(self.model, shadows=self.params.lighting.shadows)
        return self._render

    def _close_renderer(self) -> None:
        r, self._render = self._render, None
        if r is not None:
            r.close()

    def open_stream(self, name: str, width: int | None = None, height: int | None = None) -> CameraStream:
        """Start capturing camera ``name`` (sr300 | basler | stereo_left | stereo_right)."""
        from drivers.mujoco.cameras import apply_intrinsics
        from drivers.mujoco.scene import camera_intrinsics

        p = self.params
        cam_id = self.ids.camera(name)
        intr = camera_intrinsics(p, name)
        if width is not None or height is not None:
            intr = intr.scaled(width or intr.width, height or intr.height)
        samples, supersample = self._pixel_samples(name)
        if name == "sr300":
            fps, depth_noise, color_noise, mono = p.sr300.fps, p.sr300.depth_noise, p.sr300.color_noise, False
        elif name == "basler":
            fps, depth_noise, color_noise, mono = p.basler.fps, None, p.basler.color_noise, p.basler.mono
        else:
            fps, depth_noise, color_noise, mono = p.stereo.fps, None, p.stereo.color_noise, False
        if not p.noise:
            color_noise = color_noise.model_copy(update={"enabled": False})
            if depth_noise is not None:
                depth_noise = depth_noise.model_copy(update={"enabled": False})
        with self.lock:
            if name in self._streams:
                raise DriverError(f"mujoco camera '{name}' is already open")
            renderer = self._renderer()
            renderer.call(lambda r: apply_intrinsics(r.model, cam_id, intr))
            rng = np.random.default_rng([p.seed, 1 + CAMERA_NAMES.index(name)])
            stream = CameraStream(
                name=name,
                cam_id=cam_id,
                intrinsics=intr,
                fps=fps,
                depth_noise=depth_noise,
                color_noise=color_noise,
                mono=mono,
                rng=rng,
                bank=NormalBank(rng),
                next_index=math.ceil(self.time * fps - _EPS),
                snapshot=self.mj.MjData(self.model),
                pixel_samples=samples,
                supersample=supersample,
            )
            self._streams[name] = stream
            return stream

    def close_stream(self, stream: CameraStream) -> None:
        with self.lock:
            if self._streams.get(stream.name) is stream:
                del self._streams[stream.name]

    def _capture_due(self) -> None:
        t = self.time
        for s in list(self._streams.values()):
            if t + _EPS < s.next_index / s.fps:
                continue
            self.ensure_kinematics()
            index = math.floor(t * s.fps + _EPS)
            s.next_index = index + 1
            if s.busy:
                s.dropped += 1
                continue
            truth = FrameTruth(
                camera=s.name,
                index=index,
                t=t,
                T_base_camera=self.truth.T_base_camera(s.name),
                T_base_object=self.truth.T_base_object(),
                T_base_flange=self.truth.T_base_flange(),
                q=self.data.qpos[self.ids.arm_qpos].copy(),
                agv_pose=self.truth.agv_pose(),
            )
            s.truths[index] = truth
            while len(s.truths) > _TRUTH_KEEP:
                s.truths.popitem(last=False)
            if self.lockstep:
                self._render_frame(s, self.data, index, t)
            else:
                self.mj.mj_copyData(s.snapshot, self.model, self.data)
                s.busy = True
                job = functools.partial(
                    self._render_job, s=s, data=s.snapshot, index=index, t=t, epoch=self._epoch
                )
                self._renderer().submit(job)

    def _render_frame(self, s: CameraStream, data: Any, index: int, t: float) -> None:
        self._renderer().call(lambda r: self._render_job(r, s, data, index, t))

    def _render_job(
        self, r: SceneRenderer, s: CameraStream, data: Any, index: int, t: float, epoch: int | None = None
    ) -> None:
        """On the GL thread: render, add noise, publish the frame to ``s``.

        ``epoch``: the world's teleport count when the state was copied; a frame of an
        older epoch is dropped (it shows the arm before a ``set_arm_q``).
        """
        try:
            intr = s.intrinsics
            rgb, z = r.render(
                data,
                s.cam_id,
                intr.width,
                intr.height,
                rgb=True,
                depth=s.has_depth,
                samples=s.pixel_samples,
                supersample=s.supersample,
            )
            assert rgb is not None, "render(rgb=True) returns a colour image"
            color = apply_color_noise(rgb, s.color_noise, s.rng, s.bank)
            if s.mono:
                color = (color @ np.array([0.299, 0.587, 0.114], dtype=np.float32)).round().astype(np.uint8)
            depth = None
            if s.depth_noise is not None:
                assert z is not None, "render(depth=True) returns a depth image"
                depth = apply_depth_noise(z, s.depth_noise, s.rng, s.bank)
            frame = Frame(
                color=color,
                depth=depth,
                intrinsics=intr,
                index=index,
                t_host=t if self.lockstep else time.monotonic(),
                t_device=t,
            )
            with s.cond:
                if epoch is not None and epoch != self._epoch:
                    s.dropped += 1
                    return
                s.newest, s.fresh = frame, True
                s.captured += 1
                s.cond.notify_all()
        finally:
            s.busy = False

    def take_frame(self, s: CameraStream) -> Frame | None:
        """The newest captured frame of ``s`` not yet returned, or None (never advances time)."""
        with s.cond:
            if s.fresh:
                s.fresh = False
                return s.newest
            return None

    def wait_frame(self, s: CameraStream, timeout: float) -> Frame:
        """Next frame of ``s`` (see module doc: lockstep advances time, realtime waits)."""
        if self.lockstep:
            with self.lock:
                deadline = self._steps + max(1, math.ceil(timeout / self.dt - _EPS))
                while True:
                    f = self.take_frame(s)
                    if f is not None:
                        return f
                    if self._steps >= deadline:
                        raise FrameTimeout(
                            f"no frame from mujoco camera '{s.name}' within {timeout} s of simulated time"
                        )
                    self._step_once()
        with s.cond:
            if not s.cond.wait_for(lambda: s.fresh, timeout):
                raise FrameTimeout(f"no frame from mujoco camera '{s.name}' within {timeout} s")
            s.fresh = False
            frame = s.newest
            assert frame is not None, "a stream marked fresh always holds its newest frame"
            return frame

    def frame_truth(self, camera: str, index: int) -> FrameTruth:
        s = self._streams.get(camera)
        if s is None or index not in s.truths:
            raise KeyError(f"no recorded truth for frame {index} of camera '{camera}' (open, last 256 kept)")
        return s.truths[index]

    def render_segmentation(
        self, camera: str, width: int | None = None, height: int | None = None
    ) -> np.ndarray:
        """HxW geom ids (-1 background) seen by ``camera`` now, at its native or given size."""
        cam_id, _, base = self._render_intrinsics(camera)
        intr = base.scaled(width or base.width, height or base.height)
        return self._render_snapshot(
            cam_id, intr, base, lambda r, snap: r.render_segmentation(snap, cam_id, intr.width, intr.height)
        )

    def render_now(
        self, camera: str, width: int | None = None, height: int | None = None
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(RGB, exact depth or None) of ``camera`` now, without noise (benchmarks, debugging)."""
        cam_id, native, base = self._render_intrinsics(camera)
        intr = native.scaled(width or native.width, height or native.height)
        samples, supersample = self._pixel_samples(camera)
        return self._render_snapshot(
            cam_id,
            intr,
            base,
            lambda r, snap: r.render(
                snap,
                cam_id,
                intr.width,
                intr.height,
                rgb=True,
                depth=camera == "sr300",
                samples=samples,
                supersample=supersample,
            ),
        )

    def _pixel_samples(self, camera: str) -> tuple[int, int]:
        """(multisample anti-aliasing samples per pixel, supersampling factor) of ``camera``
        (``sim.basler.pixel_samples``, ``sim.basler.supersampling``; the others: (0, 1))."""
        b = self.params.basler
        return (b.pixel_samples, b.supersampling) if camera == "basler" else (0, 1)

    def _render_intrinsics(self, camera: str) -> tuple[int, Intrinsics, Intrinsics]:
        """(MuJoCo camera id, native intrinsics, intrinsics its model has now) of ``camera``.

        The model renders an open camera at its stream's intrinsics, any other at the native ones.
        """
        from drivers.mujoco.scene import camera_intrinsics

        cam_id = self.ids.camera(camera)
        native = camera_intrinsics(self.params, camera)
        s = self._streams.get(camera)
        return cam_id, native, s.intrinsics if s is not None else native

    def _render_snapshot(
        self, cam_id: int, intr: Intrinsics, restore: Intrinsics, fn: Callable[[SceneRenderer, Any], Any]
    ) -> Any:
        """Run ``fn(renderer, snapshot)`` on the GL thread with ``intr`` applied, then restore."""
        from drivers.mujoco.cameras import apply_intrinsics

        with self.lock:
            self.ensure_kinematics()
            snap = self.mj.MjData(self.model)
            self.mj.mj_copyData(snap, self.model, self.data)
            renderer = self._renderer()

        def job(r: SceneRenderer) -> Any:
            apply_intrinsics(r.model, cam_id, intr)
            try:
                return fn(r, snap)
            finally:
                apply_intrinsics(r.model, cam_id, restore)

        return renderer.call(job)

    def stats(self) -> dict[str, Any]:
        """Counters: steps, sim time, frames captured/dropped per open camera, realtime slips."""
        with self.lock:
            return {
                "steps": self._steps,
                "time": self.time,
                "realtime_slips": self.realtime_slips,
                "cameras": {
                    n: {"captured": s.captured, "dropped": s.dropped} for n, s in self._streams.items()
                },
            }
