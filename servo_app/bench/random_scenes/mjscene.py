"""The MuJoCo side of a scene: the ``MjSpec`` built from its plan; colour, depth and segmentation renders.

World frame = table frame (z up, m); the free camera is a world-body camera whose pose
(OpenCV optical frame ``T_world_camera``) and exact pinhole intrinsics are set per
frame. Renders are HxW (image rows down): RGB uint8, metric z-depth float32 m, geom
id int32 (-1 = background). ``mujoco`` is imported on first use, after the generator
has set ``MUJOCO_GL``; the functions need the generator's GL context current.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from servo_app.bench.random_scenes.clutter import _Geom
from servo_app.bench.random_scenes.geometry import _rot_z
from servo_app.bench.random_scenes.params import RandomSceneParams
from servo_app.bench.random_scenes.planner import _Plan
from servo_app.bench.random_scenes.textures import TEXTURE_M

#: Geom groups: what the segmentation renders show or hide.
GROUP_TABLE, GROUP_BLOCK, GROUP_CLUTTER, GROUP_HIDDEN = 0, 1, 2, 5


@dataclass
class _Built:
    """A compiled scene on the generator's GL context."""

    plan: _Plan
    model: Any
    data: Any
    mjr: Any
    scene: Any
    option: Any
    camera: Any
    block_gid: int
    clutter_gids: list[int]
    hidden: list[bool]
    visibility_checked: list[float]


