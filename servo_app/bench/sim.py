"""``rgbd-servo bench sim``: speed of the MuJoCo world on this machine.

Reports (medians of ``--repeats`` runs/frames, milliseconds unless noted):

* ``render_ms``: one SR300 frame rendered on the GL thread, per resolution
  (640x480, 320x240): ``rgb``, ``depth`` and ``rgbd`` (one pass, both read
  back); ``noise_ms``: the depth + colour noise model on such a frame;
* ``physics``: ``SimWorld.step`` rate with no camera open (steps/s, includes
  the Python control hooks) and raw ``mj_step`` (steps/s);
* ``servo_rtf``: real-time factor of 1 s of servo-like stepping through the
  drivers, per resolution: 1000 ``MujocoRobot.command_velocity`` samples of
  a smooth velocity profile, ``MujocoCamera.latest()`` after each one (30
  noisy RGB-D frames), lockstep. RTF = simulated s / wall s (>= 1 is faster
  than real time). Measured after a warm-up second.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=30, help="frames per render timing (median)")
    parser.add_argument("--servo-seconds", type=float, default=1.0, help="simulated seconds per RTF run")
    parser.add_argument("--rtf-runs", type=int, default=3, help="RTF runs per resolution (median)")


def _median_ms(fn, n: int) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return round(1e3 * statistics.median(ts), 3)


def _render_timings(repeats: int) -> tuple[dict, dict]:
    from drivers.mujoco.cameras import apply_intrinsics
    from drivers.mujoco.depth_noise import NormalBank, apply_color_noise, apply_depth_noise
    from drivers.mujoco.world import SimWorld, WorldParams

    world = SimWorld(WorldParams())
    try:
        renderer = world._renderer()
        cam = world.ids.camera("sr300")
        native = world.params.sr300.intrinsics()
        render_ms, noise_ms = {}, {}
        rng = np.random.default_rng(0)
        bank = NormalBank(rng)
        sr = world.params.sr300
        for w, h in ((640, 480), (320, 240)):
            intr = native.scaled(w, h)
            renderer.call(lambda r, intr=intr: apply_intrinsics(r.model, cam, intr))
            key = f"{w}x{h}"
            out = {}
            for name, rgb, depth in (("rgb", True, False), ("depth", False, True), ("rgbd", True, True)):

                def job(r, rgb=rgb, depth=depth, w=w, h=h):
                    return r.render(world.data, cam, w, h, rgb=rgb, depth=depth)

                renderer.call(job)  # warm-up (buffer sizes, shaders)
                out[name] = _median_ms(lambda job=job: renderer.call(job), repeats)
            render_ms[key] = out
            color, z = renderer.call(
                lambda r, w=w, h=h: r.render(world.data, cam, w, h, rgb=True, depth=True)
            )
            noise_ms[key] = _median_ms(
                lambda color=color, z=z: (
                    apply_depth_noise(z, sr.depth_noise, rng, bank),
                    apply_color_noise(color, sr.color_noise, rng, bank),
                ),
                repeats,
            )
        return render_ms, noise_ms
    finally:
        world.close()


def _physics_rate(n: int = 3000) -> dict:
    from drivers.mujoco.world import SimWorld, WorldParams

    world = SimWorld(WorldParams())
    try:
        world.step(200)
        t0 = time.perf_counter()
        world.step(n)
        hooks = n / (time.perf_counter() - t0)
        mj = world.mj
        t0 = time.perf_counter()
        for _ in range(n):
            mj.mj_step(world.model, world.data)
        raw = n / (time.perf_counter() - t0)
    finally:
        world.close()
    return {"world_step_per_s": round(hooks), "mj_step_per_s": round(raw)}


def _servo_rtf(width: int, height: int, seconds: float) -> dict:
    from drivers.device import BackendContext
    from drivers.mujoco.camera import MujocoCamera
    from drivers.mujoco.robot import MujocoRobot
    from drivers.mujoco.world import shared_world

    ctx = BackendContext()
    cam = MujocoCamera(MujocoCamera.Params(camera="sr300", width=width, height=height), ctx)
    robot = MujocoRobot(None, ctx)
    amp = np.array([0.2, 0.15, 0.2, 0.2, 0.3, 0.3, 0.3])
    with cam, robot:
        robot.activate()
        world = shared_world(ctx)
        n = round(seconds / robot.control_period)

        def run(k0: int) -> tuple[float, int]:
            frames = 0
            t0 = time.perf_counter()
            for k in range(k0, k0 + n):
                s = np.sin(np.pi * k / n)  # smooth 0 -> 1 -> 0 bump per run
                robot.command_velocity(amp * s * s)
                if cam.latest() is not None:
                    frames += 1
            return time.perf_counter() - t0, frames

        run(0)  # warm-up second
        wall, frames = run(n)
        stats = world.stats()
    return {
        "sim_s": seconds,
        "wall_s": round(wall, 4),
        "rtf": round(seconds / wall, 3),
        "frames": frames,
        "dropped": stats["cameras"]["sr300"]["dropped"],
    }


def run(args: argparse.Namespace) -> dict:
    from drivers.mujoco import gl

    repeats = max(3, int(getattr(args, "repeats", 30)))
    seconds = float(getattr(args, "servo_seconds", 1.0))
    runs = max(1, int(getattr(args, "rtf_runs", 3)))
    backend = gl.select_backend()
    render_ms, noise_ms = _render_timings(repeats)
    physics = _physics_rate()
    rtf = {}
    for w, h in ((640, 480), (320, 240)):
        results = [_servo_rtf(w, h, seconds) for _ in range(runs)]
        best = sorted(results, key=lambda r: r["rtf"])[len(results) // 2]
        rtf[f"{w}x{h}"] = {**best, "rtf_all": [r["rtf"] for r in results]}
    return {
        "gl_backend": backend,
        "render_ms": render_ms,
        "noise_ms": noise_ms,
        "physics": physics,
        "servo_rtf": rtf,
        "goal": "servo_rtf['640x480'].rtf >= 1 (one core)",
    }
