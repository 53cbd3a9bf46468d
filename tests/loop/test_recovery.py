"""PerceptionRecovery (restart a dead perception process up to N times) and the signal helpers."""

from __future__ import annotations

import os
import signal

import pytest

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control import JointSmoother
from servo_app.loop.control_thread import ControlCore
from servo_app.loop.recovery import PerceptionRecovery
from servo_app.loop.signals import PLEASE_WAIT, StopFlag, handle_signals, startup_signals, was_interrupted
from servo_app.loop.status import EndReason, EventKind


class Mortal:
    """A stand-in for a perception process: dies on request; ``restart`` may fail."""

    def __init__(self, restart_fails: bool = False) -> None:
        self.alive = True
        self.exitcode: int | None = None
        self.starts = 1
        self.restart_fails = restart_fails

    def kill(self) -> None:
        self.alive, self.exitcode = False, -9

    def restart(self) -> None:
        if self.restart_fails:
            raise RuntimeError("the perception process failed to start")
        self.starts += 1
        self.alive, self.exitcode = True, None

    def estimate(self, frame):  # pragma: no cover - not called here
        raise AssertionError


def core() -> ControlCore:
    return ControlCore(JointSmoother(PANDA_LIMITS, 1e-3, 0.5, q0=PANDA_Q_READY), None)


def test_restarts_up_to_the_limit_then_ends_the_run():
    est, c = Mortal(), core()
    rec = PerceptionRecovery(est, c, max_restarts=2)
    assert rec.check() and est.starts == 1  # alive: nothing to do
    for k in (1, 2):
        est.kill()
        assert rec.check() and est.alive and est.starts == 1 + k
    est.kill()
    assert not rec.check() and not est.alive
    c.apply_posted(1.0)
    restarts = [e.detail for e in c.events if e.kind is EventKind.PERCEPTION_RESTART]
    assert restarts == [
        "perception process died (exit code -9); restarting (1/2)",
        "perception process died (exit code -9); restarting (2/2)",
    ]
    assert c.end is EndReason.PERCEPTION_FAILED and "2 restart(s) allowed, all used" in c.terminal
    assert rec.summary() == {
        "supervised": True,
        "deaths": 3,
        "restarts": 2,
        "max_restarts": 2,
        "failed": True,
    }
    assert not rec.check()  # stays failed, nothing posted twice
    c.apply_posted(1.1)
    assert sum(e.kind is EventKind.TERMINAL for e in c.events) == 1


def test_a_failed_restart_ends_the_run_and_in_process_estimators_are_ignored():
    est, c = Mortal(restart_fails=True), core()
    rec = PerceptionRecovery(est, c, max_restarts=2)
    est.kill()
    assert not rec.check()
    c.apply_posted(0.5)
    assert c.end is EndReason.PERCEPTION_FAILED and "restart failed: RuntimeError" in c.terminal
    plain = PerceptionRecovery(object(), core())
    assert plain.check() and plain.summary()["supervised"] is False


def test_a_second_signal_while_stopping_only_says_please_wait(capfd):
    flag = StopFlag()
    with handle_signals(flag):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)  # would have raised KeyboardInterrupt and cut the stop short
        os.kill(os.getpid(), signal.SIGTERM)
    assert flag.requested and flag.detail == "SIGINT" and flag.count == 3
    assert capfd.readouterr().err.count(PLEASE_WAIT.decode()) == 2


def test_start_up_interrupts_are_recognised_also_when_a_library_wraps_them():
    def import_interrupted():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc

    with pytest.raises(ImportError) as info:
        import_interrupted()
    assert was_interrupted(info.value) and was_interrupted(KeyboardInterrupt())
    assert not was_interrupted(ImportError("no module named open3d"))
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt, match="SIGTERM"), startup_signals():
        os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is before


def test_run_settings_come_from_the_option_then_the_config_then_the_default():
    from types import SimpleNamespace

    from servo_app.loop.session import run_setting

    cfg = SimpleNamespace(run=SimpleNamespace(perception_restarts=5))
    assert run_setting(cfg, 1, "perception_restarts", 2) == 1
    assert run_setting(cfg, None, "perception_restarts", 2) == 5
    assert run_setting(cfg, None, "camera_loss_grace_s", 2.0) == 2.0  # a key the config does not have