def _compile(p: RandomSceneParams, plan: _Plan) -> _Built:
    """``plan`` as a compiled MuJoCo model, uploaded to the current GL context, with its render state."""
    import mujoco as mj

    from drivers.mujoco.cameras import apply_intrinsics, quat_wxyz_from_R

    spec = mj.MjSpec()
    spec.modelname = f"random_scene_{plan.seed}"
    spec.stat.extent = 1.0
    spec.stat.center = [0.0, 0.0, 0.0]
    vis = spec.visual
    vis.map.znear = 0.01  # x extent: near plane 1 cm
    vis.map.zfar = 10.0  # far plane 10 m (background: out of any sensor range)
    vis.quality.offsamples = 0
    vis.quality.shadowsize = 1024
    vis.map.shadowclip = 0.6  # directional shadows cover +-0.6 m around the block: ~1.2 mm per texel
    vis.global_.offwidth = p.width
    vis.global_.offheight = p.height
    vis.headlight.ambient = [plan.ambient] * 3
    vis.headlight.diffuse = [0.0, 0.0, 0.0]
    vis.headlight.specular = [0.0, 0.0, 0.0]

    size_px = plan.texture.shape[0]
    tex = spec.add_texture(
        name="table_tex",
        type=mj.mjtTexture.mjTEXTURE_2D,
        width=size_px,
        height=size_px,
        nchannel=3,
        colorspace=mj.mjtColorSpace.mjCOLORSPACE_LINEAR,
    )
    tex.data = np.ascontiguousarray(plan.texture).tobytes()
    mat = spec.add_material(name="table_mat")
    mat.textures[mj.mjtTextureRole.mjTEXROLE_RGB] = "table_tex"
    mat.texuniform = True
    mat.texrepeat = [2.0 / TEXTURE_M, 2.0 / TEXTURE_M]  # a plane maps one texture over 2 / texrepeat m
    mat.specular = plan.table_specular
    mat.shininess = 0.3
    mat.reflectance = 0.0
    wb = spec.worldbody
    table = wb.add_geom()
    table.name = "table"
    table.type = mj.mjtGeom.mjGEOM_PLANE
    table.size = [plan.table_half, plan.table_half, 0.05]
    table.pos = plan.table_centre.tolist()
    table.quat = quat_wxyz_from_R(_rot_z(plan.table_yaw)).tolist()
    table.material = "table_mat"
    table.group = GROUP_TABLE
    if plan.table_edge:
        mean = plan.texture.reshape(-1, 3).mean(axis=0) / 255.0
        side = wb.add_geom()
        side.name = "table_side"
        side.type = mj.mjtGeom.mjGEOM_BOX
        side.size = [plan.table_half, plan.table_half, 0.015]
        side.pos = (plan.table_centre - np.array([0.0, 0.0, 0.0151])).tolist()
        side.quat = table.quat
        side.rgba = [*(0.7 * mean).tolist(), 1.0]
        side.group = GROUP_TABLE
        floor = wb.add_geom()
        floor.name = "floor"
        floor.type = mj.mjtGeom.mjGEOM_PLANE
        floor.size = [4.0, 4.0, 0.1]
        floor.pos = [0.0, 0.0, -0.75]
        floor.rgba = [0.3, 0.3, 0.32, 1.0]
        floor.group = GROUP_TABLE

    def add(g: _Geom, group: int) -> None:
        m = spec.add_material(name=f"{g.name}_mat")
        m.rgba = [*(np.asarray(g.rgb) / 255.0).tolist(), 1.0]
        m.specular = g.specular
        m.shininess = g.shininess
        m.reflectance = 0.0
        geom = wb.add_geom()
        geom.name = g.name
        geom.type = {
            "box": mj.mjtGeom.mjGEOM_BOX,
            "cylinder": mj.mjtGeom.mjGEOM_CYLINDER,
            "sphere": mj.mjtGeom.mjGEOM_SPHERE,
        }[g.kind]
        geom.size = list(g.size)
        geom.pos = np.asarray(g.pos, float).tolist()
        geom.quat = quat_wxyz_from_R(g.R).tolist()
        geom.material = m.name
        geom.group = group
        geom.contype, geom.conaffinity = 0, 0

    if plan.has_block:
        add(plan.block, GROUP_BLOCK)
    for g in plan.clutter:
        add(g, GROUP_CLUTTER)
    for i, lt in enumerate(plan.lights):
        light = wb.add_light()
        light.name = f"light{i}"
        light.type = (
            mj.mjtLightType.mjLIGHT_SPOT if lt.kind == "spot" else mj.mjtLightType.mjLIGHT_DIRECTIONAL
        )
        light.pos = lt.pos.tolist()
        light.dir = lt.direction.tolist()
        light.diffuse = lt.diffuse.tolist()
        light.ambient = [0.0, 0.0, 0.0]
        light.specular = [lt.specular] * 3
        light.castshadow = lt.castshadow
        if lt.kind == "spot":
            light.cutoff = lt.cutoff_deg
            light.exponent = lt.exponent
            light.attenuation = [1.0, 0.0, 0.0]
    cam = wb.add_camera()
    cam.name = "camera"
    model = spec.compile()
    apply_intrinsics(model, 0, plan.K)
    data = mj.MjData(model)
    mj.mj_kinematics(model, data)
    mjr = mj.MjrContext(model, mj.mjtFontScale.mjFONTSCALE_100.value)
    mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN.value, mjr)
    mjr.readDepthMap = mj.mjtDepthMap.mjDEPTH_ZEROFAR
    scene = mj.MjvScene(model, maxgeom=max(64, 2 * model.ngeom))
    flags = scene.flags
    flags[mj.mjtRndFlag.mjRND_SHADOW] = any(lt.castshadow for lt in plan.lights)
    flags[mj.mjtRndFlag.mjRND_REFLECTION] = False
    flags[mj.mjtRndFlag.mjRND_SKYBOX] = False
    flags[mj.mjtRndFlag.mjRND_FOG] = False
    flags[mj.mjtRndFlag.mjRND_HAZE] = False
    option = mj.MjvOption()
    option.geomgroup[:] = 0
    for grp in (GROUP_TABLE, GROUP_BLOCK, GROUP_CLUTTER):
        option.geomgroup[grp] = 1
    camera = mj.MjvCamera()
    camera.type = mj.mjtCamera.mjCAMERA_FIXED
    camera.fixedcamid = 0
    gid = lambda name: mj.mj_name2id(model, mj.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
    return _Built(
        plan=plan,
        model=model,
        data=data,
        mjr=mjr,
        scene=scene,
        option=option,
        camera=camera,
        block_gid=gid(plan.block.name) if plan.has_block else -2,
        clutter_gids=[gid(g.name) for g in plan.clutter],
        hidden=[False] * len(plan.clutter),
        visibility_checked=[],
    )


def _set_camera(b: _Built, T_world_camera: np.ndarray) -> None:
    """Put the scene's camera at ``T_world_camera`` (optical frame, m) and update the kinematics."""
    import mujoco as mj

    from drivers.mujoco.cameras import mujoco_cam_pose

    pos, quat = mujoco_cam_pose(T_world_camera)
    b.model.cam_pos[0] = pos
    b.model.cam_quat[0] = quat
    mj.mj_kinematics(b.model, b.data)
    mj.mj_camlight(b.model, b.data)


def _render_rgbd(p: RandomSceneParams, b: _Built) -> tuple[np.ndarray, np.ndarray]:
    """(HxWx3 uint8 RGB, HxW float32 metric z-depth m) of the current camera pose."""
    import mujoco as mj

    mj.mjv_updateScene(b.model, b.data, b.option, None, b.camera, mj.mjtCatBit.mjCAT_ALL.value, b.scene)
    rect = mj.MjrRect(0, 0, p.width, p.height)
    mj.mjr_render(rect, b.scene, b.mjr)
    rgb = np.empty((p.height, p.width, 3), dtype=np.uint8)
    raw = np.empty((p.height, p.width), dtype=np.float32)
    mj.mjr_readPixels(rgb, raw, rect, b.mjr)
    extent = float(b.model.stat.extent)
    n = np.float32(b.model.vis.map.znear * extent)
    f = np.float32(b.model.vis.map.zfar * extent)
    raw = raw[::-1]
    z = raw * (f - n)
    z += n
    np.divide(n * f, z, out=z)  # reversed-Z depth buffer -> metric z (see drivers.mujoco.renderer)
    return np.ascontiguousarray(rgb[::-1]), z


def _render_seg(p: RandomSceneParams, b: _Built, hide_clutter: bool = False) -> np.ndarray:
    """HxW int32 geom id per pixel (-1 = background) of the current camera pose."""
    import mujoco as mj

    if hide_clutter:
        b.option.geomgroup[GROUP_CLUTTER] = 0
    try:
        mj.mjv_updateScene(b.model, b.data, b.option, None, b.camera, mj.mjtCatBit.mjCAT_ALL.value, b.scene)
    finally:
        b.option.geomgroup[GROUP_CLUTTER] = 1
    flags = b.scene.flags
    saved = flags.copy()
    flags[mj.mjtRndFlag.mjRND_SEGMENT] = True
    flags[mj.mjtRndFlag.mjRND_IDCOLOR] = True
    flags[mj.mjtRndFlag.mjRND_SHADOW] = False
    try:
        rect = mj.MjrRect(0, 0, p.width, p.height)
        mj.mjr_render(rect, b.scene, b.mjr)
        img = np.empty((p.height, p.width, 3), dtype=np.uint8)
        mj.mjr_readPixels(img, None, rect, b.mjr)
    finally:
        np.copyto(flags, saved)
    img = img[::-1]
    lut = np.full(max(256, b.scene.ngeom + 1), -1, dtype=np.int32)
    for g in b.scene.geoms[: b.scene.ngeom]:
        if g.segid >= 0 and g.objtype == mj.mjtObj.mjOBJ_GEOM:
            lut[g.segid + 1] = g.objid
    if b.scene.ngeom < 255:  # colour = segid + 1 fits the red byte
        return lut[img[..., 0]]
    seg = img.astype(np.int32)
    segid = seg[..., 0] + (seg[..., 1] << 8) + (seg[..., 2] << 16)
    return lut[np.clip(segid, 0, len(lut) - 1)]
