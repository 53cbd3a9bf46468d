# rgbd-servo: all-mock configuration (no hardware, no simulator).
# Deterministic mock devices from drivers/mock/: a camera that renders the block
# synthetically, a robot that integrates commanded joint velocities, an AGV that
# integrates (v, omega). Check it with:  rgbd-servo config check config/mock.yaml
# Units are SI everywhere: m, rad, s, Hz. Every key below is optional unless
# marked "required"; omitted keys take the defaults shown here. Relative paths
# (hand_eye.file, device params ending in _file / _dir) are resolved against
# this file's directory.

description: "all-mock devices (tests, demo)"   # free text shown by 'config check'

camera:                  # required: the camera device
  backend: mock          # drivers.registry name: mock | mujoco | sr300 | basler
  params:                # drivers/mock/camera.py MockCamera.Params (ray-cast RGB-D view of the block)
    width: 640           # image width (px)
    height: 480          # image height (px)
    fx: 617.0            # focal length x (px; nominal SR300 colour at 640x480)
    fy: 617.0            # focal length y (px)
    cx: 319.5            # principal point x (px)
    cy: 239.5            # principal point y (px)
    fps: 30.0            # capture rate (frames/s)
    depth: true          # deliver aligned metric depth (false = planar camera)
    box_size: [0.08, 0.05, 0.04]   # rendered block edges (m); keep equal to target.size_m
    box_color: [235, 110, 170]     # rendered block sRGB colour; keep equal to target.color_rgb
    T_camera_box:        # rendered block pose in the camera frame: xyz (m), rpy (rad, R = Rz Ry Rx)
      xyz: [0.02, -0.01, 0.40]
      rpy: [2.9, 0.1, 0.3]
    depth_noise_at_1m: 0.001       # depth noise std at 1 m (m); std(z) = this * z^2
    seed: 0              # noise seed
    faults: {}           # fault injection (drivers/faults.py CameraFaultParams), e.g. drop_frames: [10]

robot:                   # required: the arm
  backend: mock          # mock | mujoco | panda | fr3
  params:                # drivers/mock/robot.py MockRobot.Params (defaults: the Panda's limits)
    q0: [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]   # initial joints (rad): "ready"
    control_period: 0.001          # seconds per command sample (matches servo.control_rate_hz)
    discontinuity: raise           # acceleration/jerk violation: raise (error state) | record
    faults: {}           # fault injection (RobotFaultParams), e.g. errors: [{name: ..., at_command: 500}]

agv:                     # optional: the target carrier (omit for a static target)
  backend: mock          # mock | mujoco | agv-serial
  params:                # drivers/mock/agv.py MockAGV.Params (integrates v, omega)
    v_max: 0.5           # largest accepted |v| (m/s)
    omega_max: 2.0       # largest accepted |omega| (rad/s)
    a_max: 0.5           # linear acceleration limit (m/s^2)
    watchdog_timeout: 0.5          # brake to rest after this long without a command (s)
    faults: {}           # fault injection (AGVFaultParams), e.g. link_loss: [{start: 2.0, end: 3.0}]

target:                  # the block to servo on
  size_m: [0.08, 0.05, 0.04]     # full edge lengths along object x, y, z (m)
  color_rgb: [235, 110, 170]     # sRGB face colour, 0..255 (the paper's pink block)
  symmetry: nearest_previous     # equivalent pose to report: nearest_previous | nearest_desired | none

hand_eye:                # eye-in-hand transform: exactly one of 'file' or 'T_flange_camera'
  # Pose of the camera optical frame in the flange frame (4x4, m): camera 5 cm
  # along the flange z axis (forward), optical axes aligned with the flange's.
  T_flange_camera:
    - [1.0, 0.0, 0.0, 0.0]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, 0.05]
    - [0.0, 0.0, 0.0, 1.0]

