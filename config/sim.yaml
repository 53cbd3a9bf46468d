# rgbd-servo: MuJoCo simulation (no hardware). One simulated world shared by the
# three "mujoco" backends (drivers/mujoco/): a Franka Panda with an eye-in-hand
# SR300-like RGB-D camera, a pink block on a differential-drive AGV, a table
# with distractors. Check it with:  rgbd-servo config check config/sim.yaml
# Units are SI everywhere: m, rad, s, kg, Hz; colours sRGB 0..255. Every key of
# the sim: section is listed with its default. Frames: the world frame IS the
# robot base frame panda_link0 (z up, x forward over the table, table top z = 0).
# Headless rendering needs MUJOCO_GL=egl (Debian libegl1) or osmesa (libosmesa6);
# it is picked automatically when MUJOCO_GL is unset.

description: "MuJoCo sim: Panda + SR300-like camera + AGV with the pink block"

camera:
  backend: mujoco              # drivers/mujoco/camera.py MujocoCamera
  params:
    camera: sr300              # sr300 (RGB-D) | basler (planar) | stereo_left | stereo_right
    width: null                # image width override (px); null = the model's native width
    height: null               # image height override (px); null = native (give both or neither)

robot:
  backend: mujoco              # drivers/mujoco/robot.py MujocoRobot (Panda limits)
  params:
    discontinuity: raise       # raise: refuse samples over the Panda acc/jerk limits (libfranka errors) | off
    limit_tolerance: 1.0e-6    # relative slack on those checks (unitless)
    stop_scale: 0.9            # fraction (0, 1] of the acc/jerk limits used by stop()
    stop_timeout_s: 2.0        # stop() brings command and arm to rest within this (s)
    rest_velocity: 1.0e-3      # the simulated arm is at rest below this joint speed (rad/s)

agv:
  backend: mujoco              # drivers/mujoco/agv.py MujocoAGV (limits in sim.agv)
  params: {}

