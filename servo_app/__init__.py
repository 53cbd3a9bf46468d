"""rgbd-servo application: config, perception, control law, servo loop, CLI."""

__version__ = "0.1.0"
