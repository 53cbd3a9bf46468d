# rgbd-servo: real hardware in the lab.
#   camera: Intel RealSense SR300 (librealsense 2.54.2) on the Panda's flange
#   robot:  Franka Emika Panda (FER), FCI at 172.16.0.2 (panda-python / libfranka 0.9.2)
#   agv:    target carrier on a USB serial link
# Edit the serial numbers, addresses and the hand-eye file for your setup, then:
#   rgbd-servo config check config/lab.yaml
# Units are SI everywhere: m, rad, s, Hz. Omitted keys take their defaults
# (see config/mock.yaml, which lists every key). Relative paths (hand_eye.file and
# device params ending in _file / _dir) are resolved against this file's directory.

description: "lab: SR300 + Panda + serial AGV"

camera:
  backend: sr300                 # drivers/realsense.py SR300Camera
  params:
    serial: "617205001234"       # SR300 serial number (rgbd-servo devices lists attached cameras)
    width: 640                   # stream width (px)
    height: 480                  # stream height (px)
    fps: 30                      # stream rate (frames/s)

# Alternative planar (colour-only) camera: a Basler GigE camera. Use it with
# perception.estimator: planar (or hsv) and its own intrinsics file.
# camera:
#   backend: basler
#   params:
#     serial: "21234567"           # camera serial number
#     ip: "192.168.10.20"          # camera IP address (GigE)
#     pixel_format: RGB8           # Mono8 | RGB8 | BGR8
#     exposure_s: 0.005            # exposure time (s)
#     frame_rate_hz: 30.0          # acquisition frame rate (Hz)
#     packet_size: 9000            # GigE packet size (bytes; jumbo frames)
#     inter_packet_delay: 1000     # GigE inter-packet delay (ticks)
#     intrinsics_file: calibration/basler_intrinsics.yaml   # calibrated K + distortion (relative to this file)

robot:
  backend: panda                 # drivers/franka.py PandaRobot (FER, system >= 4.2.1)
  params:
    ip: "172.16.0.2"             # FCI address of the Panda's control box

agv:
  backend: agv-serial            # drivers/agv_serial.py SerialAGV
  params:
    port: /dev/ttyUSB0           # serial device of the AGV link
    baud: 115200                 # baud rate (bit/s)

target:
  size_m: [0.08, 0.05, 0.04]     # full edge lengths along object x, y, z (m): the pink block
  color_rgb: [235, 110, 170]     # sRGB face colour, 0..255
  symmetry: nearest_previous     # equivalent pose to report: nearest_previous | nearest_desired | none
  rests_level: false             # true if the table / AGV deck and the robot base are level to ~0.1 deg:
                                 # the measured tilt is removed (planar camera: it cannot see small tilts)

hand_eye:
  # YAML file written by the hand-eye calibration, with key T_flange_camera
  # (4x4, m) plus metadata. Relative to this file's directory.
  file: calibration/hand_eye_lab.yaml   # nominal CAD value: replace with your calibration result

perception:
  estimator: rgbd                # rgbd | planar | traditional | hsv
  rgbd:
    depth_min_m: 0.2             # nearest valid depth (m); the SR300 ranges from ~0.2 m
    depth_max_m: 1.0             # ignore depth beyond (m)
    colour:
      spread: 0.05               # rg-chromaticity std of target.color_rgb under your lights, before learning
    regions:
      plane_tol_m: 0.005         # this close to the table / AGV deck is support, not the block (m)
    segmentation:
      depth_weight: 1.0          # lambda of eq 5 (unitless)
    registration:
      huber_k_m: 0.002           # Huber threshold k (m)
      correct_depth_scale: true  # measure the SR300's depth scale on the block's height and correct it
      depth_scale_frames: 30     # fuse that measurement over the track's detections (0 = each frame alone)
      resting_sigma_m: 0.0001    # the block lies flat on its support: bottom-corner prior (m; 0 = off)
    validation:
      max_scale_error: 0.03      # a larger depth-scale or intrinsics disagreement: inconsistent_scale, no pose
    tracking:
      enabled: true              # previous pose + region between frames
  traditional:
    depth_min_m: 0.2
    depth_max_m: 1.0

