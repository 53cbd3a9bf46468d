"""The compensating transform: recovered from noisy pairs, refuses degenerate data, round-trips."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.transforms import make_T
from servo_app.endpoint.compensation import Compensation, fit_compensation


def _pairs(n: int, seed: int, noise: float = 0.0005):
    rng = np.random.default_rng(seed)
    p_fk = rng.uniform([0.3, -0.4, 0.05], [0.6, -0.1, 0.3], (n, 3))
    T_err = make_T(Rotation.from_rotvec(np.radians([1.5, -1.0, 2.0])).as_matrix(), [0.015, -0.01, 0.008])
    p_vis = (p_fk - T_err[:3, 3]) @ T_err[:3, :3]  # vision = T_err^-1 fk
    return p_vis + rng.normal(0, noise, p_vis.shape), p_fk, T_err


def test_the_head_error_is_recovered_and_the_residual_falls_to_the_noise() -> None:
    p_vis, p_fk, T_err = _pairs(12, 1)
    c = fit_compensation(p_vis, p_fk)
    assert c.rms_before_m > 0.015 and c.rms_after_m < 0.0012
    np.testing.assert_allclose(c.T, T_err, atol=5e-3)
    np.testing.assert_allclose(c.apply(p_vis), p_fk, atol=0.002)
    back = Compensation.from_dict(c.to_dict())
    np.testing.assert_array_equal(back.T, c.T)


def test_degenerate_or_bad_data_is_refused_clearly() -> None:
    p_vis, p_fk, _ = _pairs(12, 2)
    with pytest.raises(ValueError, match="at least 4"):
        fit_compensation(p_vis[:3], p_fk[:3])
    line = np.linspace([0.3, -0.2, 0.1], [0.5, -0.2, 0.1], 8)
    with pytest.raises(ValueError, match="on a line"):
        fit_compensation(line, line)
    p_vis[:9] = np.nan  # only 3 finite pairs left
    with pytest.raises(ValueError, match="got 3"):
        fit_compensation(p_vis, p_fk)
    with pytest.raises(ValueError, match="4x4"):
        Compensation.from_dict({"T": [[1, 0], [0, 1]], "rms_before_m": 0, "rms_after_m": 0, "pairs": 0})
