"""Camera twist -> joint velocities (hand-eye adjoint, damped least squares, limits).

Pipeline of :meth:`JointMapper.map` for a camera twist ``V_c = [v; ω]`` (camera frame):

1. **Cartesian caps**: the whole camera twist is scaled by
   ``min(1, v_max/‖v‖, ω_max/‖ω‖)`` so its direction is kept (the flange twist
   scales by the same factor since the adjoint is linear).
2. **Hand-eye**: ``V_flange = Ad(T_flange_camera) V_c`` (flange frame).
3. **Damped least squares** on the LOCAL flange Jacobian ``J`` (6x7):
   ``dq = Jᵀ (J Jᵀ + μ² I)⁻¹ V``, with Nakamura's manipulability-based damping
   ``μ² = μ_max² (1 - w/w0)²`` when ``w = sqrt(det J Jᵀ) < w0`` and 0 otherwise.
   Then ``‖dq‖ <= ‖V‖/(2μ)`` stays bounded at a singularity.
4. **Joint velocity limit**: if some ``|dq_j| > dq_max_j`` the whole ``dq`` is
   scaled (direction kept).
5. **Joint position limits**: with ``q_lo = q_min + margin``, ``q_hi = q_max - margin``
   and ``d`` the distance (rad) to the bound a joint moves towards, it may move
   toward it at most ``min((q_hi - q)/horizon, v_brake(d))`` (so
   ``q + dq·horizon`` stays inside: it slows down linearly on approach and never
   commands past the margin; moving away is always allowed). ``v_brake(d)`` is the
   speed from which a jerk-limited stop with :data:`BRAKING_SHARE` of the joint's
   acceleration and jerk limits covers ``d`` (:func:`braking_speed`): the
   smoother cannot stop instantly, and far from the margin the linear look-ahead
   alone would allow speeds whose braking distance is longer than ``d``. A joint whose
   DLS velocity is out of bounds is clamped to its bound and removed, and the
   remaining joints re-solve the rest of the twist (the 7th DoF usually keeps
   the twist exact); repeated until every joint is in bounds. A final clip
   guarantees the bounds.

With ``workspace.enabled`` (:mod:`servo_app.control.workspace`) the Cartesian
workspace guard acts twice, on ``T_base_flange = FK(q)``: after step 2 it limits
the flange twist's speed towards every nearby boundary of the workspace (camera
and flange origins), and after step 5 it scales ``dq`` down (a factor in
[0, 1], which keeps every joint bound) if the twist the joints realise would
still move towards a boundary faster than allowed.

Integrating ``q += dq·dt`` with ``dt <= horizon`` therefore never leaves
``[q_lo, q_hi]`` once inside it.

The margin in a run: the commands are velocity *targets*, which the 1 kHz
jerk-limited smoother reaches only after a delay (longer still when it
synchronises all joints to the one with the largest change). The smoother's
position guard, given the same margin (``servo_app.loop.wiring.build_smoother``),
brakes a joint along its time-optimal jerk-limited profile as soon as its stop
point from the current velocity and acceleration would fall inside the margin;
the braking-speed bound above keeps the targets such that this guard rarely has
to act.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import Field

from drivers.transforms import adjoint, invert, validate_T, vector_norm
from drivers.types import PANDA_CARTESIAN_LIMITS, PANDA_LIMITS, RobotLimits
from servo_app.control.kinematics import PandaKinematics, manipulability
from servo_app.control.workspace import WorkspaceGuard, WorkspaceParams
from servo_app.params import Float, StageParams

#: Share of the joint acceleration and jerk limits the braking-speed bound assumes (the rest
#: is left for the smoother's delay in reaching a lower target).
BRAKING_SHARE = 0.5


def braking_speed(d: np.ndarray, a_max: np.ndarray, j_max: np.ndarray) -> np.ndarray:
    """Largest speed (rad/s) from which a jerk-limited stop covers at most ``d`` (rad).

    The stop starts at zero acceleration and uses deceleration up to ``a_max`` (rad/s²)
    and jerk up to ``j_max`` (rad/s³), per joint; it travels ``v·sqrt(v/J)`` when
    ``v <= A²/J`` (triangular deceleration) and ``v/2·(v/A + A/J)`` otherwise. ``d <= 0`` gives 0.
    """
    return BrakingSpeed(a_max, j_max)(d)


class BrakingSpeed:
    """:func:`braking_speed` for fixed limits, with the limits' constant terms computed once.

    Args:
        a_max: deceleration limit per joint (rad/s²).
        j_max: jerk limit per joint (rad/s³).
    """

    def __init__(self, a_max: np.ndarray, j_max: np.ndarray) -> None:
        A = np.asarray(a_max, dtype=np.float64)
        J = np.asarray(j_max, dtype=np.float64)
        self.J = J
        self.d_short = A**3 / J**2  # (rad) longest stop with a triangular deceleration
        self.v0_sq = A**4 / (4 * J * J)  # (rad²/s²)
        self.two_A = 2 * A  # (rad/s²)
        self.v_off = A * A / (2 * J)  # (rad/s)

    def __call__(self, d: np.ndarray) -> np.ndarray:
        """Largest speed (rad/s) per joint from which the stop covers at most ``d`` (rad); 0 for ``d <= 0``.

        ``d`` has the limits' shape, or a stack of such rows (one call for several distances).
        """
        d = np.maximum(np.asarray(d, dtype=np.float64), 0.0)
        v_short = np.cbrt(d * d * self.J)
        v_long = np.sqrt(self.v0_sq + self.two_A * d) - self.v_off
        return np.where(d <= self.d_short, v_short, v_long)


class JointMappingParams(StageParams):
    """``servo.mapping``: Cartesian caps, damped least squares and joint margins (SI units)."""

    v_max: Float = Field(
        0.25, gt=0.0, le=PANDA_CARTESIAN_LIMITS["v_max"], description="camera linear speed cap ‖v‖, m/s"
    )
    omega_max: Float = Field(
        0.5,
        gt=0.0,
        le=PANDA_CARTESIAN_LIMITS["omega_max"],
        description="camera angular speed cap ‖ω‖, rad/s",
    )
    dls_damping: Float = Field(
        0.1,
        ge=0.0,
        le=1.0,
        description="maximum damped-least-squares damping μ (at a singularity): dq = Jᵀ (J Jᵀ + μ² I)⁻¹ V",
    )
    manipulability_threshold: Float = Field(
        0.03,
        gt=0.0,
        le=1.0,
        description="DLS damping starts below this manipulability sqrt(det J Jᵀ) (Panda ready ≈ 0.08)",
    )
    joint_margin_rad: Float = Field(
        0.05, ge=0.0, le=0.5, description="never command closer than this to a joint position limit, rad"
    )
    limit_horizon_s: Float = Field(
        0.1, gt=0.0, le=5.0, description="look-ahead: q + dq·horizon must stay inside the joint margin, s"
    )
    workspace: WorkspaceParams = Field(
        default_factory=WorkspaceParams,
        description="Cartesian workspace of the camera and the flange (base frame, m)",
    )


@dataclass(frozen=True)
class MappingReport:
    """What the mapping limited for one command.

    Attributes:
        cartesian_scale: factor (<= 1) applied to the camera twist by the caps.
        manipulability: ``sqrt(det J Jᵀ)`` at q.
        damping: DLS damping μ used (0 = plain pseudo-inverse).
        velocity_scale: factor (<= 1) applied to dq for the joint velocity limits.
        clamped_joints: indices (0-based) of joints held at a position-limit bound.
        twist_residual: ``‖J dq - V_flange‖`` of the capped request (m/s, rad/s mixed).
        workspace: the workspace boundaries that limited the twist (``"camera: <boundary>"``...).
        workspace_scale: factor (<= 1) applied to dq so the realised twist respects the workspace guard.
    """

    cartesian_scale: float
    manipulability: float
    damping: float
    velocity_scale: float
    clamped_joints: tuple[int, ...]
    twist_residual: float
    workspace: tuple[str, ...] = ()
    workspace_scale: float = 1.0

    @property
    def limited(self) -> tuple[str, ...]:
        """Short names of every limit that acted, e.g. ``("cartesian_cap", "joint_limit:4")``."""
        out = []
        if self.cartesian_scale < 1.0:
            out.append("cartesian_cap")
        if self.damping > 0.0:
            out.append("damping")
        if self.velocity_scale < 1.0:
            out.append("joint_velocity")
        out += [f"joint_limit:{j + 1}" for j in self.clamped_joints]
        if self.workspace or self.workspace_scale < 1.0:
            out.append("workspace")
        return tuple(out)


@dataclass(frozen=True)
class JointCommand:
    """Joint velocities (rad/s, length 7) and the record of what was limited."""

    dq: np.ndarray
    report: MappingReport
    V_flange: np.ndarray  # requested flange twist after the caps (flange frame)


def cap_twist(v_c: np.ndarray, v_max: float, omega_max: float) -> tuple[np.ndarray, float]:
    """Scale a twist ``[v; ω]`` so that ``‖v‖ <= v_max`` and ``‖ω‖ <= omega_max``; (twist, factor)."""
    nv, nw = vector_norm(v_c[:3]), vector_norm(v_c[3:])
    k = min(1.0, v_max / nv if nv > 0 else 1.0, omega_max / nw if nw > 0 else 1.0)
    return v_c * k, k


def dls(J: np.ndarray, V: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares ``Jᵀ (J Jᵀ + μ² I)⁻¹ V``."""
    A = J @ J.T
    if damping > 0.0:
        A = A + damping**2 * np.eye(A.shape[0])
    try:
        return J.T @ np.linalg.solve(A, V)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(J) @ V


