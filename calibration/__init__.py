"""Hand-eye (AX = XB) calibration for rgbd-servo."""
