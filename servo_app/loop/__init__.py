"""The servo loop: vision at camera rate, smoothing/commands at 1 kHz, decoupled.

* :mod:`~servo_app.loop.wiring` -- the stages built from the config (each gets its own section);
* :mod:`~servo_app.loop.vision` -- ``VisionWorker``: frame -> pose -> checks -> target estimate;
* :mod:`~servo_app.loop.servo_update` -- the law + mapping at the control rate on FK-predicted poses;
* :mod:`~servo_app.loop.control_thread` -- ``ControlCore`` (holds, stops, resumes, 1 kHz tick) and
  ``ControlThread``;
* :mod:`~servo_app.loop.lockstep` -- deterministic single-thread driver on the sim clock;
* :mod:`~servo_app.loop.realtime` -- threads (and a perception process) against hardware;
* :mod:`~servo_app.loop.status` -- the vocabularies: vision status, holds, end reasons, events;
* :mod:`~servo_app.loop.runlog` -- per-iteration CSV, events, summary JSON, plots;
* :mod:`~servo_app.loop.preflight` -- hardware checks before any motion (the arm open, inactive);
* :mod:`~servo_app.loop.signals` -- Ctrl-C / SIGTERM -> jerk-limited stop (a second one waits);
* :mod:`~servo_app.loop.agv_watch` -- the AGV's status during a run: link loss / faults -> holds;
* :mod:`~servo_app.loop.recovery` -- restarts of a dead perception process, then the end of the run;
* :mod:`~servo_app.loop.session` -- one run: options, wiring, summary;
* :mod:`~servo_app.loop.scene` -- sim/mock ground truth, initial offset (IK), moving target;
* :mod:`~servo_app.loop.truth_estimator` -- ground-truth and fault-scripted estimators (tests, benches).

The target estimate (:mod:`servo_app.control.target_filter`) and the watchdog
parameters (:mod:`servo_app.control.supervision`) are control stages.
"""