class JointMapper:
    """Maps camera twists to Panda joint velocities (see module docstring).

    Args:
        kinematics: the arm kinematics (its Data is reused; not thread-safe).
        T_flange_camera: hand-eye transform, camera pose in the flange frame (4x4, m).
        limits: joint limits the commands must respect: positions (with the margin) and
            ``dq_max`` (pass the smoother's scaled limits, so both stages use the same bound).
        params: mapping parameters.
    """

    def __init__(
        self,
        kinematics: PandaKinematics,
        T_flange_camera: np.ndarray,
        limits: RobotLimits = PANDA_LIMITS,
        params: JointMappingParams | None = None,
    ) -> None:
        self.kin = kinematics
        self.params = params or JointMappingParams()
        self.T_flange_camera = validate_T(T_flange_camera, "T_flange_camera").copy()
        self._T_camera_flange = invert(self.T_flange_camera)  # for check_goal, every servo update
        self.Ad_flange_camera = adjoint(self.T_flange_camera)
        if limits.n != kinematics.nq:
            raise ValueError(f"limits are for {limits.n} joints, the model has {kinematics.nq}")
        m = self.params.joint_margin_rad
        self.q_lo = np.asarray(limits.q_min, dtype=float) + m
        self.q_hi = np.asarray(limits.q_max, dtype=float) - m
        if np.any(self.q_lo >= self.q_hi):
            raise ValueError(f"joint_margin_rad {m} rad leaves no room between some joint limits")
        self.dq_max = np.asarray(limits.dq_max, dtype=float)
        self.brake_accel = BRAKING_SHARE * np.asarray(limits.ddq_max, dtype=float)
        self.brake_jerk = BRAKING_SHARE * np.asarray(limits.dddq_max, dtype=float)
        self._braking = BrakingSpeed(self.brake_accel, self.brake_jerk)
        ws = self.params.workspace
        self.workspace = WorkspaceGuard(ws, self.T_flange_camera, self.params.v_max) if ws.enabled else None

    def check_goal(self, T_base_camera_goal: np.ndarray) -> None:
        """Check a desired camera pose ``T_base_camera_goal`` (4x4, base frame, m) against the workspace.

        Raises:
            UnreachableGoal: its flange origin is out of the arm's reach, or the camera or the flange
                would be outside the workspace there (never raised with the guard disabled).
        """
        if self.workspace is None:
            return
        T_goal = np.asarray(T_base_camera_goal, dtype=np.float64) @ self._T_camera_flange
        problem = self.workspace.goal_problem(T_goal)
        if problem is not None:
            raise problem

    def damping_for(self, w: float) -> float:
        """Nakamura damping μ for manipulability ``w``."""
        w0 = self.params.manipulability_threshold
        return 0.0 if w >= w0 else self.params.dls_damping * (1.0 - w / w0)

    def bounds(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-joint (lower, upper) velocity bounds (rad/s) at ``q`` (rad) from the position margin.

        Towards a bound at distance ``d``: ``min(dq_max, d/horizon, braking_speed(d))``;
        0 once past it; away from it: ``dq_max``.
        """
        h = self.params.limit_horizon_s
        d = np.maximum(0.0, np.stack((self.q_hi - q, q - self.q_lo)))  # rows: to the upper, the lower bound
        v = np.minimum(self.dq_max, np.minimum(d / h, self._braking(d)))
        return -v[1], v[0]

    def map(self, v_camera: np.ndarray, q: np.ndarray) -> JointCommand:
        """Joint velocities realising the camera twist ``v_camera`` ([v; ω], camera frame) at ``q``.

        Raises:
            ValueError: wrong shapes or non-finite inputs.
        """
        v_camera = np.asarray(v_camera, dtype=np.float64)
        if v_camera.shape != (6,) or not np.isfinite(v_camera).all():
            raise ValueError(f"camera twist must be 6 finite values, got {v_camera}")
        q = np.asarray(q, dtype=np.float64)
        p = self.params
        v_capped, k_cart = cap_twist(v_camera, p.v_max, p.omega_max)
        V = self.Ad_flange_camera @ v_capped
        guard = self.workspace
        ws_limited: tuple[str, ...] = ()
        if guard is None:
            J = self.kin.jacobian(q, "local")  # validates q
        else:
            T_base_flange, J = self.kin.fk_and_jacobian(q, "local")  # validates q
            G_ws, b_ws = guard.constraints(T_base_flange)
            guarded = guard.project(G_ws, b_ws, V)
            V, ws_limited = guarded.V, guarded.limited

        w = manipulability(J)
        mu = self.damping_for(w)
        dq = dls(J, V, mu)

        peak = float((np.abs(dq) / self.dq_max).max())
        k_vel = 1.0 if peak <= 1.0 else 1.0 / peak
        if k_vel < 1.0:
            dq, V = dq * k_vel, V * k_vel

        lower, upper = self.bounds(q)
        free = np.ones(q.size, dtype=bool)
        dq_fixed = np.zeros(q.size)
        clamped: list[int] = []
        for _ in range(q.size):
            excess = np.maximum(dq - upper, lower - dq) * free
            if (excess <= 1e-12).all():
                break
            j = int(np.argmax(excess))
            dq_fixed[j] = np.clip(dq[j], lower[j], upper[j])
            free[j] = False
            clamped.append(j)
            if not free.any():
                dq = dq_fixed.copy()
                break
            Jf = J[:, free]
            V_rest = V - J @ dq_fixed
            mu_f = max(mu, self.damping_for(manipulability(Jf)))
            dq = dq_fixed.copy()
            dq[free] = dls(Jf, V_rest, mu_f)
        dq = np.minimum(np.maximum(dq, lower), upper)  # np.clip(dq, lower, upper) without its overhead
        k_ws = 1.0 if guard is None else guard.scale(G_ws, b_ws, J @ dq)
        if k_ws < 1.0:
            dq = dq * k_ws  # towards 0: stays within [lower, upper], which contains 0
        report = MappingReport(
            cartesian_scale=k_cart,
            manipulability=w,
            damping=mu,
            velocity_scale=k_vel,
            clamped_joints=tuple(sorted(clamped)),
            twist_residual=vector_norm(J @ dq - V),
            workspace=ws_limited,
            workspace_scale=k_ws,
        )
        return JointCommand(dq, report, V)