perception:
  estimator: rgbd        # rgbd (paper 1 RGB-D) | planar (colour only) | traditional (baseline) | hsv (paper 2)
  rgbd:                  # the paper's RGB-D estimator, by stage (defaults shown for the main keys)
    depth_min_m: 0.1     # nearest valid depth (m)
    depth_max_m: 1.5     # farthest valid depth (m)
    colour:              # the target colour model, learned from confirmed detections
      spread: 0.05       # rg-chromaticity std of target.color_rgb before learning (white balance, light)
      likelihood_ratio: 2.0     # p(colour | target) / p(colour | background) of a pixel told by colour alone
    regions:             # cold start: block-sized target-like regions off the support plane
      cell_px: 8         # whole-frame search grid cell (px)
      plane_tol_m: 0.005 # this close to the support plane (table, deck) is support, not target (m)
    segmentation:        # eq. 5 features + recursive normalized cut (eqs 1-5)
      depth_weight: 1.0  # lambda of eq 5: depth vs colour weight (unitless; the paper uses 1)
      feature_sigma: 0.6 # affinity width on the eq-5 feature distance (feature units)
      spatial_radius_cells: 3   # graph edges join cells closer than this (cells)
      max_ncut: 0.25     # stop splitting a segment when its best Ncut value exceeds this
      max_nodes: 500     # graph nodes (cells) per region: the cut's cost
      min_mask_area_px: 40      # smaller target masks count as "not found" (px)
    registration:        # block model registration (eqs 12-13)
      huber_k_m: 0.002   # Huber loss threshold k of eq 12 (m)
      icp_iterations: 12 # ICP iterations per stage (two stages)
      voxel_m: 0.003     # scene-cloud voxel (m)
      ransac_fallback: false    # FPFH + RANSAC when the model-aware start fails (slow)
    tracking:
      enabled: true      # reuse the previous pose + region when the target was seen last frame
      roi_margin_px: 10  # extra margin around the projected previous pose (px)
  hsv:                   # estimator hsv: paper 2's H-S colour mask, then the rgbd registration (or PnP without depth)
    model_file: null     # HS classifier JSON from 'rgbd-servo hsv-train' (relative to this file's directory);
                         # checked at load time; null = a circle around target.color_rgb in the H-S plane
    class_name: null     # the model's class that is the target; null = its first class (needs model_file)
    min_area_px: 15      # smallest connected component kept as the target (px; paper 2's th = 15)
    samples_per_class: 100    # hsv-train --config default of --samples: labelled px drawn per class (paper 2)
    coverage: 0.97       # hsv-train --config default of --coverage: fraction of samples each circle covers
  planar:
    method: pnp          # pnp | mhd_annealing (eqs 9-11)
    anneal_maxiter: 20   # simulated-annealing global iterations (mhd_annealing)
  traditional:           # the full-scene baseline (no segmentation)
    depth_max_m: 1.5     # farthest depth used (m)

