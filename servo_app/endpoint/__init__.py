"""Paper 2's end-point closed loop: a fixed stereo head sees the gripper marker and the objects."""
