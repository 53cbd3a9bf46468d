# Eye-to-hand calibration in the MuJoCo sim: the stereo head's left camera is the camera fixed in
# the world, and a printed board rides on the flange (sim.flange_board; the calibrate command puts
# its --board pattern there). Ground truth: the camera's pose sim.stereo (T_base_camera) and the
# board mount sim.flange_board.T_flange_board.
#   rgbd-servo calibrate --eye-to-hand --config eye-to-hand-sim [--poses 15] [--output FILE]
description: "MuJoCo sim: Panda with a calibration board on the flange, a fixed camera (eye-to-hand)"
camera:
  backend: mujoco
  params:
    camera: stereo_left        # a fixed camera: stereo_left | stereo_right (sim.stereo)
robot:
  backend: mujoco
  params: {}
sim:
  seed: 0
  clock: lockstep
  stereo:                      # the fixed head (drivers/mujoco/cameras.py StereoModel)
    position: [0.31, -0.85, 0.55]  # midpoint of the optical centres, base frame (m)
    look_at: [0.31, -0.15, 0.49]   # the board at the ready pose, 0.7 m away
  flange_board:                # drivers/mujoco/flange_board.py
    image: null                # set by 'rgbd-servo calibrate --eye-to-hand' (the --board pattern)
    # board frame (image centre; x right, y down, z into the plate) in panda_link8: a paddle beside
    # the hand, facing the base frame's -y at the ready pose, 15 cm to the side and 10 cm out
    T_flange_board:
      - [0.7071067811865476, 0.0, -0.7071067811865476, 0.10606601717798213]
      - [-0.7071067811865476, 0.0, -0.7071067811865476, 0.10606601717798213]
      - [0.0, 1.0, 0.0, 0.10]
      - [0.0, 0.0, 0.0, 1.0]
  distractors:
    enabled: false
perception:
  estimator: planar           # unused by the calibration; a colour-only camera needs a colour estimator
run:
  clock: lockstep
