"""Cartesian workspace guard: the camera and the flange slow down and stop before leaving the workspace.

The workspace (``servo.mapping.workspace``, :class:`WorkspaceParams`) is a convex
region of the robot base frame (``panda_link0``, m), the intersection of
half-spaces ``n·p + d >= 0`` (``n`` a unit normal pointing inside, ``d`` in m):

* ``box``: an axis-aligned box ``min <= p <= max`` (six half-spaces);
* ``half_spaces``: any others (a wall, a slanted guard), each with a name;
* the table: ``z >= table_z_m + min_camera_height_m``.

Two points are guarded: the camera optical centre (the origin of
``T_flange_camera``) and the flange origin (``panda_link8``). Their base-frame
positions come from ``T_base_flange = FK(q)`` and the hand-eye ``T_flange_camera``.

**Velocity guard** (:meth:`WorkspaceGuard.limit`), like the joint margins of
:mod:`servo_app.control.joint_mapping`: with ``s`` the signed distance (m) of a
point to a boundary, the speed towards that boundary is at most
``v_max · max(s, 0) / margin_m`` -- unlimited farther than ``margin_m``, falling
linearly to zero at the boundary, so the distance decays at most exponentially
(time constant ``margin_m / v_max``) and the boundary is never crossed. Motion
along or away from a boundary is never limited. Every (point, boundary) pair is
a linear constraint ``g·V >= -b`` on the flange twist ``V = [v; ω]`` (flange
frame, m/s and rad/s)::

    u = R (v + ω × r)              velocity of the point r (flange frame) in base axes
    n·u = m·v + (r × m)·ω,   m = Rᵀ n      ->   g = [m; r × m],   b = k·max(s, 0),  k = v_max / margin_m

``limit`` projects ``V`` onto the violated constraints (the smallest change of
``V``, most violated first: a rotation that swings the camera towards a boundary
may be kept while the flange backs away) and finally scales it by the largest factor in
[0, 1] that satisfies them all (``V = 0`` always does: stopping is always
allowed). :meth:`WorkspaceGuard.feasible_scale` is that last step alone, for the
twist the joints actually realise.

**Goal check** (:meth:`WorkspaceGuard.goal_problem`): a desired flange pose is
*out of reach* when its origin is farther than ``reach_m`` from the Panda's
shoulder (the joint-2 axis, :data:`PANDA_SHOULDER` above the base origin: the
centre of the 0.855 m reach sphere of Franka's data sheet), and *outside the
workspace* when the camera or the flange would be outside it there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field, StrictStr, field_validator, model_validator

from drivers.transforms import vector_norm
from servo_app.params import Bool, Float, StageParams

#: Franka's data-sheet reach of the Panda (m): the flange origin stays within this of the shoulder.
PANDA_REACH_M = 0.855
#: Centre of the reach sphere in the base frame (m): the joint-2 axis, 0.333 m above the base origin.
PANDA_SHOULDER = (0.0, 0.0, 0.333)
_SHOULDER = np.array(PANDA_SHOULDER)
_SHOULDER.setflags(write=False)

#: Velocity slack (m/s) before a realised twist counts as moving towards a boundary (numerical noise).
_SPEED_TOL = 1e-6

Vec3 = tuple[Float, Float, Float]
GoalKind = Literal["out_of_reach", "outside_workspace"]


class WorkspaceBox(StageParams):
    """``servo.mapping.workspace.box``: an axis-aligned box in the base frame (m)."""

    min: Vec3 = Field((-0.3, -0.7, 0.0), description="lower corner x, y, z in the base frame, m")
    max: Vec3 = Field((0.9, 0.7, 1.2), description="upper corner x, y, z in the base frame, m")

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        bad = [axis for axis, lo, hi in zip("xyz", self.min, self.max, strict=True) if not lo < hi]
        if bad:
            raise ValueError(
                f"got min {list(self.min)}, max {list(self.max)}; expected min < max on every axis "
                f"(not on {', '.join(bad)})"
            )
        return self


class HalfSpace(StageParams):
    """One item of ``servo.mapping.workspace.half_spaces``: inside when ``n·p + d >= 0`` (base frame)."""

    name: StrictStr = Field(min_length=1, description="what the plane is (a wall, a guard), for messages")
    n: Vec3 = Field(description="normal pointing into the workspace, base frame (any non-zero length)")
    d: Float = Field(
        description="offset, m (for a unit n: the plane is at distance -d along n from the base)"
    )

    @field_validator("n")
    @classmethod
    def _non_zero(cls, n: tuple[float, float, float]) -> tuple[float, float, float]:
        if math.hypot(*n) < 1e-9:
            raise ValueError(f"got {list(n)}; expected a non-zero normal")
        return n

    def unit(self) -> tuple[np.ndarray, float]:
        """(unit normal, offset in m) describing the same half-space."""
        n = np.asarray(self.n, dtype=np.float64)
        norm = float(np.linalg.norm(n))
        return n / norm, float(self.d) / norm


class WorkspaceParams(StageParams):
    """``servo.mapping.workspace``: where the camera and the flange may go (base frame, m)."""

    enabled: Bool = Field(True, description="guard the workspace (false: no Cartesian guard, no goal check)")
    box: WorkspaceBox | None = Field(
        default_factory=WorkspaceBox,
        description="axis-aligned box the camera and flange stay in; null = none",
    )
    half_spaces: tuple[HalfSpace, ...] = Field(
        (), description="more planes the camera and flange stay on the inside of: {name, n, d}, n·p + d >= 0"
    )
    table_z_m: Float = Field(0.0, ge=-2.0, le=2.0, description="height of the table top in the base frame, m")
    min_camera_height_m: Float = Field(
        0.15,
        ge=0.0,
        le=1.0,
        description="the camera optical centre and the flange origin stay at least this high above the "
        "table, m (the hand's fingertips reach about 0.06 m below the camera when it looks down)",
    )
    margin_m: Float = Field(
        0.05,
        gt=0.0,
        le=0.5,
        description="within this distance of a boundary the speed towards it falls linearly to 0, m",
    )
    reach_m: Float = Field(
        PANDA_REACH_M,
        gt=0.0,
        le=PANDA_REACH_M,
        description="a desired flange position farther than this from the shoulder is out of reach, m",
    )

    @model_validator(mode="after")
    def _table_inside_box(self) -> WorkspaceParams:
        floor = self.table_z_m + self.min_camera_height_m
        if self.box is not None and floor >= self.box.max[2]:
            raise ValueError(
                f"got table_z_m + min_camera_height_m = {floor:g} m, at or above box.max z "
                f"{self.box.max[2]:g} m; expected room between the table and the top of the box"
            )
        return self


@dataclass(frozen=True)
class Boundary:
    """One half-space of the workspace: inside when ``n·p + d >= 0`` (unit ``n``, base frame, m)."""

    n: np.ndarray
    d: float
    label: str


def boundaries(params: WorkspaceParams) -> tuple[Boundary, ...]:
    """Every half-space of the workspace ``params`` describe (box faces, planes, the table)."""
    out: list[Boundary] = []
    if params.box is not None:
        for i, axis in enumerate("xyz"):
            e = np.eye(3)[i]
            lo, hi = params.box.min[i], params.box.max[i]
            out.append(Boundary(e, -float(lo), f"the workspace box ({axis} >= {lo:g} m)"))
            out.append(Boundary(-e, float(hi), f"the workspace box ({axis} <= {hi:g} m)"))
    for h in params.half_spaces:
        n, d = h.unit()
        out.append(Boundary(n, d, f"half-space {h.name!r}"))
    floor = params.table_z_m + params.min_camera_height_m
    out.append(
        Boundary(
            np.array([0.0, 0.0, 1.0]),
            -floor,
            f"the minimum height above the table (z >= {floor:g} m)",
        )
    )
    return tuple(out)


def _skew(r: np.ndarray) -> np.ndarray:
    """``[r]x`` with ``[r]x m = r × m``."""
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


class UnreachableGoal(ValueError):
    """A desired pose the arm cannot or must not reach (``kind``: out_of_reach or outside_workspace)."""

    def __init__(self, kind: GoalKind, message: str) -> None:
        super().__init__(message)
        self.kind: GoalKind = kind


@dataclass(frozen=True)
class GuardResult:
    """A flange twist after the guard and the boundaries that limited it (their labels, with the point)."""

    V: np.ndarray
    limited: tuple[str, ...]


class WorkspaceGuard:
    """Velocity guard and goal check of one workspace (see module docstring).

    Args:
        params: the workspace.
        T_flange_camera: hand-eye, camera optical frame in the flange frame (4x4, m); its origin is guarded.
        v_max: speed (m/s) allowed towards a boundary at ``margin_m`` from it (the mapping's camera cap).
    """

    def __init__(self, params: WorkspaceParams, T_flange_camera: np.ndarray, v_max: float) -> None:
        if v_max <= 0:
            raise ValueError(f"v_max must be > 0 m/s, got {v_max}")
        self.params = params
        self.bounds = boundaries(params)
        self.N = np.array([b.n for b in self.bounds])  # (m, 3)
        self.D = np.array([b.d for b in self.bounds])  # (m,)
        self.points: tuple[tuple[str, np.ndarray], ...] = (
            ("camera", np.asarray(T_flange_camera, dtype=np.float64)[:3, 3].copy()),
            ("flange", np.zeros(3)),
        )
        self.rate = float(v_max) / params.margin_m  # k, 1/s
        self._r = np.array([r for _, r in self.points])  # (points, 3), flange frame
        self._skew_rT = [_skew(r).T for r in self._r]  # r × m = m @ [r]xᵀ for a row m

    # -- geometry ----------------------------------------------------------------------------
    def point_positions(self, T_base_flange: np.ndarray) -> dict[str, np.ndarray]:
        """Base-frame positions (m) of the guarded points at ``T_base_flange``."""
        T = np.asarray(T_base_flange, dtype=np.float64)
        return {name: T[:3, :3] @ r + T[:3, 3] for name, r in self.points}

    def distances(self, p: np.ndarray) -> np.ndarray:
        """Signed distances (m, >= 0 inside) of the base-frame point ``p`` to every boundary."""
        return self.N @ np.asarray(p, dtype=np.float64) + self.D

    def outside(self, T_base_flange: np.ndarray) -> str | None:
        """Why the camera or the flange is outside the workspace at ``T_base_flange`` (None: inside)."""
        worst: tuple[float, str] | None = None
        for name, p in self.point_positions(T_base_flange).items():
            s = self.distances(p)
            j = int(np.argmin(s))
            if s[j] < 0 and (worst is None or s[j] < worst[0]):
                xyz = ", ".join(f"{v:.3f}" for v in p)
                worst = (
                    float(s[j]),
                    f"the {name} at [{xyz}] m is {-1e3 * s[j]:.0f} mm beyond {self.bounds[j].label}",
                )
        return None if worst is None else worst[1]

    def clearance(self, T_base_flange: np.ndarray) -> tuple[float, str]:
        """Smallest signed distance (m) of a guarded point to a boundary, and ``"<point> to <boundary>"``."""
        best = (math.inf, "")
        for name, p in self.point_positions(T_base_flange).items():
            s = self.distances(p)
            j = int(np.argmin(s))
            if s[j] < best[0]:
                best = (float(s[j]), f"{name} to {self.bounds[j].label}")
        return best

    # -- velocity guard ----------------------------------------------------------------------
    def constraints(self, T_base_flange: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G, b): a flange twist V (flange frame) must satisfy ``G @ V >= -b``, a row per point and boundary.

        Row order: every boundary for the first point, then for the next (see :meth:`label`).
        """
        T = np.asarray(T_base_flange, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        M = self.N @ R  # rows: Rᵀ n
        m = len(self.bounds)
        G = np.empty((len(self.points) * m, 6))
        s = (self._r @ R.T + t) @ self.N.T + self.D  # (points, boundaries) signed distances, m
        for i, skew_rT in enumerate(self._skew_rT):
            G[i * m : (i + 1) * m, :3] = M
            G[i * m : (i + 1) * m, 3:] = M @ skew_rT  # rows: r × m
        return G, self.rate * np.maximum(s.ravel(), 0.0)

    def label(self, row: int) -> str:
        """``"<point>: <boundary>"`` of a row of :meth:`constraints`."""
        i, j = divmod(row, len(self.bounds))
        return f"{self.points[i][0]}: {self.bounds[j].label}"

    @staticmethod
    def scale(G: np.ndarray, b: np.ndarray, V: np.ndarray) -> float:
        """Largest α in [0, 1] with ``G @ (α V) >= -b`` (to a numerical slack); 0 always is, as b >= 0."""
        rate = G @ V
        bad = rate < -(b + _SPEED_TOL)
        if not bad.any():
            return 1.0
        return float(np.clip(np.min(b[bad] / -rate[bad]), 0.0, 1.0))

    def project(self, G: np.ndarray, b: np.ndarray, V_flange: np.ndarray, passes: int = 12) -> GuardResult:
        """``V_flange`` within the constraints ``(G, b)`` of :meth:`constraints` (see module docstring)."""
        V = np.array(V_flange, dtype=np.float64)
        acted: set[int] = set()
        for _ in range(passes):
            slack = G @ V + b
            j = int(np.argmin(slack))
            if slack[j] >= -_SPEED_TOL:
                break
            V = V - (slack[j] / float(G[j] @ G[j])) * G[j]
            acted.add(j)
        alpha = self.scale(G, b, V)
        if alpha < 1.0:
            acted |= {int(j) for j in np.flatnonzero(G @ V + b < -_SPEED_TOL)}
            V = V * alpha
        return GuardResult(V, tuple(self.label(j) for j in sorted(acted)))

    def limit(self, T_base_flange: np.ndarray, V_flange: np.ndarray) -> GuardResult:
        """The flange twist (flange frame) with its speed towards every nearby boundary limited."""
        G, b = self.constraints(T_base_flange)
        return self.project(G, b, V_flange)

    def feasible_scale(self, T_base_flange: np.ndarray, V_flange: np.ndarray) -> float:
        """Largest factor in [0, 1] that keeps the twist ``V_flange`` (flange frame) within the guard."""
        G, b = self.constraints(T_base_flange)
        return self.scale(G, b, np.asarray(V_flange, dtype=np.float64))

    # -- goal --------------------------------------------------------------------------------
    def reach_needed(self, T_base_flange_goal: np.ndarray) -> float:
        """Distance (m) from the shoulder to the desired flange origin."""
        p = np.asarray(T_base_flange_goal, dtype=np.float64)[:3, 3]
        return vector_norm(p - _SHOULDER)

    def goal_problem(self, T_base_flange_goal: np.ndarray) -> UnreachableGoal | None:
        """Why a desired flange pose (4x4, base frame, m) cannot be servoed to, or None."""
        need = self.reach_needed(T_base_flange_goal)
        if need > self.params.reach_m:
            return UnreachableGoal(
                "out_of_reach", f"target out of reach: needs {need:.2f} m, reach {self.params.reach_m:.2f} m"
            )
        why = self.outside(T_base_flange_goal)
        if why is not None:
            return UnreachableGoal("outside_workspace", f"desired camera pose outside the workspace: {why}")
        return None
