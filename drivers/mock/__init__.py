"""Deterministic mock backends (``mock`` in the registry): no hardware, no simulator.

* ``camera.MockCamera``: exact ray-cast RGB-D renders of the target box (``render``).
* ``robot.MockRobot``: joint-velocity arm that checks and records every limit.
* ``agv.MockAGV``: unicycle AGV with acceleration limits, battery and link model.

All three run on a shared deterministic clock (``drivers.frame_clock``) when
built with one ``BackendContext``, and take a ``faults:`` block
(``drivers.faults``) for fault injection from config or tests.
"""
