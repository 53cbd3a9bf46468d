"""Cost of one ``JointSmoother.update()`` (the 1 kHz step) in this Python process.

``bench_smoother()`` drives the smoother like the servo loop does: a new random
joint-velocity target every 33 samples (a 30 Hz vision rate), the measured q
fed back every sample (so the position guard runs), and an occasional stop and
resume. It reports percentiles of the wall time of ``update()`` alone, and checks
the emitted stream against the limits on every sample.
"""

from __future__ import annotations

import time

import numpy as np

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control.smoother import JointSmoother, check_stream


def bench_smoother(n: int = 20000, *, seed: int = 0, safety_factor: float = 0.5) -> dict:
    """Run ``n`` 1 ms updates; returns timings in µs and the limit check of the stream."""
    rng = np.random.default_rng(seed)
    sm = JointSmoother(PANDA_LIMITS, 1e-3, safety_factor, q0=PANDA_Q_READY)
    q = PANDA_Q_READY.copy()
    times = np.empty(n)
    samples = np.empty((n, sm.n))
    fallbacks = guarded = 0
    span = sm.limits.dq_max
    for k in range(n):
        if k % 33 == 0:
            # random direction, pulled back toward the ready pose so the run stays in the workspace
            sm.set_target(rng.uniform(-0.6, 0.6, sm.n) * span - 2.0 * (q - PANDA_Q_READY))
        if k % 5000 == 2500:
            sm.stop("bench")
        elif k % 5000 == 3000:
            sm.resume()
        t0 = time.perf_counter_ns()
        v = sm.update(q)
        times[k] = time.perf_counter_ns() - t0
        fallbacks += sm.unsynchronized
        guarded += bool(sm.guarded_joints)
        samples[k] = v
        q = q + v * sm.dt
    us = times / 1e3
    violations = check_stream(samples, sm.limits, sm.dt)
    return {
        "n": n,
        "update_us_p50": round(float(np.percentile(us, 50)), 2),
        "update_us_p99": round(float(np.percentile(us, 99)), 2),
        "update_us_max": round(float(us.max()), 2),
        "update_us_mean": round(float(us.mean()), 2),
        "goal_p99_us": 200.0,
        "unsynchronized_fallbacks": int(fallbacks),
        "guarded_samples": int(guarded),
        "limit_violations": len(violations),
        "safety_factor": safety_factor,
    }


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps(bench_smoother(), indent=2))
