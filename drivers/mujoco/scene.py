"""The simulated work cell: table, AGV with the block, distractors, lights, cameras.

Layout (base frame = ``panda_link0`` = world; z up; table top at z = 0):

* table top 1.6 x 1.2 m, front edge 1.25 m ahead of the base; a floor 0.75 m
  below for the stereo head's view; legs are visual only;
* AGV ("agv"): a 0.30 x 0.22 m chassis floating 1 cm above the table on
  joints ``agv_x``, ``agv_y`` (slides along the start heading's axes) and
  ``agv_yaw`` (hinge), each driven by a velocity servo; so qpos of the three
  joints IS the odometry pose (x, y, theta) relative to the start pose.
  Wheels are visual. It collides with the block and the arm only;
* block ("target"): a free body resting on the deck, held by friction;
* distractors (static, no collisions): pink/magenta objects of similar colour
  to the block on the table and on stands (the low-contrast case), objects
  of other colours and at other depths;
* eye-in-hand cameras "sr300" and "basler" on ``panda_link8`` at
  ``T_flange_camera`` (plus a housing, behind the lens, visual only); stereo
  cameras "stereo_left" / "stereo_right" on a fixed head;
* a printed calibration board on ``panda_link8`` when ``flange_board.image`` is
  given (``drivers.mujoco.flange_board``; eye-to-hand calibration);
* lights: directional key + fill (shadows only if asked) and a headlight.

Rendering is kept cheap: no skybox/textures, low specular, no reflectance,
collision meshes, shadows off by default.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from drivers.mujoco.cameras import CAMERA_NAMES, apply_intrinsics, mujoco_cam_pose, quat_wxyz_from_R
from drivers.mujoco.flange_board import add_flange_board
from drivers.mujoco.panda_mjcf import COLLIDE_ARM, COLLIDE_SCENE, add_arm_actuators, panda_spec
from drivers.mujoco.params import WorldParams
from drivers.mujoco.stereo_task import add_stereo_task
from drivers.panda_model import FLANGE_LINK
from drivers.types import Intrinsics

#: Names used by the world to look things up after compilation.
AGV_BODY = "agv"
AGV_JOINTS = ("agv_x", "agv_y", "agv_yaw")
TARGET_BODY = "target"
TARGET_GEOM = "target_box"
TABLE_GEOM = "table_top"
KEY_LIGHT, FILL_LIGHT = "key_light", "fill_light"

#: Nominal light intensities (diffuse), scaled by ``lighting.level``.
KEY_DIFFUSE = 0.55
FILL_DIFFUSE = 0.2
HEAD_DIFFUSE = 0.25
AMBIENT = 0.25

_NO_COLLIDE = {"contype": 0, "conaffinity": 0}


def _rgba(rgb: tuple[int, int, int] | tuple[float, float, float], a: float = 1.0) -> list[float]:
    vals = [float(c) for c in rgb]
    if max(vals) > 1.0:
        vals = [c / 255.0 for c in vals]
    return [*vals, a]


def _yaw_quat(theta: float) -> list[float]:
    return [math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)]


def _box(body, name: str, half: tuple[float, float, float], pos, rgba, *, collide: bool, **kw):
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = list(half)
    g.pos = list(pos)
    g.rgba = rgba
    if not collide:
        g.contype, g.conaffinity = 0, 0
    for k, v in kw.items():
        setattr(g, k, v)
    return g


def _cylinder(body, name: str, radius: float, half_len: float, pos, rgba, quat=None):
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    g.size = [radius, half_len, 0.0]
    g.pos = list(pos)
    if quat is not None:
        g.quat = list(quat)
    g.rgba = rgba
    g.contype, g.conaffinity = 0, 0
    return g


def _add_table(spec: mujoco.MjSpec) -> None:
    wb = spec.worldbody
    _box(
        wb,
        TABLE_GEOM,
        (0.8, 0.6, 0.02),
        (0.45, 0.0, -0.02),
        _rgba((0.60, 0.58, 0.54)),
        collide=True,
        contype=COLLIDE_SCENE,
        conaffinity=COLLIDE_SCENE,
    )
    for i, (x, y) in enumerate([(-0.3, -0.55), (-0.3, 0.55), (1.2, -0.55), (1.2, 0.55)]):
        _box(wb, f"table_leg{i}", (0.03, 0.03, 0.365), (x, y, -0.405), _rgba((0.3, 0.3, 0.3)), collide=False)
    floor = wb.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [4.0, 4.0, 0.1]
    floor.pos = [0.0, 0.0, -0.77]
    floor.rgba = _rgba((0.35, 0.36, 0.38))
    floor.contype, floor.conaffinity = 0, 0


def _add_agv_and_target(spec: mujoco.MjSpec, p: WorldParams) -> None:
    a = p.agv
    x0, y0, th0 = a.start
    agv = spec.worldbody.add_body()
    agv.name = AGV_BODY
    agv.pos = [x0, y0, 0.0]
    agv.quat = _yaw_quat(th0)
    for name, axis, jtype in (
        ("agv_x", [1, 0, 0], mujoco.mjtJoint.mjJNT_SLIDE),
        ("agv_y", [0, 1, 0], mujoco.mjtJoint.mjJNT_SLIDE),
        ("agv_yaw", [0, 0, 1], mujoco.mjtJoint.mjJNT_HINGE),
    ):
        j = agv.add_joint()
        j.name, j.type, j.axis = name, jtype, axis
    L, W = a.size
    clearance = 0.01
    half_h = (a.deck_height - clearance) / 2
    chassis = _box(
        agv,
        "agv_chassis",
        (L / 2, W / 2, half_h),
        (0.0, 0.0, clearance + half_h),
        _rgba((0.18, 0.22, 0.28)),
        collide=True,
        contype=COLLIDE_SCENE,
        conaffinity=COLLIDE_SCENE | COLLIDE_ARM,
    )
    chassis.mass = a.mass
    chassis.friction = [p.target.friction, 0.005, 0.0001]
    wheel_r = min(0.04, a.deck_height / 2)
    for i, side in enumerate((-1, 1)):
        _cylinder(
            agv,
            f"agv_wheel{i}",
            wheel_r,
            0.012,
            (0.0, side * (W / 2 + 0.013), wheel_r),
            _rgba((0.05, 0.05, 0.05)),
            quat=[math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0],
        )
    # bumper stripe so the AGV's heading is visible
    _box(
        agv,
        "agv_bumper",
        (0.01, W / 2, 0.01),
        (L / 2 + 0.01, 0.0, a.deck_height * 0.6),
        _rgba((0.9, 0.75, 0.1)),
        collide=False,
    )
    # velocity servos on the 3 planar joints (gain = bandwidth x mass / inertia)
    yaw_inertia = a.mass * (L**2 + W**2) / 12
    for name, gain in zip(AGV_JOINTS, (a.mass, a.mass, yaw_inertia), strict=True):
        act = spec.add_actuator()
        act.name = f"{name}_vel"
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_velocity(kv=float(a.servo_bandwidth * gain))

    t = p.target
    c, s = math.cos(th0), math.sin(th0)
    dx, dy = t.xy_on_agv
    block = spec.worldbody.add_body()
    block.name = TARGET_BODY
    block.pos = [x0 + c * dx - s * dy, y0 + s * dx + c * dy, a.deck_height + t.size[2] / 2 + 1e-4]
    block.quat = _yaw_quat(th0 + t.yaw_on_agv)
    block.add_freejoint()
    g = _box(
        block,
        TARGET_GEOM,
        (t.size[0] / 2, t.size[1] / 2, t.size[2] / 2),
        (0, 0, 0),
        _rgba(t.color_rgb),
        collide=True,
        contype=COLLIDE_SCENE,
        conaffinity=COLLIDE_SCENE | COLLIDE_ARM,
    )
    g.mass = t.mass
    g.friction = [t.friction, 0.005, 0.0001]
    g.condim = 4


def _add_distractors(spec: mujoco.MjSpec, p: WorldParams) -> None:
    d = p.distractors
    if not d.enabled:
        return
    wb = spec.worldbody
    pink_r, pink_g, pink_b = p.target.color_rgb
    pinker = (min(255, pink_r + 10), min(255, pink_g + 10), min(255, pink_b + 10))
    similar = [
        # (name, half size, centre, rgb): pink-ish items on the table (other depth than the block)
        ("pink_cube", (0.025, 0.025, 0.025), (0.30, -0.20, 0.025), pinker),
        ("magenta_box", (0.05, 0.03, 0.015), (0.20, 0.25, 0.015), (220, 80, 160)),
    ]
    others = [
        ("blue_box", (0.04, 0.04, 0.03), (0.70, -0.25, 0.03), (40, 70, 190)),
        ("green_box", (0.03, 0.06, 0.02), (0.25, 0.38, 0.02), (50, 150, 60)),
        ("yellow_box", (0.05, 0.025, 0.04), (0.90, 0.30, 0.04), (220, 190, 40)),
    ]
    items = list(others)
    if d.similar_color:
        items += similar
    for name, half, pos, rgb in items:
        _box(wb, name, half, pos, _rgba(rgb), collide=False)
    if d.other_depths:
        # a post carrying a plate 0.2 m above the table (nearer the camera), and a far box
        _cylinder(wb, "stand_post", 0.012, 0.1, (0.52, -0.22, 0.1), _rgba((0.5, 0.5, 0.52)))
        plate_rgb = (240, 120, 175) if d.similar_color else (200, 200, 205)
        _box(wb, "stand_plate", (0.04, 0.03, 0.006), (0.52, -0.22, 0.2), _rgba(plate_rgb), collide=False)
        _box(
            wb,
            "far_salmon_box",
            (0.06, 0.05, 0.05),
            (1.10, -0.35, 0.05),
            _rgba((230, 130, 120)),
            collide=False,
        )


def _add_lights(spec: mujoco.MjSpec, p: WorldParams, rng: np.random.Generator) -> None:
    lp = p.lighting
    level = lp.level * (1.0 + lp.variation * float(rng.standard_normal())) if lp.variation > 0 else lp.level
    level = max(level, 0.0)
    key_dir = np.array([-0.35, 0.25, -1.0])
    if lp.variation > 0:
        key_dir[:2] += lp.variation * rng.standard_normal(2)
    for name, direction, diffuse, pos in (
        (KEY_LIGHT, key_dir, KEY_DIFFUSE, (1.0, -0.6, 2.0)),
        (FILL_LIGHT, np.array([0.4, -0.3, -1.0]), FILL_DIFFUSE, (-0.3, 0.6, 2.0)),
    ):
        light = spec.worldbody.add_light()
        light.name = name
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        light.dir = list(direction / np.linalg.norm(direction))
        light.pos = list(pos)
        light.diffuse = [diffuse * level] * 3
        light.specular = [0.05, 0.05, 0.05]
        light.castshadow = bool(lp.shadows) and name == KEY_LIGHT
    hl = spec.visual.headlight
    hl.ambient = [AMBIENT * level] * 3
    hl.diffuse = [HEAD_DIFFUSE * level] * 3
    hl.specular = [0.02, 0.02, 0.02]


def _add_cameras(spec: mujoco.MjSpec, p: WorldParams) -> None:
    T_fc = p.T_flange_camera_array()
    flange = spec.body(FLANGE_LINK)
    for name in ("sr300", "basler"):
        cam = flange.add_camera()
        cam.name = name
        cam.pos, cam.quat = mujoco_cam_pose(T_fc)
    # housing behind the lens plane (optical z < 0), so the camera never sees it
    R = T_fc[:3, :3]
    housing = (
        ((0.055, 0.0125, 0.0125), (0.0, 0.0, -0.014))
        if p.eye_in_hand == "sr300"
        else ((0.015, 0.015, 0.03), (0.0, 0.0, -0.032))
    )
    half, centre = housing
    g = _box(
        flange,
        "camera_housing",
        half,
        T_fc[:3, 3] + R @ np.array(centre),
        _rgba((0.1, 0.1, 0.1)),
        collide=False,
    )
    g.quat = list(quat_wxyz_from_R(R))
    # mount bracket between the hand and the housing (visual only)
    mid = T_fc[:3, 3] * np.array([0.5, 0.5, 1.0]) + np.array([0.0, 0.0, -0.03])
    _box(flange, "camera_bracket", (0.012, 0.012, 0.012), mid, _rgba((0.15, 0.15, 0.15)), collide=False)

    st = p.stereo
    for side in ("left", "right"):
        cam = spec.worldbody.add_camera()
        cam.name = f"stereo_{side}"
        cam.pos, cam.quat = mujoco_cam_pose(st.T_base_camera(side))
    T_h = st.T_base_head()
    bar = _box(
        spec.worldbody,
        "stereo_head",
        (st.baseline / 2 + 0.02, 0.015, 0.015),
        T_h[:3, 3] + T_h[:3, :3] @ np.array([0.0, 0.0, -0.02]),
        _rgba((0.12, 0.12, 0.12)),
        collide=False,
    )
    bar.quat = list(quat_wxyz_from_R(T_h[:3, :3]))


def build_spec(p: WorldParams, rng: np.random.Generator) -> mujoco.MjSpec:
    """The whole world as an ``MjSpec`` (not compiled)."""
    spec = panda_spec(
        finger_opening=p.arm.finger_opening, armature=p.arm.armature, arm_collisions=p.arm.collisions
    )
    spec.modelname = "rgbd_servo_world"
    opt = spec.option
    opt.timestep = p.timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.gravity = [0.0, 0.0, -9.81]
    spec.stat.extent = 2.0
    spec.stat.center = [0.4, 0.0, 0.2]
    vis = spec.visual
    vis.map.znear = 0.01  # x extent = 2 cm near plane
    vis.map.zfar = 5.0  # x extent = 10 m far plane
    vis.quality.offsamples = 0
    vis.quality.shadowsize = 2048
    vis.global_.offwidth = 1920
    vis.global_.offheight = 1440
    add_arm_actuators(spec, p.arm.kp, p.arm.kv)
    _add_table(spec)
    _add_agv_and_target(spec, p)
    _add_distractors(spec, p)
    _add_lights(spec, p, rng)
    _add_cameras(spec, p)
    add_stereo_task(spec, p.stereo_task, _rgba)
    matte = spec.add_material()
    matte.name = "matte"
    matte.specular = 0.15
    matte.shininess = 0.2
    matte.reflectance = 0.0
    for g in spec.geoms:
        g.material = "matte"
    add_flange_board(spec, p.flange_board)  # after: it has its own material
    return spec


def compile_world(p: WorldParams, rng: np.random.Generator) -> mujoco.MjModel:
    """Compile the world and set the cameras' exact intrinsics."""
    model = build_spec(p, rng).compile()
    for name in CAMERA_NAMES:
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        apply_intrinsics(model, cam_id, camera_intrinsics(p, name))
    return model


def camera_intrinsics(p: WorldParams, name: str) -> Intrinsics:
    """Native-resolution ``Intrinsics`` of camera ``name`` from the world parameters."""
    if name == "sr300":
        return p.sr300.intrinsics()
    if name == "basler":
        return p.basler.intrinsics()
    if name in ("stereo_left", "stereo_right"):
        return p.stereo.intrinsics()
    raise ValueError(f"unknown camera '{name}'; known: {', '.join(CAMERA_NAMES)}")