servo:
  law: pbvs                      # pbvs | pid
  pbvs:
    gain:                        # adaptive lambda(|e|_2); a single number = constant gain (1/s)
      lambda_0: 4.0              # gain at zero error (1/s)
      lambda_inf: 0.4            # gain at large error (1/s)
      slope_0: 30.0              # lambda'0, slope at zero error
    smooth_start_s: 0.3          # start ramp time constant (s)
  # Desired block pose in the desired camera frame (4x4, m): 0.3 m ahead, top face to the camera.
  T_cdes_object:
    - [1.0,  0.0,  0.0, 0.0]
    - [0.0, -1.0,  0.0, 0.0]
    - [0.0,  0.0, -1.0, 0.3]
    - [0.0,  0.0,  0.0, 1.0]
  convergence:
    translation_tol_m: 0.0005    # convergence threshold on |t| (m)
    rotation_tol_rad: 0.0087266  # convergence threshold on |theta u| (rad; 0.5 deg)
    window_frames: 5             # judged on the error averaged over this many checked frames ...
    enter_fraction: 0.6          # ... below this fraction of the tolerances (hysteresis)
  acquisition:
    enabled: true                # start from a partial view: an image-based phase brings the block into view
  safety:
    stale_frame_s: 0.1           # stop when the newest pose is older (s)
    pose_jump_m: 0.03            # stop on a position jump between frames (m)
    pose_jump_rad: 0.35          # stop on a rotation jump between frames (rad; 20 deg)
  mapping:
    v_max: 0.1                   # camera linear speed cap (m/s): conservative on hardware
    omega_max: 0.3               # camera angular speed cap (rad/s)
    joint_margin_rad: 0.1        # never command closer than this to a joint limit (rad)
    limit_horizon_s: 0.2         # look-ahead for the joint margin (s)
    dls_damping: 0.1             # max damped-least-squares damping
    manipulability_threshold: 0.03 # damping starts below this manipulability
    workspace:                   # Cartesian guard of the camera and the flange, base frame (m): MEASURE YOUR CELL
      box:                       # the region over the table the camera may use
        min: [0.0, -0.6, 0.0]    # lower corner x, y, z (m)
        max: [0.85, 0.6, 1.0]    # upper corner x, y, z (m)
      half_spaces: []            # walls, inside when n.p + d >= 0, e.g. [{name: wall, n: [-1, 0, 0], d: 0.8}] (x <= 0.8 m)
      table_z_m: 0.0             # table top in the base frame (m): 0 with the Panda bolted to the table
      min_camera_height_m: 0.15  # camera and flange stay this high above the table (m)
      margin_m: 0.05             # slow down within this of a boundary (m)
  smoother:
    safety_factor: 0.3           # fraction of the Panda's joint vel/acc/jerk limits
    control_rate_hz: 1000.0      # libfranka's fixed 1 kHz (required for panda/fr3)
  feed_forward: true             # target-velocity feed-forward (moving AGV)

run:
  clock: realtime                # required with a real robot
  max_duration_s: 60.0           # stop after (s)
  log_dir: runs/lab              # relative to the working directory
  seed: 0                        # random seed
  perception_restarts: 2         # restarts of a dead perception process before the run ends
  camera_loss_grace_s: 2.0       # a camera failing for servo.safety.stale_frame_s + this ends the run (s)
  max_lost_fraction: 0.2         # fail the run when the target was lost in more than this share of frames, or at the end
  realtime_priority: 80          # SCHED_FIFO priority of the 1 kHz control thread (1..99, below libfranka's 99);
                                 # null = normal scheduling. Needs root, CAP_SYS_NICE or an rtprio limit
                                 # (/etc/security/limits.conf), else one warning and the run goes on without it
  control_spin_s: 0.00025        # busy-wait this long before each control deadline instead of sleeping (s); 0 = sleep only
  control_cpu: null              # pin the control thread to this CPU id, perception to the others; null = no pinning
  freeze_gc: true                # keep the objects alive at the start out of the garbage collector's scans
