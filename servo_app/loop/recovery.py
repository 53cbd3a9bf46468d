"""Recovery policy for a perception process that died (``kill -9``, a crash in a native library).

Perception may run in a child process
(:class:`~servo_app.loop.realtime.ProcessEstimator`). When that process is
gone every frame comes back "not found", so the arm holds (``LOST``/``STALE``,
a jerk-limited stop) -- safe, but the run would idle until its time limit.
:class:`PerceptionRecovery`, called by the runner after each vision step:

* restarts a dead process up to ``max_restarts`` times in a run, with a
  ``perception_restart`` event each time (the arm keeps holding meanwhile and
  resumes under the core's usual rule once poses are fused again);
* after that, or when a restart fails, ends the run: a terminal
  ``PERCEPTION_FAILED`` stop (jerk-limited, non-zero exit status).

Estimators running in the runner's own process cannot die on their own;
exceptions they raise are reported per frame by the vision worker.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from servo_app.loop.control_thread import ControlCore
from servo_app.loop.status import EndReason, EventKind

#: Default number of restarts of a dead perception process in one run.
DEFAULT_MAX_RESTARTS = 2


@runtime_checkable
class RestartableEstimator(Protocol):
    """An estimator living in a process of its own, which can die and be started again."""

    @property
    def alive(self) -> bool: ...

    @property
    def exitcode(self) -> int | None: ...

    def restart(self) -> None: ...


class PerceptionRecovery:
    """Restart a dead perception process, at most ``max_restarts`` times (see module docstring).

    Args:
        estimator: the run's estimator (anything but a :class:`RestartableEstimator` is ignored).
        core: the control core events and the terminal stop are posted to.
        max_restarts: restarts allowed in the run (0 = end the run at the first death).
    """

    def __init__(self, estimator: Any, core: ControlCore, max_restarts: int = DEFAULT_MAX_RESTARTS) -> None:
        if max_restarts < 0:
            raise ValueError(f"max_restarts must be >= 0, got {max_restarts}")
        self.estimator = estimator if isinstance(estimator, RestartableEstimator) else None
        self.core = core
        self.max_restarts = int(max_restarts)
        self.restarts = 0
        self.deaths = 0
        self.failed = False

    def check(self) -> bool:
        """After a vision step: restart the process if it died; False once the run must end."""
        est = self.estimator
        if est is None or self.failed or est.alive:
            return not self.failed
        self.deaths += 1
        why = f"perception process died (exit code {est.exitcode})"
        if self.restarts >= self.max_restarts:
            return self._give_up(f"{why}; {self.restarts} restart(s) allowed, all used")
        self.restarts += 1
        self.core.post_event(
            EventKind.PERCEPTION_RESTART, f"{why}; restarting ({self.restarts}/{self.max_restarts})"
        )
        try:
            est.restart()
        except Exception as exc:
            return self._give_up(f"{why}; restart failed: {type(exc).__name__}: {exc}")
        return True

    def _give_up(self, detail: str) -> bool:
        self.failed = True
        self.core.post_stop(EndReason.PERCEPTION_FAILED, detail)
        return False

    def summary(self) -> dict[str, Any]:
        """For the run summary: whether a process was supervised, deaths, restarts, the limit."""
        return {
            "supervised": self.estimator is not None,
            "deaths": self.deaths,
            "restarts": self.restarts,
            "max_restarts": self.max_restarts,
            "failed": self.failed,
        }
