"""The program that runs on the AGV's Raspberry Pi: protocol v2 on the serial line, motors, encoders.

``python -m drivers.agv_pi --config /etc/agv-pi.yaml`` (systemd unit
``config/agv-pi/agv-pi.service``) serves the host's ``SerialAGV`` on the Pi's UART:

* the protocol end is ``drivers.agv_firmware.FirmwareProtocol``, the same state
  machine as the firmware simulator's (handshake with version check, sequence
  check, 0.5 s watchdog, clamping to the AGV's own limits, ``$ACK``/``$ERR``);
* ``drivetrain``: two H-bridge motors driven by PWM (``gpiozero.Motor``) and two
  quadrature wheel encoders (``gpiozero.RotaryEncoder``);
* ``wheel_odometry``: pose and twist from the encoder counts, sent as ``$ODO``;
* ``program``: the control loop (setpoint ramp, wheel speeds -> PWM duty,
  watchdog stop, telemetry); ``config``: pins and wheel geometry, typed and
  checked, from a YAML file (example: ``config/agv-pi/agv-pi.yaml``).

Modules: ``config``, ``drivetrain``, ``wheel_odometry``, ``program``, ``__main__``.
"""
