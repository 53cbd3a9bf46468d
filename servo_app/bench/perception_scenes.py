"""Benchmark frames rendered by the MuJoCo world, with ground truth.

``SceneGenerator`` drives a ``SimWorld`` (``drivers.mujoco``):

* ``place_block``: the AGV is moved around the table (every other scene parked
  ~20 cm from a similar-colour distractor when the world has them), the block
  put on its deck at a random yaw (70 % on its large face, else on a side
  face) and the light level drawn in 0.7-1.3 x nominal;
* ``aim``: the eye-in-hand camera is pointed at the block from a random
  viewpoint (distance range, up to ``max_tilt_deg`` off vertical, random roll,
  block anywhere in the central part of the image) by damped least-squares
  inverse kinematics of the Panda (pinocchio), as a real servo would place it;
* ``capture``: RGB (+ metric depth for the SR300) by ``SimWorld.render_now``,
  then the world's own sensor noise models (``drivers.mujoco.depth_noise``:
  axial noise ~ z^2, 1/8 mm quantisation, invalid depth edges, dropout;
  colour read noise and exposure wander), and the truth: ``T_camera_object``
  from ``world.truth`` and the target mask from a segmentation render.

Frames whose target is not entirely inside the image, or less than 85 % visible
(hidden by the arm or a distractor), are re-drawn.

Entry points: ``rgbd_sequences`` (SR300, sequences for the tracking mode: each
following frame moves the camera by ``step_mm`` and ``step_deg``, a servo step
at 30 Hz), ``planar_frames`` (Basler) and ``stereo_samples`` (the fixed
stereo head, re-placed ~0.4 m from the AGV, under three light levels).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from drivers.transforms import R_from_thetau, compose, invert, look_at, make_T
from drivers.types import PANDA_Q_READY, BoxTarget, Frame
from servo_app.perception.block_model import BlockModel
from servo_app.perception.register import silhouette_mask

#: Names of the similar-colour distractor geoms of ``drivers.mujoco.scene``.
SIMILAR_GEOMS = ("pink_cube", "magenta_box", "stand_plate", "far_salmon_box")


@dataclass(frozen=True)
class TruthFrame:
    """One rendered frame and its truth (camera optical frame, metres)."""

    frame: Frame
    T_camera_object: np.ndarray
    mask: np.ndarray
    sequence: int
    step: int
    distractor_px: int  # pixels of similar-colour distractors in view


class ArmIK:
    """Damped least-squares IK of the Panda flange (pinocchio), joint limits clamped."""

    def __init__(self) -> None:
        from servo_app.control.kinematics import PandaKinematics

        self.kin = PandaKinematics()

    def solve(self, T_goal: np.ndarray, q0: np.ndarray, iters: int = 200) -> tuple[np.ndarray, float, float]:
        """(q, translation error m, rotation error rad) reaching ``T_base_flange = T_goal``."""
        sol = self.kin.ik(T_goal, q0, margin=1e-3, damping=1e-2, tol=1e-6, max_iter=iters)
        return sol.q, sol.translation_error, sol.rotation_error


class SceneGenerator:
    """Places the block, aims a camera at it and captures frames with truth (see module doc)."""

    def __init__(self, seed: int = 0, world_params=None, min_visible: float = 0.85) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        from drivers.mujoco.depth_noise import ColorNoiseParams, DepthNoiseParams
        from drivers.mujoco.world import SimWorld, WorldParams

        self.rng = np.random.default_rng(seed)
        self.world = SimWorld(world_params or WorldParams(seed=seed))
        self.min_visible = min_visible
        self.model = BlockModel(BoxTarget(self.world.params.target.size, self.world.params.target.color_rgb))
        self.ik = ArmIK()
        self.q = PANDA_Q_READY.copy()
        self.depth_noise = DepthNoiseParams()
        self.color_noise = ColorNoiseParams()
        mj, m = self.world.mj, self.world.model
        ids = [mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, n) for n in SIMILAR_GEOMS]
        self.similar = [g for g in ids if g >= 0]
        self._near_xy = [tuple(m.geom_pos[g][:2]) for g in self.similar if m.geom_pos[g][0] < 0.9]
        self._near: tuple[float, float] | None = None

    def close(self) -> None:
        self.world.close()

    @property
    def has_distractors(self) -> bool:
        """False when the compiled world lacks the similar-colour distractor geoms."""
        return bool(self.similar)

    # -- scene -----------------------------------------------------------------
    def place_block(self, near_distractor: bool, light: tuple[float, float] = (0.7, 1.3)) -> None:
        w, rng = self.world, self.rng
        x0, y0, _ = w.params.agv.start
        self._near = None
        if near_distractor and self._near_xy:
            dx, dy = self._near = self._near_xy[int(rng.integers(len(self._near_xy)))]
            ang, r = rng.uniform(-np.pi, np.pi), rng.uniform(0.16, 0.24)
            ax = float(np.clip(dx + r * np.cos(ang), 0.25, 0.75))
            ay = float(np.clip(dy + r * np.sin(ang), -0.4, 0.4))
            w.set_agv_pose(ax - x0, ay - y0, rng.uniform(-np.pi, np.pi))
        else:
            w.set_agv_pose(rng.uniform(-0.15, 0.15), rng.uniform(-0.25, 0.1), rng.uniform(-np.pi, np.pi))
        w.set_target_pose(self._block_on_deck())
        w.set_light_level(rng.uniform(*light))

    def _block_on_deck(self) -> np.ndarray:
        """Random ``T_base_object`` resting on the AGV deck (mostly on its large face)."""
        p, rng = self.world.params, self.rng
        size = np.asarray(p.target.size, dtype=float)
        r = rng.random()
        if r < 0.7:
            R_rest, h = np.eye(3), size[2]
        elif r < 0.85:
            R_rest, h = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), size[1]
        else:
            R_rest, h = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), size[0]
        yaw = rng.uniform(-np.pi, np.pi)
        T_agv = self.world.truth.T_base_agv()
        xy = rng.uniform(-0.04, 0.04, size=2)
        centre = T_agv[:3, :3] @ np.array([xy[0], xy[1], 0.0]) + T_agv[:3, 3]
        centre[2] = p.agv.deck_height + h / 2 + 1e-4
        return make_T(R_from_thetau([0.0, 0.0, yaw]) @ R_rest, centre)

    # -- camera ----------------------------------------------------------------
    def camera_pose(self, distance: tuple[float, float], max_tilt_deg: float) -> np.ndarray:
        """A random ``T_base_camera`` looking at the block (see module doc)."""
        rng = self.rng
        c = self.world.truth.T_base_object()[:3, 3]
        d = rng.uniform(*distance)
        tilt = np.radians(rng.uniform(0.0, max_tilt_deg))
        az = rng.uniform(-np.pi, np.pi)
        eye = c + d * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        aim = c + np.append(rng.uniform(-1.0, 1.0, 2) * d * 0.25, 0.0)
        if self._near is not None:  # look between the block and the distractor
            aim[:2] = c[:2] + rng.uniform(0.3, 0.6) * (np.asarray(self._near) - c[:2])
        return look_at(eye, aim, rng.uniform(-np.pi, np.pi))

    def move_camera(self, T_base_camera: np.ndarray) -> bool:
        """Drive the arm (IK) so the eye-in-hand cameras sit at ``T_base_camera``; False if unreachable."""
        T_fc = self.world.params.T_flange_camera_array()
        q, et, er = self.ik.solve(compose(T_base_camera, invert(T_fc)), self.q)
        if et > 1e-3 or er > np.radians(0.2):
            return False
        self.q = q
        self.world.set_arm_q(q)
        return True

    def capture(self, camera: str, sequence: int = 0, step: int = 0, index: int = 0) -> TruthFrame | None:
        """Render ``camera`` now with noise; None if the block is not fully inside the image."""
        from drivers.mujoco.depth_noise import apply_color_noise, apply_depth_noise

        w = self.world
        seg = w.render_segmentation(camera)
        mask = seg == w.ids.target_geom
        b = 3
        if mask.sum() < 50 or mask[:b].any() or mask[-b:].any() or mask[:, :b].any() or mask[:, -b:].any():
            return None
        K = w.truth.intrinsics(camera)
        T_co = w.truth.T_camera_object(camera)
        if mask.sum() < self.min_visible * silhouette_mask(self.model, T_co, K, mask.shape).sum():
            return None  # mostly hidden (by the arm, a distractor): not what is benchmarked
        rgb, depth = w.render_now(camera)
        color = apply_color_noise(np.ascontiguousarray(rgb), self.color_noise, self.rng)
        z = apply_depth_noise(depth, self.depth_noise, self.rng) if depth is not None else None
        frame = Frame(color=color, depth=z, intrinsics=K, index=index, t_host=float(index))
        n_similar = int(np.isin(seg, self.similar).sum()) if self.similar else 0
        return TruthFrame(frame, T_co, mask, sequence, step, n_similar)


def _step(T: np.ndarray, rng: np.random.Generator, step_mm: float, step_deg: float) -> np.ndarray:
    d = rng.normal(size=3)
    d *= step_mm * 1e-3 / np.linalg.norm(d)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return compose(T, make_T(R_from_thetau(np.radians(step_deg) * axis), d))


def rgbd_sequences(
    n_sequences: int = 34,
    length: int = 3,
    seed: int = 0,
    distance: tuple[float, float] = (0.25, 0.6),
    max_tilt_deg: float = 35.0,
    step_mm: float = 4.0,
    step_deg: float = 1.0,
) -> tuple[list[TruthFrame], dict]:
    """SR300 sequences (see module doc) and a summary (distractors present, attempts)."""
    gen = SceneGenerator(seed)
    out: list[TruthFrame] = []
    attempts = 0
    try:
        seq = 0
        while seq < n_sequences and attempts < 50 * n_sequences:
            attempts += 1
            gen.place_block(near_distractor=seq % 2 == 0)
            T_bc = gen.camera_pose(distance, max_tilt_deg)
            frames: list[TruthFrame] = []
            for k in range(length):
                if k > 0:
                    T_bc = _step(T_bc, gen.rng, step_mm, step_deg)
                if not gen.move_camera(T_bc):
                    break
                tf = gen.capture("sr300", seq, k, len(out) + k)
                if tf is None or not distance[0] - 0.03 <= tf.T_camera_object[2, 3] <= distance[1] + 0.06:
                    break
                frames.append(tf)
            if len(frames) == length:
                out.extend(frames)
                seq += 1
            else:
                gen.q = PANDA_Q_READY.copy()
        info = {"world_has_similar_distractors": gen.has_distractors, "attempts": attempts}
        return out, info
    finally:
        gen.close()


def planar_frames(
    n: int = 30, seed: int = 0, distance: tuple[float, float] = (0.36, 0.44), max_tilt_deg: float = 30.0
) -> list[tuple[Frame, np.ndarray]]:
    """(Basler frame, T_camera_object) pairs at ~0.4 m (no depth)."""
    gen = SceneGenerator(seed + 1000)
    out: list[tuple[Frame, np.ndarray]] = []
    try:
        attempts = 0
        while len(out) < n and attempts < 50 * n:
            attempts += 1
            gen.place_block(near_distractor=len(out) % 2 == 0)
            if not gen.move_camera(gen.camera_pose(distance, max_tilt_deg)):
                gen.q = PANDA_Q_READY.copy()
                continue
            tf = gen.capture("basler", index=len(out))
            if tf is not None and distance[0] - 0.03 <= tf.T_camera_object[2, 3] <= distance[1] + 0.04:
                out.append((tf.frame, tf.T_camera_object))
        return out
    finally:
        gen.close()


#: Light levels of the stereo samples (the HS classifier is trained on the first two).
STEREO_LIGHTS = {"nominal": 1.0, "dim": 0.55, "bright": 1.3}


def stereo_samples(n: int = 30, seed: int = 0, distance: float = 0.4):
    """``StereoSample`` list (``servo_app.bench.perception_planar``) from the sim stereo head.

    The head is placed ``distance`` from the AGV's start position, looking at the
    deck; the AGV and block move around it between samples (random yaw,
    +-5 cm), under the ``STEREO_LIGHTS`` levels in turn. Masks are truth
    segmentation renders; ``depth_left`` is None (the truth centroid is ray-cast).
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    from drivers.mujoco.cameras import StereoModel
    from drivers.mujoco.depth_noise import apply_color_noise
    from drivers.mujoco.world import WorldParams
    from servo_app.bench.perception_planar import StereoSample

    base = WorldParams(seed=seed)
    x0, y0, _ = base.agv.start
    look = np.array([x0, y0, base.agv.deck_height + base.target.size[2] / 2])
    direction = np.array([0.0, -0.6, 0.8])
    eye = look + distance * direction / np.linalg.norm(direction)
    params = base.model_copy(
        update={
            "stereo": StereoModel(position=tuple(eye), look_at=tuple(look)),
            "distractors": base.distractors,
        }
    )
    gen = SceneGenerator(seed + 2000, params)
    w = gen.world
    T_bl = w.params.stereo.T_base_camera("left")
    T_br = w.params.stereo.T_base_camera("right")
    T_right_left = compose(invert(T_br), T_bl)
    names = list(STEREO_LIGHTS)
    out = []
    try:
        w.set_arm_q(np.array([0.0, -1.2, 0.0, -2.8, 0.0, 1.6, 0.785]))  # folded back, out of view
        attempts = 0
        while len(out) < n and attempts < 20 * n:
            attempts += 1
            cond = names[len(out) % len(names)]
            w.set_agv_pose(
                gen.rng.uniform(-0.05, 0.05), gen.rng.uniform(-0.05, 0.05), gen.rng.uniform(-np.pi, np.pi)
            )
            w.set_target_pose(gen._block_on_deck())
            w.set_light_level(STEREO_LIGHTS[cond])
            segs = [w.render_segmentation(c) == w.ids.target_geom for c in ("stereo_left", "stereo_right")]
            if min(int(s.sum()) for s in segs) < 50:
                continue
            imgs = []
            for cam in ("stereo_left", "stereo_right"):
                rgb, _ = w.render_now(cam)
                color = apply_color_noise(np.ascontiguousarray(rgb), gen.color_noise, gen.rng)
                imgs.append(Frame(color, None, w.truth.intrinsics(cam), len(out), float(len(out))))
            T_left_object = compose(invert(T_bl), w.truth.T_base_object())
            out.append(
                StereoSample(
                    left=imgs[0],
                    right=imgs[1],
                    T_left_object=T_left_object,
                    T_right_left=T_right_left,
                    condition=cond,
                    masks_left={"target": segs[0]},
                    depth_left=None,
                    masks_right={"target": segs[1]},
                )
            )
        return out
    finally:
        gen.close()
