# rgbd-servo: the hobby-servo arm of paper 2 on a Lynxmotion SSC-32 / SSC-32U.
#   camera: Basler acA640 (planar, colour only) on the arm's tip
#   robot:  7 hobby servos on SSC-32 channels 0..6, USB serial link (drivers/ssc32.py)
# Calibrate every channel (pulse_us_at_zero, us_per_rad, direction, limits) before the
# first activate: see the README's SSC-32 set-up. Then:
#   rgbd-servo config check config/ssc32.yaml
# Test the host side without the board: python -m drivers.ssc32_emulator --pty
# and put the printed path in robot.params.port.
# Units are SI everywhere: m, rad, s, Hz; pulse widths in µs.

description: "lab: Basler + SSC-32 hobby-servo arm"

camera:
  backend: basler                # drivers/basler.py BaslerCamera
  params:
    serial: "21234567"           # camera serial number
    pixel_format: RGB8           # Mono8 | RGB8 | BGR8
    exposure_s: 0.005            # exposure time (s)
    frame_rate_hz: 30.0          # acquisition frame rate (Hz)

robot:
  backend: ssc32                 # drivers/ssc32.py SSC32Robot (position set-points)
  params:
    port: /dev/ttyUSB0           # the SSC-32U's USB port (FTDI), or a USB-serial adapter on the SSC-32's DB9
    baud: 115200                 # the board's jumpers (SSC-32) or button (SSC-32U): 115200 for 50 Hz moves
    # The servo loop calls the arm every control_period_s (= 1 / servo.smoother.control_rate_hz,
    # which the config check enforces); group moves go out every move_period_s (20 ms = 50 Hz, T20).
    control_period_s: 0.02       # period of the loop's samples (s)
    move_period_s: 0.02          # period of the group moves on the wire (s; >= 0.02)
    speed_margin: 1.25           # S of each channel = dq_max x us_per_rad x this (µs/s)
    reply_timeout_s: 0.1         # a query unanswered this long is communication_timeout (s)
    connect_timeout_s: 1.0       # open() waits this long for VER (s)
    readback_period_s: 0.25      # QP read-back / link check period (s)
    readback_tolerance_us: 20.0  # read-back slack (µs; QP resolves 10 µs)
    hold_timeout_s: 1.0          # deactivate() waits this long for Q to report the hold done (s)
    channels:                    # base to tip; pulse_us = pulse_us_at_zero + direction * us_per_rad * q
      - {name: joint1, channel: 0, pulse_us_at_zero: 1500.0, us_per_rad: 636.62, direction: 1,
         min_rad: -1.4, max_rad: 1.4, start_rad: 0.0, dq_max: 1.0, ddq_max: 4.0, dddq_max: 40.0}
      - {name: joint2, channel: 1, pulse_us_at_zero: 1500.0, us_per_rad: 636.62, direction: -1,
         min_rad: -1.2, max_rad: 1.2, start_rad: 0.0, dq_max: 0.8, ddq_max: 3.0, dddq_max: 30.0}
      - {name: joint3, channel: 2, pulse_us_at_zero: 1500.0, us_per_rad: 636.62, direction: 1,
         min_rad: -1.4, max_rad: 1.4, start_rad: 0.0, dq_max: 0.8, ddq_max: 3.0, dddq_max: 30.0}
      - {name: joint4, channel: 3, pulse_us_at_zero: 1500.0, us_per_rad: 636.62, direction: 1,
         min_rad: -1.4, max_rad: 1.4, start_rad: 0.0, dq_max: 1.0, ddq_max: 4.0, dddq_max: 40.0}
      - {name: joint5, channel: 4, pulse_us_at_zero: 1500.0, us_per_rad: 636.62, direction: 1,
         min_rad: -1.4, max_rad: 1.4, start_rad: 0.0, dq_max: 1.2, ddq_max: 5.0, dddq_max: 50.0}
      - {name: joint6, channel: 5, pulse_us_at_zero: 1500.0, us_per_rad: 636.62, direction: 1,
         min_rad: -1.4, max_rad: 1.4, start_rad: 0.0, dq_max: 1.2, ddq_max: 5.0, dddq_max: 50.0}
      - {name: joint7, channel: 6, pulse_us_at_zero: 1500.0, us_per_rad: 636.62, direction: 1,
         min_rad: -1.4, max_rad: 1.4, start_rad: 0.0, dq_max: 1.5, ddq_max: 6.0, dddq_max: 60.0}

target:
  size_m: [0.08, 0.05, 0.04]     # full edge lengths along object x, y, z (m)
  color_rgb: [235, 110, 170]     # sRGB face colour, 0..255

hand_eye:
  # Camera pose on the arm's tip (4x4, m): nominal mount, replace with `rgbd-servo calibrate`'s result.
  T_flange_camera:
    - [1.0, 0.0, 0.0, 0.0]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, 0.05]
    - [0.0, 0.0, 0.0, 1.0]

perception:
  estimator: hsv                 # paper 2: HSV colour classifier; the pose from perception.planar (colour only)

servo:
  law: pid                       # paper 2's PI law with integral separation
  mapping:
    v_max: 0.05                  # camera linear speed cap (m/s): hobby servos
    omega_max: 0.2               # camera angular speed cap (rad/s)
  smoother:
    safety_factor: 0.5           # fraction of the channels' dq_max / ddq_max / dddq_max
    control_rate_hz: 50.0        # = 1 / robot.params.control_period_s (checked)

run:
  clock: realtime                # required with a real robot
