"""``CalibrationView``: the hand-eye calibration wizard in rerun (``rgbd-servo calibrate --view``).

A :class:`calibration.wizard.WizardViewer`: the wizard (``calibration.wizard.run_wizard``) tells it
the board, the plan, every capture and the solve; it logs them to a
:class:`~servo_app.view.sinks.ViewSink` on the timeline ``capture`` (the capture's number: 1 =
the start pose; the plan is logged at 0):

==================================  =====================================================================
entity                              what (frames and units)
==================================  =====================================================================
``world``                           the robot base frame ``panda_link0`` (z up, m)
``world/board``                     the board's pose ``T_base_target``: from the start pose through the
                                    hand-eye guess, then the solve's; its points and outline (target
                                    frame, m)
``world/planned``                   the planned camera poses (``T_base_flange(q) · X_guess``): their
                                    optical centres (grey points) and viewing directions (6 cm, grey)
``world/captures/<label>``          each captured camera pose ``T_base_flange · X`` (X: the guess, after
                                    the solve the solved hand-eye) as axes with its image frustum: green
                                    when usable, red when rejected
``detection/image``                 the captured image (RGB or mono, px)
``detection/corners``               the detected board points (px; green usable, red rejected)
``detection/board``                 the board's outline projected with the capture's PnP pose (px)
``coverage/usable_poses``           usable captures so far
``coverage/axis_spread_deg``        the spread of the rotation axes between the usable captures' flange
                                    poses (deg; ``calibration.handeye_checks.motion_stats``) -- the
                                    solve needs ``min``: ``coverage/axis_spread_min_deg``
``coverage/image_cells``            share of the image's 4 x 3 cells that hold a detected point in some
                                    usable capture (0..1)
``quality/reprojection_px``         the capture's PnP reprojection RMS (px)
``quality/tilt_deg``                the board's tilt to the optical axis (deg)
``wizard``                          the wizard's console lines, each capture's verdict and the solve's
==================================  =====================================================================

Logging never takes the wizard down: every method catches what logging raises, and a viewer that
went away (:meth:`~servo_app.view.sinks.ViewSink.problem`) or a logging error is reported once
through ``warn``; the view then stops logging and the wizard goes on.

rerun is imported here, so this module is imported only when a view is asked for.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from drivers.types import Intrinsics
from servo_app.view.sinks import ViewSink

if TYPE_CHECKING:
    from calibration.poses import PlannedPose
    from calibration.target import CalibrationTarget
    from calibration.wizard import CaptureRecord, SessionSolve

# -- entity paths ----------------------------------------------------------------------------------
WORLD = "world"
BOARD = "world/board"
PLANNED = "world/planned"
CAPTURES = "world/captures"
DETECTION = "detection"
IMAGE = "detection/image"
CORNERS = "detection/corners"
BOARD_2D = "detection/board"
USABLE = "coverage/usable_poses"
AXIS_SPREAD = "coverage/axis_spread_deg"
AXIS_SPREAD_MIN = "coverage/axis_spread_min_deg"
IMAGE_CELLS = "coverage/image_cells"
REPROJECTION = "quality/reprojection_px"
TILT = "quality/tilt_deg"
LOG = "wizard"

#: The timeline: the capture's number (1 = the start pose; 0 = before the first capture).
TIMELINE = "capture"

#: Image cells (x, y) of the image coverage.
CELLS = (4, 3)

#: Drawn sizes (m): camera axes, viewing direction of a planned pose, frustum depth.
AXIS_M = 0.04
PLANNED_RAY_M = 0.06
FRUSTUM_M = 0.05

_GOOD = (40, 190, 60)
_BAD = (230, 50, 50)
_PLAN = (150, 150, 160)
_OUTLINE = (255, 200, 0)


def blueprint() -> rrb.Blueprint:
    """The layout: the board detection and the wizard's log left; pose coverage and plots right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="board detection", origin=DETECTION),
                rrb.TextLogView(name="wizard", origin=LOG),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Spatial3DView(name="pose coverage (base frame)", origin=WORLD),
                rrb.TimeSeriesView(name="coverage", origin="coverage"),
                rrb.TimeSeriesView(name="detection quality", origin="quality"),
                row_shares=[3, 1, 1],
            ),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


@dataclass
class CalibrationViewStats:
    """What a calibration view did.

    Attributes:
        sink: what it logged to; ``web_url``: the web page, if served.
        captures: captures logged; ``error``: the problem that stopped the view (None: none).
    """

    sink: str
    web_url: str | None = None
    captures: int = 0
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"sink": self.sink, "web_url": self.web_url, "captures": self.captures, "error": self.error}


