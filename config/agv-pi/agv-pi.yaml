# AGV program on the Raspberry Pi (python -m drivers.agv_pi --config /etc/agv-pi.yaml).
# Validated by drivers/agv_pi/config.py (AgvPiConfig); unknown keys are errors. SI units.
# Pins are BCM GPIO numbers (0..27), each used once. Values here: a Pi with an L298N-type
# dual H-bridge and two 12 V gear motors with Hall quadrature encoders; measure your own.

port: /dev/serial0             # serial device of the link to the host (the Pi's UART; or /dev/ttyUSB0)
baud: 115200                   # line speed (bit/s); must match the host's agv.params.baud
control_rate_hz: 100           # control loop: watchdog, encoders, PWM update (Hz)
odo_rate_hz: 50                # $ODO rate (Hz), at most control_rate_hz
status_rate_hz: 5              # $STA rate (Hz), at most control_rate_hz
pwm_frequency_hz: 1000         # PWM frequency of the H-bridge inputs (Hz)
speed_gain: 0.0                # duty per m/s of wheel-speed error on top of the feed-forward (0 = open loop)
speed_window_s: 0.1            # measured wheel speeds are the mean over this window (s)

left:                          # left wheel (seen from behind, driving forward)
  forward: 12                  # H-bridge input that drives it forward (PWM)
  backward: 13                 # H-bridge input that drives it backward (PWM)
  enable: null                 # H-bridge enable pin held high while running; null = jumpered high
  encoder_a: 5                 # encoder channel A
  encoder_b: 6                 # encoder channel B
  encoder_reversed: false      # true if the count goes down when the wheel turns forward
right:
  forward: 18
  backward: 19
  enable: null
  encoder_a: 20
  encoder_b: 21
  encoder_reversed: true       # mirrored mounting: this encoder counts down going forward

geometry:
  wheel_radius_m: 0.05         # wheel radius (m)
  track_m: 0.30                # distance between the two wheels' contact points (m)
  encoder_steps_per_rev: 330   # full quadrature cycles per wheel revolution (after the gearbox)
  max_wheel_speed_mps: 0.60    # wheel ground speed at PWM duty 1 (m/s), measured on the floor

limits:                        # the AGV's own limits: commands beyond them are clamped ($ERR,5)
  v_max_mps: 0.5               # largest |v| (m/s)
  omega_max_radps: 2.0         # largest |omega| (rad/s)
  accel_max_mps2: 1.0          # ramp of v (m/s^2): $STP decelerates at this rate
  alpha_max_radps2: 4.0        # ramp of omega (rad/s^2)
  watchdog_s: 0.5              # no valid command for this long (s) -> PWM 0 at once