servo:
  law: pbvs              # pbvs (paper 1 eq 21) | pid (paper 2)
  pbvs:
    gain:                # a number = constant lambda (1/s); or adaptive:
      lambda_0: 4.0      # gain at zero error (1/s)
      lambda_inf: 0.4    # gain at large error (1/s); <= lambda_0
      slope_0: 30.0      # lambda'0, slope of lambda(|e|_2) at |e| = 0
    smooth_start_s: 0.1  # start ramp time constant tau (s): twist * (1 - exp(-t / tau)); 0 = off
  pid:                   # used when law = pid; scalar or 6 values (x y z, theta-u x y z)
    kp: 3.0              # proportional (1/s)
    ki: 1.5              # integral (1/s^2); damping kp / (2 sqrt(ki)) = 1.22 near the goal
    kd: 0.0              # derivative (unitless); adds no damping on this integrator plant
    derivative_tau_s: 0.05    # derivative low-pass time constant (s)
    integral_limit: [0.009, 0.009, 0.009, 0.03, 0.03, 0.03]  # anti-windup: max |ki * integral(e)| (m/s, rad/s)
    integral_zone: [0.003, 0.003, 0.003, 0.01, 0.01, 0.01]   # integrate only while |e_i| below (m, rad); null = always
    smooth_start_s: 0.1  # start ramp (s)
  # Desired pose of the block in the desired camera frame c* (4x4, m): 0.3 m ahead on the
  # optical axis, block top face (+z) towards the camera: rotation Rx(pi).
  T_cdes_object:
    - [1.0,  0.0,  0.0, 0.0]
    - [0.0, -1.0,  0.0, 0.0]
    - [0.0,  0.0, -1.0, 0.3]
    - [0.0,  0.0,  0.0, 1.0]
  convergence:
    translation_tol_m: 0.0005     # converged when |t| below (m) ...
    rotation_tol_rad: 0.0087266   # ... and |theta u| below (rad; 0.5 deg) ...
    settle_frames: 3     # ... for this many frames in a row
  safety:                # each of these is a jerk-limited stop until it clears
    stale_frame_s: 0.1   # the newest pose is older than this (s)
    lost_frames: 2       # this many frames in a row without a pose
    pose_jump_m: 0.05    # a pose jumps farther than this from the estimate (m)
    pose_jump_rad: 0.5   # ... or turns farther than this (rad)
  mapping:               # camera twist -> joint velocities
    v_max: 0.25          # camera linear speed cap (m/s; <= Panda's 1.7)
    omega_max: 0.5       # camera angular speed cap (rad/s; <= Panda's 2.5)
    joint_margin_rad: 0.05    # never command closer than this to a joint limit (rad)
    limit_horizon_s: 0.1 # look-ahead: q + dq * horizon must stay inside the margin (s)
    dls_damping: 0.1     # max damped-least-squares damping mu: dq = J^T (J J^T + mu^2 I)^-1 v
    manipulability_threshold: 0.03   # damping starts below this sqrt(det J J^T) (Panda ready ~ 0.08)
    workspace:           # Cartesian guard of the camera optical centre and the flange origin (base frame, m)
      enabled: true      # false = no guard and no goal check
      box:               # axis-aligned box they stay in (null = no box)
        min: [-0.3, -0.7, 0.0]   # lower corner x, y, z (m)
        max: [0.9, 0.7, 1.2]     # upper corner x, y, z (m)
      half_spaces: []    # more planes, inside when n.p + d >= 0, e.g. [{name: wall, n: [0, -1, 0], d: 0.6}] (y <= 0.6 m)
      table_z_m: 0.0     # height of the table top in the base frame (m)
      min_camera_height_m: 0.15  # camera and flange stay this high above the table (m)
      margin_m: 0.05     # within this of a boundary the speed towards it falls linearly to 0 (m)
      reach_m: 0.855     # a desired flange position farther than this from the shoulder is out of reach (m)
  smoother:
    safety_factor: 0.5   # fraction (0, 1] of the Panda's joint vel/acc/jerk limits every command meets
    control_rate_hz: 1000.0   # command rate (Hz)
  feed_forward: true     # add the estimated target velocity (moving target)

run:
  clock: lockstep        # lockstep (simulated time, deterministic) | realtime
  max_duration_s: 30.0   # stop the run after this time (s)
  log_dir: runs          # run logs (relative to the working directory)
  seed: 0                # random seed (noise, initial offsets)
  perception_restarts: 2   # restarts of a dead perception process before the run ends
  camera_loss_grace_s: 2.0 # a camera failing for servo.safety.stale_frame_s + this ends the run (s)
  max_lost_fraction: 0.2   # fail the run when the target was lost in more than this share of frames, or at the end
  # realtime clock only (ignored in lockstep):
  realtime_priority: null  # SCHED_FIFO priority of the 1 kHz control thread (1..99); null = normal scheduling
  control_spin_s: 0.00025  # busy-wait this long before each control deadline instead of sleeping (s)
  control_cpu: null        # pin the control thread to this CPU, perception to the others; null = no pinning
  freeze_gc: true          # gc.freeze() start-up objects so a collection cannot stall the control loop
