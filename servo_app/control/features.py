"""PBVS visual features of a pose error and their interaction matrix.

Variant (Chaumette & Hutchinson, "Visual servo control, Part I", IEEE RAM 2006,
section "Position-based visual servo", first choice): the features are the
pose of the *current* camera frame ``c`` expressed in the *desired* camera
frame ``c*``::

    T_cdes_c = T_cdes_object @ inv(T_c_object)
    s  = (c*t_c, θu)         translation (m) and axis-angle (rad) of T_cdes_c
    s* = 0,  e = s

With camera twist ``V_c = [v; ω]`` expressed in the current camera frame,
``ė = L_e V_c`` with::

    L_e = [[R, 0], [0, L_θu]],     R = c*R_c
    L_θu = I + θ/2 [u]x + (1 - sinc θ / sinc²(θ/2)) [u]x²

(the inverse right Jacobian of SO(3). Chaumette & Hutchinson print ``- θ/2 [u]x``,
the form that goes with θu of the inverse rotation ``cR_c*``; with θu of
``c*R_c`` and ω in the current frame the sign is +, as checked against finite
differences in tests/test_pbvs.py.)

and because ``L_θu θu = θu`` the law ``V_c = -λ L_e⁻¹ e`` (paper 000 eq. 21; L_e is
square and invertible for θ < 2π, so L_e⁺ = L_e⁻¹) is simply
``v = -λ Rᵀ c*t_c``, ``ω = -λ θu``: both the translation and θu decay as
``exp(-λ t)`` and the camera origin moves on a straight line in the desired
frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.transforms import invert, thetau_from_R, vector_norm


def skew(w: np.ndarray) -> np.ndarray:
    """3x3 cross-product matrix ``[w]x``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@dataclass(frozen=True)
class PoseFeatures:
    """PBVS features of one measurement.

    Attributes:
        T_cdes_c: pose of the current camera in the desired camera frame (4x4, m).
        t: ``c*t_c``, current camera origin in the desired camera frame (m).
        thetau: axis-angle of ``c*R_c`` (rad), ``|θu| = θ`` in [0, π].
    """

    T_cdes_c: np.ndarray
    t: np.ndarray
    thetau: np.ndarray

    @property
    def e(self) -> np.ndarray:
        """Error 6-vector ``[t (m); θu (rad)]`` (s* = 0)."""
        return np.concatenate([self.t, self.thetau])

    @property
    def translation_error(self) -> float:
        """``‖c*t_c‖`` in metres."""
        return vector_norm(self.t)

    @property
    def rotation_error(self) -> float:
        """θ in radians."""
        return vector_norm(self.thetau)


def pose_features(T_cdes_object: np.ndarray, T_camera_object: np.ndarray) -> PoseFeatures:
    """Features ``(c*t_c, θu)`` from the desired and the measured object pose (both in camera frames)."""
    T_cdes_c = np.asarray(T_cdes_object, dtype=np.float64) @ invert(T_camera_object)
    return PoseFeatures(T_cdes_c, T_cdes_c[:3, 3].copy(), thetau_from_R(T_cdes_c[:3, :3]))


def L_thetau(thetau: np.ndarray) -> np.ndarray:
    """3x3 interaction matrix of θu w.r.t. the angular velocity in the current frame."""
    theta = vector_norm(thetau)
    if theta < 1e-12:
        return np.eye(3)
    ux = skew(np.asarray(thetau) / theta)
    sinc = np.sinc  # numpy's normalised sinc: sinc(x) = sin(πx)/(πx)
    k = 1.0 - sinc(theta / np.pi) / sinc(theta / (2 * np.pi)) ** 2
    return np.eye(3) + 0.5 * theta * ux + k * (ux @ ux)


def interaction_matrix(f: PoseFeatures) -> np.ndarray:
    """6x6 ``L_e`` with ``ė = L_e [v; ω]`` (twist in the current camera frame)."""
    L = np.zeros((6, 6))
    L[:3, :3] = f.T_cdes_c[:3, :3]
    L[3:, 3:] = L_thetau(f.thetau)
    return L


def twist_from_feature_rate(f: PoseFeatures, de: np.ndarray) -> np.ndarray:
    """Camera twist ``L_e⁻¹ ė`` that produces the feature rate ``de`` (6,).

    The translation block is inverted in closed form (``Rᵀ``); the θu block by a
    3x3 solve (exactly ``de[3:]`` when ``de[3:]`` is parallel to θu).
    """
    de = np.asarray(de, dtype=np.float64)
    out = np.empty(6)
    out[:3] = f.T_cdes_c[:3, :3].T @ de[:3]
    out[3:] = np.linalg.solve(L_thetau(f.thetau), de[3:])
    return out
