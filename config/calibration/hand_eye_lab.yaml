# Hand-eye transform for config/lab.yaml: pose of the SR300 colour optical frame
# in the Panda flange frame (eye-in-hand), 4x4, metres.
# THIS IS A NOMINAL (CAD) VALUE, NOT A CALIBRATION: replace it with the output of
# the hand-eye calibration before relying on absolute accuracy. PBVS on the
# camera-target pose still converges with a rough hand-eye transform; only the
# joint-space path is affected.
T_flange_camera:                   # rotation Rz(-45 deg) (the Franka hand's mounting), camera 6 cm ahead
  - [ 0.70710678,  0.70710678, 0.0, 0.035]
  - [-0.70710678,  0.70710678, 0.0, -0.035]
  - [ 0.0,         0.0,        1.0, 0.06]
  - [ 0.0,         0.0,        0.0, 1.0]
calibrated: false                  # metadata: true once produced by a calibration run
method: nominal CAD mount          # metadata: how it was obtained
