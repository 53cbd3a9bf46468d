"""Tiny kinematic simulations shared by the control-law tests (no robot, perfect pose)."""

from __future__ import annotations

import numpy as np

from drivers.transforms import R_from_thetau, compose, exp6, invert, make_T

#: Camera 0.3 m above the object centre looking straight down (z_camera = -z_object).
T_OBJECT_CDES = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.3])
T_CDES_OBJECT = invert(T_OBJECT_CDES)


def offset_pose(t_cdes: np.ndarray, thetau_cdes: np.ndarray) -> np.ndarray:
    """``T_object_camera`` of a camera displaced from the desired one by (t, θu) in the desired frame."""
    return compose(T_OBJECT_CDES, make_T(R_from_thetau(thetau_cdes), t_cdes))


def run_law(law, T_object_camera: np.ndarray, duration: float, dt: float, T_world_object=None):
    """Integrate a camera that follows the law's twist exactly; yields (t, cmd) per step.

    ``T_world_object`` may be a function of time (moving target); default: fixed at identity.
    The camera pose in the world is updated with ``T_w_c <- T_w_c · exp6(v_c dt)``.
    """
    obj = T_world_object or (lambda t: np.eye(4))
    T_w_c = compose(obj(0.0), T_object_camera)
    steps = round(duration / dt)
    for k in range(steps + 1):
        t = k * dt
        T_c_o = compose(invert(T_w_c), obj(t))
        cmd = law.compute(T_c_o, t)
        yield t, cmd
        T_w_c = compose(T_w_c, exp6(cmd.v_c * dt))
