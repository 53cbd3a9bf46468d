"""What ``experiment paper`` runs: starts, pipelines, laws and the case list.

A **start** is an initial camera offset from the desired camera pose c*: ``(tx, ty, tz, rx, ry, rz)``
-- the translation of the camera in c* (m) and the rotation ``R = Rz Ry Rx`` (deg), as
``rgbd-servo run --offset`` takes it. The starts are drawn with a fixed seed in the paper's
range (|t| 10-20 cm, rotation 10-30 deg about a random axis), keeping only those with the whole
block in view, 22 cm or more in front, of *both* cameras of the hand (the SR300-like RGB-D and
the Basler-like planar camera share the mount), so that every pipeline starts from the same
positions; a draw the arm cannot reach, or from which some pipeline finds no pose of the block
in its first frames (``servo_app.experiments.run.start_check``), is replaced by the next draw.

A **pipeline** is a camera and its pose estimator (``perception.estimator``); a **law** is the
control scheme; a :class:`Case` is one lockstep run: pipeline x law x target (static block, or
the block riding the AGV) x start. The paper's figures each draw on some cases
(:attr:`Case.figures`); cases are shared between figures (Fig. 13's and Fig. 14c's run is the
RGB-D pipeline from start 0, also one of Figs. 10-11's eight).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from drivers.transforms import R_from_thetau, invert, make_T, xyz_rpy_from_T
from drivers.types import Intrinsics
from servo_app.loop.scene import offset_transform, visible

#: An initial camera offset from the desired pose: tx, ty, tz (m), rx, ry, rz (deg).
Offset6 = tuple[float, float, float, float, float, float]
Target = Literal["static", "moving"]

#: The paper's range of initial offsets: |translation| (m) and rotation angle (deg).
T_RANGE_M = (0.10, 0.20)
DEG_RANGE = (10.0, 30.0)
#: A start keeps every block corner this share of the image width inside the border, at >= Z_MIN_M.
VIEW_MARGIN = 0.04
Z_MIN_M = 0.22

#: Config overrides of every run: the sim's table and AGV deck are level, so the block rests level
#: (``target.rests_level``; without it the planar camera, which cannot see small tilts of the top
#: face, settles tilted by the unseen angle, about 1 mm of true error).
SCENE_OVERRIDES: dict[str, Any] = {"target.rests_level": True}

#: Constant gain of the classic law (1/s): the constant-gain reference of ``bench servo``.
CLASSIC_GAIN = 0.5
#: Why the traditional pipeline's run is not expected to converge (it is run for its cost and speed profile).
TRADITIONAL_EXPECTATION = (
    "this baseline's poses are off by millimetres and degrees in the sim and often fail the block check "
    "(the arm then holds), well above the convergence tolerance; the paper's converges in 500-600 "
    "iterations (Fig. 12)"
)
#: Moving target: the AGV starts driving this long after the run starts (s).
MOVING_START_S = 0.3


@dataclass(frozen=True)
class Pipeline:
    """A camera of the hand and its pose estimator.

    Attributes:
        name: key in :data:`PIPELINES`.
        title: what the report calls it.
        camera: the sim camera (``sr300`` RGB-D, ``basler`` planar).
        overrides: config overrides (dotted keys) that select it.
    """

    name: str
    title: str
    camera: str
    overrides: Mapping[str, Any]


PIPELINES: dict[str, Pipeline] = {
    "rgbd": Pipeline(
        "rgbd", "RGB-D camera, the paper's pipeline (rgbd)", "sr300", {"perception.estimator": "rgbd"}
    ),
    "planar": Pipeline(
        "planar",
        "planar camera, planar pipeline (planar)",
        "basler",
        {"camera.params.camera": "basler", "perception.estimator": "planar"},
    ),
    "traditional": Pipeline(
        "traditional",
        "RGB-D camera, traditional pipeline (FPFH + RANSAC + ICP)",
        "sr300",
        {"perception.estimator": "traditional"},
    ),
}


@dataclass(frozen=True)
class Law:
    """A control scheme: config overrides plus the ``RunOptions`` that select it.

    Attributes:
        name: key in :data:`LAWS`.
        title: what the report calls it.
        overrides: config overrides (dotted keys).
        servo_update: ``per_frame`` (the law once per vision iteration, its twist held) or
            ``predictive`` (the law at the control rate on FK + the target estimate).
        feed_forward: the moving target's velocity feed-forward (None: ``servo.feed_forward``).
        servo_every: control ticks (1 ms) between predictive updates.
    """

    name: str
    title: str
    overrides: Mapping[str, Any]
    servo_update: Literal["predictive", "per_frame"]
    feed_forward: bool | None
    servo_every: int = 1


LAWS: dict[str, Law] = {
    "classic": Law(
        "classic",
        f"classic PBVS v = -λ L⁺e, constant λ = {CLASSIC_GAIN:g} 1/s, once per vision iteration "
        "(paper eq. 21), no feed-forward",
        {"servo.pbvs.gain": CLASSIC_GAIN},
        "per_frame",
        False,
    ),
    "default": Law(
        "default",
        "this project's default: adaptive gain, predictive update (law every 4 ms on FK + the "
        "target estimate), velocity feed-forward, image-based acquisition",
        {},
        "predictive",
        None,
        servo_every=4,
    ),
}


@dataclass(frozen=True)
class Case:
    """One lockstep run (see the module docstring).

    Attributes:
        pipeline: key in :data:`PIPELINES`.
        law: key in :data:`LAWS`.
        target: ``static`` block on the table-top AGV, or ``moving`` (the AGV drives
            ``sim.agv.path`` from :data:`MOVING_START_S`).
        start: index of the start in :attr:`Plan.starts`.
        offset: that start (m, deg).
        max_time_s: the run's time limit (s of sim time); a static run ends when converged.
        figures: the paper's figures the case contributes to (``"10"``, ``"14b"``...).
        expect_converged: whether the case is expected to converge; the check fails only on
            an expected convergence that did not happen.
        expectation: why (one sentence for the report).
    """

    pipeline: str
    law: str
    target: Target
    start: int
    offset: Offset6
    max_time_s: float
    figures: tuple[str, ...]
    expect_converged: bool = True
    expectation: str = ""

    @property
    def name(self) -> str:
        """``<pipeline>-<law>-<target>-s<start>``, unique in a plan (also the run's log directory)."""
        return f"{self.pipeline}-{self.law}-{self.target}-s{self.start}"


@dataclass(frozen=True)
class Budget:
    """How much of the experiment a plan runs (full or ``--quick``).

    Attributes:
        starts: starts drawn (Figs. 10-11's positions).
        static_runs: ``(law, n, pipelines)``: the law runs the first ``n`` starts with each of
            ``pipelines`` on the static block.
        static_max_s: time limit of a static run (s).
        moving_max_s: length of a moving-target run (s).
        traditional_max_s: time limit of the traditional pipeline's run (s); it costs ~10x the
            others per frame.
        traditional_laws: laws the traditional pipeline runs with (from start 0).
        moving_laws: laws of the moving-target runs (both cameras, from start 0).
    """

    starts: int
    static_runs: tuple[tuple[str, int, tuple[str, ...]], ...]
    static_max_s: float
    moving_max_s: float
    traditional_max_s: float
    traditional_laws: tuple[str, ...] = ("classic", "default")
    moving_laws: tuple[str, ...] = ("classic", "default")


FULL = Budget(
    starts=8,
    static_runs=(("classic", 8, ("planar", "rgbd")), ("default", 8, ("planar", "rgbd"))),
    static_max_s=25.0,
    moving_max_s=10.0,
    traditional_max_s=5.0,
)
#: ``--quick``: 2 starts, the default law only (the classic law needs ~12 s of sim per run), shorter
#: moving-target and traditional runs.
QUICK = Budget(
    starts=2,
    static_runs=(("default", 2, ("planar", "rgbd")),),
    static_max_s=16.0,
    moving_max_s=8.0,  # the planar camera's moving run converges at about 4.7 s: 5 s was marginal
    traditional_max_s=1.0,
    traditional_laws=("default",),
    moving_laws=("default",),
)


@dataclass(frozen=True)
class Plan:
    """The runs of one experiment.

    Attributes:
        seed: the experiment's seed (starts, ``run.seed``, ``sim.seed``).
        quick: a ``--quick`` plan.
        budget: its :class:`Budget`.
        starts: the starts (m, deg), index = :attr:`Case.start`.
        cases: the runs, in the order they are run.
        moving_speed: the AGV's cruise speed in the moving-target runs (m/s).
        rejected: draws not taken as starts, and why (in view, but unreachable or not seen by
            some pipeline).
    """

    seed: int
    quick: bool
    budget: Budget
    starts: list[Offset6]
    cases: list[Case] = field(default_factory=list)
    moving_speed: float = 0.05
    rejected: list[tuple[Offset6, str]] = field(default_factory=list)


def draw_start(rng: np.random.Generator) -> Offset6:
    """One offset in the paper's range: |t| in :data:`T_RANGE_M` along a random direction and a
    rotation in :data:`DEG_RANGE` about a random axis (in c*), rounded to 0.1 mm and 0.01 deg."""
    d = rng.normal(size=3)
    t = d / np.linalg.norm(d) * rng.uniform(*T_RANGE_M)
    a = rng.normal(size=3)
    tu = a / np.linalg.norm(a) * math.radians(rng.uniform(*DEG_RANGE))
    _, rpy = xyz_rpy_from_T(make_T(R_from_thetau(tu), t))
    tx, ty, tz = (round(float(v), 4) for v in t)
    rx, ry, rz = (round(math.degrees(float(v)), 2) for v in rpy)
    return (tx, ty, tz, rx, ry, rz)


def in_view(
    offset: Offset6, cameras: Sequence[Intrinsics], T_cdes_object: np.ndarray, size: Sequence[float]
) -> bool:
    """Whether the whole block is in view of every camera (margin :data:`VIEW_MARGIN`, >= :data:`Z_MIN_M`)
    with the camera at ``offset`` from c* (``T_cdes_object``: the block in c*, 4x4, m)."""
    T_c_o = invert(offset_transform(offset)) @ np.asarray(T_cdes_object, dtype=np.float64)
    return all(visible(intr, T_c_o, size, margin_frac=VIEW_MARGIN, z_min=Z_MIN_M) for intr in cameras)


def draw_starts(
    n: int,
    seed: int,
    cameras: Sequence[Intrinsics],
    T_cdes_object: np.ndarray,
    size: Sequence[float],
    accept: Callable[[Offset6, int], str | None] | None = None,
    rejected: list[tuple[Offset6, str]] | None = None,
    max_draws: int = 100_000,
) -> list[Offset6]:
    """The first ``n`` draws of :func:`draw_start` (``default_rng(seed)``) in view of every camera
    (:func:`in_view`) and accepted: ``accept(offset, index)`` returns None to take the draw as start
    ``index``, else why not (the draw and the reason go to ``rejected``).

    Raises:
        RuntimeError: fewer than ``n`` acceptable starts in ``max_draws`` draws.
    """
    rng = np.random.default_rng(seed)
    out: list[Offset6] = []
    for _ in range(max_draws):
        if len(out) == n:
            return out
        off = draw_start(rng)
        if not in_view(off, cameras, T_cdes_object, size):
            continue
        why = None if accept is None else accept(off, len(out))
        if why is None:
            out.append(off)
        elif rejected is not None:
            rejected.append((off, why))
    raise RuntimeError(f"only {len(out)} of {n} starts in view and accepted in {max_draws} draws")


def moving_lag_m(speed: float, gain: float) -> float:
    """Steady-state lag (m) of a constant-gain P law without feed-forward behind a target at ``speed``
    (m/s): ė = -λe + v gives e = v/λ."""
    return speed / gain


def _static_figures(pipeline: str, start: int) -> tuple[str, ...]:
    figs: list[str] = ["10", "11"] if pipeline in ("rgbd", "planar") else []
    if start == 0:
        figs += {"rgbd": ["13", "14c"], "planar": ["14a"], "traditional": ["12"]}[pipeline]
    return tuple(figs)


def build_plan(
    starts: Sequence[Offset6],
    *,
    seed: int,
    quick: bool,
    moving_speed: float = 0.05,
    budget: Budget | None = None,
) -> Plan:
    """The case list: per start and law, the planar and the RGB-D pipelines on the static block
    (Figs. 10, 11; start 0 also Figs. 13, 14a, 14c); from start 0 the traditional pipeline
    (Fig. 12) and both cameras on the moving target (Figs. 14b, 14d).

    Args:
        starts: the starts, at least ``budget.starts`` of them (m, deg).
        seed: the experiment's seed.
        quick: the ``--quick`` plan (:data:`QUICK` unless ``budget`` is given).
        moving_speed: the AGV's cruise speed (m/s).
        budget: override the full/quick budget.
    """
    b = budget or (QUICK if quick else FULL)
    if len(starts) < b.starts:
        raise ValueError(f"the plan needs {b.starts} starts, got {len(starts)}")
    chosen = list(starts[: b.starts])
    cases: list[Case] = []
    for k, off in enumerate(chosen):
        for law, n, pipelines in b.static_runs:
            if k >= n:
                continue
            for pipeline in pipelines:
                cases.append(
                    Case(
                        pipeline,
                        law,
                        "static",
                        k,
                        off,
                        b.static_max_s,
                        _static_figures(pipeline, k),
                        True,
                        "static block: the paper's eight positions all converge (Figs. 10-11, 14a, 14c)",
                    )
                )
    for law in b.traditional_laws:
        cases.append(
            Case(
                "traditional",
                law,
                "static",
                0,
                chosen[0],
                b.traditional_max_s,
                _static_figures("traditional", 0),
                False,
                TRADITIONAL_EXPECTATION,
            )
        )
    for law in b.moving_laws:
        for pipeline in ("planar", "rgbd"):
            figs = ("14b",) if pipeline == "planar" else ("14d",)
            if LAWS[law].feed_forward is False:
                lag = moving_lag_m(moving_speed, CLASSIC_GAIN)
                expect, why = (
                    False,
                    f"no feed-forward: a constant gain λ = {CLASSIC_GAIN:g} 1/s lags a target at "
                    f"{moving_speed:g} m/s by v/λ = {1e3 * lag:.0f} mm, beyond the tolerance",
                )
            else:
                expect, why = True, "feed-forward of the target's estimated velocity removes the lag"
            cases.append(Case(pipeline, law, "moving", 0, chosen[0], b.moving_max_s, figs, expect, why))
    return Plan(seed, quick, b, chosen, cases, moving_speed)
