"""Live view of a servo run or of the calibration wizard with rerun (``rgbd-servo run --view``,
``--view web``, ``--view-connect``; ``rgbd-servo calibrate`` takes the same options).

* :mod:`servo_app.view.address` -- viewer addresses and a reachability probe (no rerun import);
* :mod:`servo_app.view.sinks` -- where the recording goes: a native viewer, a local web viewer, a
  running viewer, a file or memory;
* :mod:`servo_app.view.live` -- :class:`~servo_app.view.live.LiveView` (what is logged per frame, off
  the 1 kHz thread) and its layout;
* :mod:`servo_app.view.calibration` -- :class:`~servo_app.view.calibration.CalibrationView` (the
  wizard's board detection and pose coverage);
* :mod:`servo_app.view.cli` -- the ``run`` (and ``calibrate``) options and their wiring;
* :mod:`servo_app.view.cost` -- the logging cost per frame (``bench servo``, section ``view``).

Importing this package does not import rerun: only the modules that log do, and they are
imported when a view is asked for.
"""

from servo_app.view.address import ViewerAddress, ViewError, parse_viewer_url

__all__ = ["ViewError", "ViewerAddress", "parse_viewer_url"]