@dataclass
class _Captured:
    """What the view keeps of a capture (to redraw it with the solved hand-eye)."""

    label: str
    T_base_flange: np.ndarray
    usable: bool


class CalibrationView:
    """Logs the calibration wizard to rerun (see the module docstring).

    Args:
        sink: where to log (``servo_app.view.sinks``); closed by :meth:`close`.
        warn: called once with a one-line message when the view stops on an error.
        min_axis_spread_deg: the solve's rotation-axis spread threshold (deg), drawn with the spread.
    """

    def __init__(
        self,
        sink: ViewSink,
        *,
        warn: Callable[[str], None] | None = None,
        min_axis_spread_deg: float | None = None,
    ) -> None:
        if min_axis_spread_deg is None:
            from calibration.handeye_inputs import Thresholds

            min_axis_spread_deg = Thresholds().min_axis_spread_deg
        self.sink = sink
        self.rec = sink.rec
        self.warn = warn
        self.min_axis_spread_deg = float(min_axis_spread_deg)
        self.stats = CalibrationViewStats(sink.description, sink.web_url)
        self._failed = False
        self._closed = False
        self._n = 0
        self._X = np.eye(4)
        self._intrinsics: Intrinsics | None = None
        self._target: CalibrationTarget | None = None
        self._board_set = False
        self._captured: list[_Captured] = []
        self._usable_G: list[np.ndarray] = []
        self._usable_C: list[np.ndarray] = []
        self._cells = np.zeros((CELLS[1], CELLS[0]), dtype=bool)
        self._setup_done = False
        #: the wizard's console lines reach :meth:`message` (a :class:`TeeConsole`)
        self.mirrors_console = False

    @property
    def error(self) -> str | None:
        """Why the view stopped (None while it logs)."""
        return self.stats.error

    # -- safety ---------------------------------------------------------------------------------
    def _guarded(self, what: Callable[[], None]) -> None:
        """Run one logging step unless the view stopped; a viewer problem or an exception stops it."""
        if self._failed or self._closed:
            return
        problem = self.sink.problem()
        if problem is not None:
            self._fail(problem)
            return
        try:
            if not self._setup_done:
                self._setup()
            what()
        except Exception as exc:  # logging must never take the wizard down
            self._fail(f"{type(exc).__name__}: {exc}")

    def _fail(self, message: str) -> None:
        """Stop the view and say so once (the wizard goes on)."""
        if self._failed:
            return
        self._failed = True
        self.stats.error = message
        if self.warn is not None:
            with contextlib.suppress(Exception):
                self.warn(f"live view stopped: {message}; the calibration goes on without it")

    def _setup(self) -> None:
        """The static part: layout, axes conventions, series names and colours."""
        self._setup_done = True
        rec = self.rec
        rec.send_blueprint(blueprint())
        rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(BOARD, rr.TransformAxes3D(AXIS_M), static=True)
        rec.log(USABLE, rr.SeriesLines(names=["usable poses"], colors=[_GOOD]), static=True)
        rec.log(
            AXIS_SPREAD,
            rr.SeriesLines(names=["rotation-axis spread (deg)"], colors=[(50, 90, 240)]),
            static=True,
        )
        rec.log(
            AXIS_SPREAD_MIN, rr.SeriesLines(names=["min for the solve (deg)"], colors=[_PLAN]), static=True
        )
        rec.log(
            IMAGE_CELLS, rr.SeriesLines(names=["image cells covered"], colors=[(230, 140, 30)]), static=True
        )
        rec.log(
            REPROJECTION,
            rr.SeriesPoints(names=["PnP reprojection (px)"], colors=[(200, 60, 160)]),
            static=True,
        )
        rec.log(TILT, rr.SeriesPoints(names=["board tilt (deg)"], colors=[(40, 160, 200)]), static=True)

    def _at(self, n: int) -> None:
        self.rec.set_time(TIMELINE, sequence=n)

    # -- the console ------------------------------------------------------------------------------
    def message(self, text: str, level: str = "INFO") -> None:
        """A console line of the wizard as a text-log entry (at the current capture)."""

        def log() -> None:
            self._at(self._n)
            self.rec.log(LOG, rr.TextLog(text, level=level))

        self._guarded(log)

    # -- WizardViewer ---------------------------------------------------------------------------
    def started(
        self, target: CalibrationTarget, intrinsics: Intrinsics, T_flange_camera_guess: np.ndarray
    ) -> None:
        """The board (points and outline in its frame, m), the camera intrinsics (px), the hand-eye guess."""

        def log() -> None:
            self._target, self._intrinsics = target, intrinsics
            self._X = np.array(T_flange_camera_guess, dtype=np.float64)
            rec = self.rec
            rec.log(
                f"{BOARD}/points",
                rr.Points3D(target.points, radii=[0.002], colors=[(30, 30, 30)]),
                static=True,
            )
            outline = np.vstack([target.outline(), target.outline()[:1]])
            rec.log(f"{BOARD}/outline", rr.LineStrips3D([outline], colors=[_OUTLINE]), static=True)
            self._at(0)
            rec.log(LOG, rr.TextLog(f"board {target.spec.describe()}", level="INFO"))

        self._guarded(log)

    def planned(self, poses: Sequence[PlannedPose]) -> None:
        """The planned camera poses (base frame, m): optical centres and viewing directions."""

        def log() -> None:
            if not poses:
                return
            T = np.array([p.T_base_camera for p in poses], dtype=np.float64)
            centres = T[:, :3, 3]
            rays = T[:, :3, 2] * PLANNED_RAY_M  # the optical axis (camera z) in the base frame
            self._at(0)
            labels = [f"planned {k}" for k in range(1, len(poses) + 1)]
            self.rec.log(
                PLANNED, rr.Points3D(centres, radii=[0.004], colors=[_PLAN], labels=labels, show_labels=False)
            )
            self.rec.log(
                f"{PLANNED}/rays", rr.Arrows3D(origins=centres, vectors=rays, colors=[_PLAN], radii=[0.001])
            )

        self._guarded(log)

    def captured(self, capture: CaptureRecord) -> None:
        """One capture: its image with the detection (px), its camera pose (base frame, m), coverage."""

        def log() -> None:
            self._n += 1
            self._at(self._n)
            self._log_capture(capture)
            self.stats.captures += 1

        self._guarded(log)

    def solved(self, solve: SessionSolve | None, error: str | None) -> None:
        """The solve: the captures redrawn with the solved hand-eye, the board's solved pose, the verdict."""

        def log() -> None:
            self._at(self._n)
            if solve is None:
                self.rec.log(LOG, rr.TextLog(f"calibration FAILED: {error}", level="ERROR"))
                return
            r = solve.result
            self._X = np.array(r.T_flange_camera, dtype=np.float64)
            for c in self._captured:
                self.rec.log(f"{CAPTURES}/{c.label}", _transform(c.T_base_flange @ self._X))
            self.rec.log(BOARD, _transform(r.T_base_target))
            verdict = "OK" if r.ok else "NOT OK"
            text = (
                f"solved ({r.method}, {r.n_poses} poses): consistency {r.consistency.rms_mm:.3f} mm / "
                f"{r.consistency.rms_deg:.4f} deg; verdict {verdict}"
            )
            self.rec.log(LOG, rr.TextLog(text, level="INFO" if r.ok else "WARN"))

        self._guarded(log)

    # -- one capture --------------------------------------------------------------------------------
    def _log_capture(self, c: CaptureRecord) -> None:
        rec = self.rec
        det, usable = c.detection, c.quality.usable
        colour = _GOOD if usable else _BAD
        image = np.asarray(c.frame.color)
        intr = c.frame.intrinsics
        rec.log(IMAGE, rr.Image(image) if image.ndim == 3 else rr.Image(image, color_model="L"))
        if det.n_points:
            rec.log(CORNERS, rr.Points2D(det.image_points, radii=[2.0], colors=[colour]))
        else:
            rec.log(CORNERS, rr.Clear(recursive=False))
        outline = self._projected_outline(det.T_camera_target, intr)
        if outline is not None:
            rec.log(BOARD_2D, rr.LineStrips2D([outline], colors=[_OUTLINE], radii=[1.0]))
        else:
            rec.log(BOARD_2D, rr.Clear(recursive=False))
        # the camera pose in the base frame (hand-eye guess until the solve), with its frustum
        path = f"{CAPTURES}/{c.label}"
        T_bc = np.asarray(c.T_base_flange, dtype=np.float64) @ self._X
        rec.log(path, _transform(T_bc), rr.TransformAxes3D(AXIS_M))
        rec.log(
            f"{path}/frustum",
            rr.Pinhole(
                image_from_camera=intr.K,
                resolution=[intr.width, intr.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=FRUSTUM_M,
                color=colour,
            ),
        )
        self._captured.append(_Captured(c.label, np.array(c.T_base_flange, dtype=np.float64), usable))
        if det.T_camera_target is not None and not self._board_set:
            rec.log(BOARD, _transform(T_bc @ det.T_camera_target))  # from the first pose through the guess
            self._board_set = True
        # coverage so far
        if usable and det.T_camera_target is not None:
            self._usable_G.append(np.array(c.T_base_flange, dtype=np.float64))
            self._usable_C.append(np.array(det.T_camera_target, dtype=np.float64))
            self._cells |= _cells_hit(det.image_points, intr, CELLS)
        rec.log(USABLE, rr.Scalars(float(len(self._usable_G))))
        rec.log(AXIS_SPREAD, rr.Scalars(self.axis_spread_deg()))
        rec.log(AXIS_SPREAD_MIN, rr.Scalars(self.min_axis_spread_deg))
        rec.log(IMAGE_CELLS, rr.Scalars(float(self._cells.mean())))
        if det.ok:
            rec.log(REPROJECTION, rr.Scalars(float(det.reprojection_rms_px)))
            rec.log(TILT, rr.Scalars(float(det.tilt_deg())))
        if not self.mirrors_console:  # else the wizard's own verdict line is logged already
            verdict = c.quality.text + (f" ({c.quality.reason})" if c.quality.reason else "")
            rec.log(LOG, rr.TextLog(f"{c.pose}: {verdict}", level="INFO" if usable else "WARN"))

    def axis_spread_deg(self) -> float:
        """Spread of the relative rotation axes of the usable captures' flange poses (deg; 0 below 3)."""
        if len(self._usable_G) < 3:
            return 0.0
        from calibration.handeye_checks import motion_stats

        return float(motion_stats(self._usable_G, self._usable_C).axis_spread_deg)

    def image_cells(self) -> float:
        """Share of the image's cells that hold a detected point of some usable capture (0..1)."""
        return float(self._cells.mean())

    def _projected_outline(self, T_camera_target: np.ndarray | None, intr: Intrinsics) -> np.ndarray | None:
        """The board's outline projected with ``T_camera_target`` (m) into the image (closed, px)."""
        if T_camera_target is None or self._target is None:
            return None
        corners = self._target.outline()
        corners = np.vstack([corners, corners[:1]])
        R, t = T_camera_target[:3, :3], T_camera_target[:3, 3]
        px, _ = cv2.projectPoints(corners, cv2.Rodrigues(R)[0], t, intr.K, intr.dist)
        return np.asarray(px, dtype=np.float64).reshape(-1, 2)

    # -- end ----------------------------------------------------------------------------------------
    def close(self) -> CalibrationViewStats:
        """Flush and close the sink (idempotent). Never raises."""
        if self._closed:
            return self.stats
        self._closed = True
        try:
            self.sink.close()
        except Exception as exc:
            self.stats.error = self.stats.error or f"closing the view: {type(exc).__name__}: {exc}"
        return self.stats


def _transform(T: np.ndarray) -> rr.Transform3D:
    """A rerun transform from a 4x4 pose (m) of the entity in its parent."""
    T = np.asarray(T, dtype=np.float64)
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def _cells_hit(points_px: np.ndarray, intr: Intrinsics, cells: tuple[int, int]) -> np.ndarray:
    """cells[1] x cells[0] boolean grid: which image cells hold one of ``points_px`` (N x 2, px)."""
    hit = np.zeros((cells[1], cells[0]), dtype=bool)
    p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    if not len(p):
        return hit
    u = np.clip((p[:, 0] + 0.5) / intr.width * cells[0], 0, cells[0] - 1e-9).astype(int)
    v = np.clip((p[:, 1] + 0.5) / intr.height * cells[1], 0, cells[1] - 1e-9).astype(int)
    hit[v, u] = True
    return hit


class TeeConsole:
    """A wizard console (``calibration.wizard.Console``) that also logs what it says and asks to a
    :class:`CalibrationView` (the wizard's text-log)."""

    def __init__(self, console: Any, view: CalibrationView) -> None:
        self.console, self.view = console, view
        view.mirrors_console = True

    def say(self, text: str) -> None:
        self.console.say(text)
        self.view.message(text, _level(text))

    def ask(self, prompt: str) -> str:
        self.view.message(prompt.strip())  # before waiting: the operator may be looking at the viewer
        return str(self.console.ask(prompt))


def _level(text: str) -> str:
    """The text-log level of a wizard console line."""
    head = text.lstrip()
    if "FAILED" in head or head.startswith(("error", "stopping the arm failed")):
        return "ERROR"
    if head.startswith(("REJECTED", "warning", "could not", "NOT ", "viewer stopped")):
        return "WARN"
    return "INFO"
