"""Franka Panda as a MuJoCo ``MjSpec``, built from example-robot-data's URDF.

Recipe (MuJoCo does not load the Panda URDF as it is): rewrite ``package://`` mesh
paths to absolute ones, add ``<mujoco><compiler discardvisual="true"/></mujoco>``
(MuJoCo has no DAE decoder, so the collision STLs are also what is rendered),
load with ``MjSpec``. On top of that:

* ``fusestatic`` is off so ``panda_link8`` (the flange) and ``panda_hand``
  stay bodies with their URDF names (the flange is where the camera mounts);
* the two finger joints and their mimic equality are removed: the fingers
  are welded open at ``finger_opening`` each (the servo never grasps);
* every arm body gets gravity compensation (``gravcomp = 1``), like the
  Panda's own controller;
* joint limits are the URDF's (they equal ``drivers.types.PANDA_LIMITS``);
  joints get ``armature`` (reflected rotor inertia) and light damping;
* the arm does not collide with itself or the table (contype bit 2 only
  hits objects whose conaffinity has bit 2: the block and the AGV).

Actuators are added by ``add_arm_actuators``: per joint a position servo
(``kp``) on an integrated reference, a velocity servo (``kv``) and a
feedforward torque motor, their sum plus gravity compensation clamped to the
joint's torque limit; see ``drivers.mujoco.world`` for how the commanded
velocity drives them.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import mujoco
import numpy as np

from drivers.panda_model import ARM_JOINTS, BASE_LINK, FINGER_JOINTS, FLANGE_LINK, panda_urdf_path, share_dir

#: contype/conaffinity bits: 1 = static scene and loose objects, 2 = arm.
COLLIDE_SCENE = 1
COLLIDE_ARM = 2

#: Colours (RGBA) of the rendered collision meshes.
LINK_RGBA = (0.93, 0.93, 0.92, 1.0)
HAND_RGBA = (0.25, 0.25, 0.27, 1.0)

_HAND_BODIES = ("panda_hand", "panda_leftfinger", "panda_rightfinger")

#: Joint torque limits (N m), J1..J7, from the URDF (<limit effort=...>).
PANDA_EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


def panda_urdf_text() -> str:
    """The Panda URDF with absolute mesh paths and the MuJoCo compiler options."""
    text = panda_urdf_path().read_text()
    text = text.replace("package://", str(share_dir()) + "/")
    options = '<mujoco><compiler discardvisual="true" fusestatic="false" strippath="false"/></mujoco>'
    text, n = re.subn(r"(<robot[^>]*>)", r"\1" + options, text, count=1)
    if n != 1:
        raise ValueError(f"{panda_urdf_path()}: no <robot> element found")
    return text


def panda_spec(
    *,
    finger_opening: float = 0.04,
    armature: Sequence[float] = (0.1,) * 7,
    damping: Sequence[float] = (0.0,) * 7,
    arm_collisions: bool = True,
) -> mujoco.MjSpec:
    """The Panda (links 0-8, hand, fixed fingers) as an ``MjSpec`` rooted in the world.

    Args:
        finger_opening: each finger's offset from closed (m), 0..0.04.
        armature: reflected rotor inertia per joint (kg m^2).
        damping: passive viscous damping per joint (N m s/rad).
        arm_collisions: when False the arm collides with nothing.
    """
    if not 0.0 <= finger_opening <= 0.04:
        raise ValueError(f"finger_opening must be in [0, 0.04] m, got {finger_opening}")
    spec = mujoco.MjSpec.from_string(panda_urdf_text())
    # discardvisual already dropped the URDF's DAE visuals while parsing; turn it off so the
    # compiler keeps visual-only geoms added later (contype = conaffinity = 0: scenery).
    spec.compiler.discardvisual = False
    for e in list(spec.equalities):
        spec.delete(e)
    for name in FINGER_JOINTS:
        joint = spec.joint(name)
        body = joint.parent
        body.pos = np.asarray(body.pos) + finger_opening * np.asarray(joint.axis)
        spec.delete(joint)
    for i, name in enumerate(ARM_JOINTS):
        j = spec.joint(name)
        j.armature = float(armature[i])
        j.damping = [float(damping[i]), 0.0, 0.0]
    for body in spec.bodies:
        if body.name in ("world", ""):
            continue
        body.gravcomp = 1.0
        hand = body.name in _HAND_BODIES
        for g in body.geoms:
            g.rgba = HAND_RGBA if hand else LINK_RGBA
            g.contype = COLLIDE_ARM if arm_collisions else 0
            g.conaffinity = 0
    if spec.body(BASE_LINK) is None or spec.body(FLANGE_LINK) is None:
        raise ValueError("Panda URDF lacks panda_link0 / panda_link8")
    return spec


def add_arm_actuators(spec: mujoco.MjSpec, kp: Sequence[float], kv: Sequence[float]) -> None:
    """Per joint: ``<joint>_pos`` (position servo, gain kp N m/rad, ctrl = reference rad),
    ``<joint>_vel`` (velocity servo, gain kv N m s/rad, ctrl = reference rad/s) and
    ``<joint>_ff`` (torque motor, ctrl = feedforward N m).

    Joint torque = kp (q_ref - q) + kv (dq_ref - dq) + ff + gravity compensation, the
    sum clamped to the URDF effort limit of the joint (``actfrcrange``, ``actgravcomp``).
    """
    for i, name in enumerate(ARM_JOINTS):
        j = spec.joint(name)
        j.actfrclimited = True
        j.actfrcrange = [-PANDA_EFFORT[i], PANDA_EFFORT[i]]
        j.actgravcomp = True
        if kp[i] > 0:
            a = spec.add_actuator()
            a.name = f"{name}_pos"
            a.target = name
            a.trntype = mujoco.mjtTrn.mjTRN_JOINT
            a.set_to_position(kp=float(kp[i]))
        b = spec.add_actuator()
        b.name = f"{name}_vel"
        b.target = name
        b.trntype = mujoco.mjtTrn.mjTRN_JOINT
        b.set_to_velocity(kv=float(kv[i]))
        c = spec.add_actuator()
        c.name = f"{name}_ff"
        c.target = name
        c.trntype = mujoco.mjtTrn.mjTRN_JOINT
        c.set_to_motor()
