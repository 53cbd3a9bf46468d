# Paper 2's system in the MuJoCo sim: a fixed stereo head (eye-to-hand) sees four coloured
# cylinders and a coloured marker on the gripper; the arm servos the marker to a pre-grasp
# point above the chosen object, then stops.
#   rgbd-servo run --config config/stereo-sim.yaml --object green [--set servo.law=fuzzy]
# The servo loop is the PBVS loop with the gripper marker as its "camera": hand_eye is the
# marker's offset in the flange, and the endpoint estimator measures the pre-grasp point
# relative to the marker with the same two cameras (end-point closed loop: the head's
# calibration error cancels to first order).
description: "MuJoCo sim: Panda, fixed stereo head, four cylinders and a gripper marker (paper 2)"
camera:
  backend: mujoco
  params:
    camera: stereo             # both cameras of sim.stereo, one synchronised pair per frame (StereoFrame)
    width: null                # image width override (px); null = sim.stereo.width
    height: null               # (give both or neither)
robot:
  backend: mujoco
  params: {}
sim:
  seed: 0                      # seed of every random draw (colour noise)
  clock: lockstep              # must match run.clock
  timestep: 0.001              # physics step (s)
  noise: true                  # colour noise of the head's cameras (sim.stereo.color_noise)
  stereo:                      # the fixed binocular head (drivers/mujoco/cameras.py StereoModel)
    width: 640                 # px
    height: 480                # px
    focal_px: 700.0            # fx = fy (px)
    baseline: 0.0635           # m, along the left camera's +x
    position: [0.45, -1.0, 0.65]   # midpoint of the optical centres, base frame (m)
    look_at: [0.46, -0.3, 0.12]    # the objects are in the middle of both views
    fps: 25.0                  # Hz (paper 2 acquires at 25 Hz)
    color_noise: {enabled: true, read_noise: 2.0, exposure_std: 0.02}
  stereo_task:                 # drivers/mujoco/stereo_task.py
    enabled: true
    objects: &objects          # the same list is the estimator's (perception.endpoint.objects)
      - {name: red,   rgb: [200, 40, 35],  xy: [0.34, -0.32], radius: 0.025, height: 0.08}
      - {name: green, rgb: [40, 160, 60],  xy: [0.46, -0.38], radius: 0.025, height: 0.08}
      - {name: blue,  rgb: [40, 70, 200],  xy: [0.58, -0.32], radius: 0.025, height: 0.08}
      - {name: cyan,  rgb: [40, 190, 200], xy: [0.46, -0.24], radius: 0.025, height: 0.08}
    marker: &marker            # a violet sphere between the fingers
      name: marker
      rgb: [120, 40, 200]
      radius: 0.018            # m
      offset: [0.0, 0.0, 0.16] # sphere centre in panda_link8 (m); = hand_eye translation below
  distractors:
    enabled: false             # the block's pink clutter is not part of this scene
  agv:
    start: [0.45, 0.4, 0.0]    # the AGV and its block parked out of the head's view (x, y m, heading rad)
target:                        # unused by this task (the block of sim.yaml stays on the parked AGV)
  size_m: [0.08, 0.05, 0.04]
  color_rgb: [235, 110, 170]
  symmetry: none               # the pre-grasp pose has no symmetry
hand_eye:                      # the servo's "camera" is the marker: T_flange_marker (identity rotation)
  T_flange_camera:
    - [1.0, 0.0, 0.0, 0.0]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, 0.16]
    - [0.0, 0.0, 0.0, 1.0]
perception:
  estimator: endpoint          # servo_app/endpoint/estimator.py
  endpoint:
    object: null               # the object to servo to: rgbd-servo run --object NAME
    objects: *objects          # name, rgb, radius (m), height (m); extra keys (xy) are the sim's
    marker: *marker
    pregrasp_height_m: 0.10    # marker centre this far above the object's top (m)
    goal_yaw_deg: 0.0          # gripper yaw at the goal (deg); flange z points down
    T_base_left: null          # head calibration: left optical frame in the base frame (4x4, m); null = sim's
    head_error: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # added to T_base_left: tx ty tz (m), rx ry rz (deg)
    up: objects                # table normal from the objects' centres (objects) or base z (calibration)
    # paper 2's "single transformation to compensate the vision errors": every vision point (base
    # frame) is mapped through T before use. Fit it with an automatic motion of the marker in front
    # of the head (default FILE: this key's file, else <run.log_dir>/calibration/stereo_compensation.yaml):
    #   rgbd-servo calibrate compensation --config config/stereo-sim.yaml [--poses 10] [--out FILE] [--yes]
    # It belongs to the head calibration above (T_base_left, head_error): refit it when they change.
    compensation_file: null    # that YAML (key compensation: T, residuals), relative to this file; null = none
    colour_radius: 10.0        # H-S circle radius of each colour class
    colour_s_spread: 20.0      # each class stretched along S by this much either side (dark pixels' S scatter)
    min_area_px: 15            # smallest blob (px)
    max_epipolar_px: 4.0       # stereo match tolerance (px)
    silhouette_correction: true    # correct blob centroids by the model silhouette's offset
    silhouette_fit: outline    # then fit the model outline to the blobs' boundary pixels (sub-pixel); or centroid
    object_facets: 28          # the sim renders a cylinder as a 28-sided prism (MuJoCo quality.numslices); null = round
servo:
  law: pid                     # pid | fuzzy (paper 2's two controllers) | pbvs
  # The loop's object is the pre-grasp pose moved along the flange z (down) by 0.1 m, so the
  # desired "camera" (marker) pose is the pre-grasp pose (a desired pose must be in front, z > 0.05 m).
  T_cdes_object: {xyz: [0.0, 0.0, 0.1], rpy: [0.0, 0.0, 0.0]}
  acquisition:
    enabled: false             # the head sees the marker from the start: no image-based phase
  convergence:
    translation_tol_m: 0.001   # the stereo offset's noise is ~0.2 mm per frame
    rotation_tol_rad: 0.00873
  mapping:
    workspace:
      min_camera_height_m: 0.1 # marker and flange stay 0.1 m above the table
run:
  clock: lockstep
  seed: 0
  max_duration_s: 20.0