sim:
  seed: 0                      # seed of every random draw (depth/colour noise, lighting variation)
  clock: lockstep              # lockstep: time advances only as the app steps | realtime: wall clock
  timestep: 0.001              # physics step (s); the robot's control period is 1 ms
  # Ground-truth hand-eye X (camera OPTICAL frame in panda_link8, 4x4, m): 70 mm off
  # the flange axis along the hand's +x axis (= +49.5, -49.5 mm in flange x, y since
  # the hand is yawed -45 deg), 40 mm out along flange z, optical axis along flange z,
  # image x along the finger axis, R = Rz(+45 deg). Also accepted: {xyz: [..], rpy: [..]}.
  T_flange_camera:
    - [0.7071067811865476, -0.7071067811865476, 0.0,  0.04949747468305833]
    - [0.7071067811865476,  0.7071067811865476, 0.0, -0.04949747468305833]
    - [0.0, 0.0, 1.0, 0.04]
    - [0.0, 0.0, 0.0, 1.0]
  eye_in_hand: sr300           # housing drawn at the mount: sr300 | basler (both cameras render from it)
  noise: true                  # master switch: false = exact depth and colour (range limits still apply)
  sr300:                       # SR300-like RGB-D camera (colour + aligned metric depth)
    width: 640                 # image width (px)
    height: 480                # image height (px)
    fx: 617.2                  # focal length x (px) at width x height; real SR300 colour ~616-618
    fy: 617.2                  # focal length y (px)
    cx: 318.4                  # principal point x (px, OpenCV convention: pixel centres at integers)
    cy: 241.6                  # principal point y (px)
    fps: 30.0                  # frame rate (Hz)
    depth_noise:
      enabled: true            # false = exact metric z-depth
      sigma_0: 0.0005          # axial noise std at zero distance (m)
      sigma_k: 0.0025          # std growth: sigma = sigma_0 + sigma_k * z^2 (1/m); 3 mm at 1 m
      unit: 0.000125           # quantisation step (m): SR300 depth unit 1/8 mm; 0 = none
      edge_threshold: 0.02     # depth jump to a neighbour (m) that marks an invalid edge pixel
      edge_dilate_px: 1        # widen the invalid band at depth edges (px)
      dropout: 0.002           # fraction of random invalid pixels (0..1)
      min_range: 0.2           # nearer depth is NaN (m)
      max_range: 1.5           # farther depth is NaN (m)
    color_noise:
      enabled: true            # false = exact rendered colour
      read_noise: 2.0          # additive Gaussian std (8-bit DN)
      exposure_std: 0.02       # per-frame exposure gain std (fraction)
  basler:                      # Basler acA640-90gc-like planar camera (no depth)
    width: 659                 # image width (px)
    height: 494                # image height (px)
    pixel_size: 7.4e-6         # pixel pitch (m); Sony ICX424
    focal_length: 0.006        # lens focal length (m) -> fx = fy = 810.8 px
    mono: false                # true = HxW uint8 mono frames
    fps: 30.0                  # frame rate (Hz)
    color_noise: {enabled: true, read_noise: 2.0, exposure_std: 0.02}   # as sr300.color_noise (DN, fraction)
  stereo:                      # fixed binocular head (paper 2), two rectified planar cameras
    width: 640                 # image width of each camera (px)
    height: 480                # image height (px)
    focal_px: 700.0            # fx = fy (px), principal point at the image centre
    baseline: 0.0635           # distance between the optical centres (m), along the left camera's +x
    position: [0.4, -0.9, 0.7] # midpoint of the optical centres, base frame (m)
    look_at: [0.45, 0.0, 0.1]  # point the head looks at, base frame (m)
    fps: 25.0                  # frame rate (Hz)
    color_noise: {enabled: true, read_noise: 2.0, exposure_std: 0.02}   # (DN, fraction)
  arm:                         # simulated Panda (limits = Franka's, from the URDF)
    q0: [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]   # initial joints (rad): "ready"
    kv: [100.0, 100.0, 100.0, 100.0, 20.0, 20.0, 10.0]              # velocity-servo gains (N m s/rad)
    kp: [2000.0, 2000.0, 2000.0, 2000.0, 400.0, 400.0, 200.0]       # position-servo gains on the integrated command (N m/rad)
    feedforward: true          # computed-torque feedforward M(q) ddq + Coriolis
    armature: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]                   # reflected rotor inertia (kg m^2)
    finger_opening: 0.04       # each finger's opening (m), fingers welded
    collisions: true           # arm collides with the block and the AGV (never the table or itself)
  target:                      # the pink block (object frame at its centre, z up)
    size: [0.08, 0.05, 0.04]   # edge lengths x, y, z (m)
    color_rgb: [235, 110, 170] # face colour (sRGB)
    mass: 0.1                  # (kg)
    friction: 0.9              # sliding friction with the deck (unitless)
    xy_on_agv: [0.0, 0.0]      # block centre on the deck, AGV frame (m)
    yaw_on_agv: 0.3            # block yaw relative to the AGV (rad)
  agv:                         # differential-drive platform on the table
    start: [0.45, 0.05, 0.0]   # start pose x (m), y (m), heading (rad), base frame; odometry origin
    size: [0.3, 0.22]          # chassis length x width (m)
    deck_height: 0.08          # deck top above the table (m)
    mass: 8.0                  # (kg)
    v_max: 0.5                 # largest |v| accepted (m/s)
    omega_max: 2.0             # largest |omega| accepted (rad/s)
    accel_max: 0.5             # linear acceleration limit (m/s^2)
    alpha_max: 2.0             # angular acceleration limit (rad/s^2)
    servo_bandwidth: 200.0     # wheel-speed servo bandwidth (1/s)
    keepout_radius: 0.15       # no part of the chassis within this of the robot base (m); a path that
                               # would enter it is refused here, and the AGV stops short if it would anyway
    path:                      # what the AGV drives with --target moving (drivers/mujoco/agv_path.py),
                               # given in the odometry frame: through the start, along the start heading
      kind: line               # line: shuttle on a segment centred on the start | arc: shuttle on an arc
                               # centred on the start | figure_eight: laps, crossing at the start
      speed: 0.05              # cruise speed along the path (m/s); rgbd-servo run --speed overrides it
      accel: 0.25              # peak acceleration of the raised-cosine ramps at the ends (m/s^2)
      length: null             # line: segment length; figure_eight: tip to tip (m); null = 0.24 | 0.36
      radius: 0.4              # arc: radius (m), > 0 curves left, < 0 right
      sweep: 0.6               # arc: angle swept, centred on the start (rad)
      k_along: 2.0             # tracking gain on the error along the heading (1/s)
      k_lateral: 400.0         # tracking gain on the lateral error (1/m^2)
      k_heading: 4.0           # tracking gain on the heading error (1/s)
      period: 0.01             # controller period: each (v, omega) command is held this long (s)
  distractors:                 # static clutter (never collides)
    enabled: true              # place distractor objects
    similar_color: true        # pink/magenta objects: the low-contrast case
    other_depths: true         # a pink plate on a 0.2 m post, a far box
  lighting:
    level: 1.0                 # light intensity multiplier (1 = nominal)
    variation: 0.0             # std of a seeded per-world change of level (fraction) and key direction (rad)
    shadows: false             # cast shadows (about 5x slower rendering)

target:                        # must match sim.target
  size_m: [0.08, 0.05, 0.04]   # full edge lengths along object x, y, z (m)
  color_rgb: [235, 110, 170]   # sRGB face colour

hand_eye:                      # the sim's ground truth (what calibration should recover)
  T_flange_camera:
    - [0.7071067811865476, -0.7071067811865476, 0.0,  0.04949747468305833]
    - [0.7071067811865476,  0.7071067811865476, 0.0, -0.04949747468305833]
    - [0.0, 0.0, 1.0, 0.04]
    - [0.0, 0.0, 0.0, 1.0]

servo:
  mapping:
    workspace:                 # Cartesian guard of the camera and the flange, base frame = world (m)
      box: {min: [-0.3, -0.7, 0.0], max: [0.9, 0.7, 1.2]}   # stay in this box (lower, upper corner x, y, z)
      half_spaces: []          # more planes, inside when n.p + d >= 0: [{name: wall, n: [0, -1, 0], d: 0.6}]
      table_z_m: 0.0           # the sim's table top is z = 0
      min_camera_height_m: 0.15  # camera and flange stay this high above the table (m)
      margin_m: 0.05           # slow down within this of a boundary (m)

run:
  clock: lockstep              # must match sim.clock
  seed: 0                      # random seed of the app (the sim has its own sim.seed)
  perception_restarts: 2       # restarts of a dead perception process before the run ends
  camera_loss_grace_s: 2.0     # a camera failing for servo.safety.stale_frame_s + this ends the run (s)
  max_lost_fraction: 0.2       # fail the run when the target was lost in more than this share of frames, or at the end
