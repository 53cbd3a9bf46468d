"""Set-up of ruckig's velocity interface, shared by every jerk-limited joint-velocity generator.

Ruckig's velocity interface plans a profile from the current (velocity,
acceleration) to a target (velocity, acceleration) within acceleration and
jerk limits; positions are integrated along but never limited, and the
velocity limit is *not* enforced (callers keep their targets inside it).
"""

from __future__ import annotations

import numpy as np
import ruckig
from numpy.typing import ArrayLike


def velocity_input(
    max_velocity: ArrayLike, max_acceleration: ArrayLike, max_jerk: ArrayLike
) -> ruckig.InputParameter:
    """A velocity-interface ``ruckig.InputParameter`` with one degree of freedom per limit entry.

    Args:
        max_velocity: per-joint velocity limits (rad/s).
        max_acceleration: per-joint acceleration limits (rad/s^2).
        max_jerk: per-joint jerk limits (rad/s^3).

    Returns:
        The input at rest at position 0 (rad) with a target of zero velocity and
        acceleration; callers set the current state and target they plan from.
    """
    v_max = np.asarray(max_velocity, dtype=float)
    n = len(v_max)
    inp = ruckig.InputParameter(n)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.max_velocity = v_max.tolist()
    inp.max_acceleration = np.asarray(max_acceleration, dtype=float).tolist()
    inp.max_jerk = np.asarray(max_jerk, dtype=float).tolist()
    inp.current_position = [0.0] * n
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    return inp
