"""Whether the run record can be written: ``run.log_dir`` exists or can be created, and is writable.

Checked by ``rgbd-servo config check`` and by ``rgbd-servo run`` before any device
opens (not by :func:`~servo_app.config.load_config`: commands that write no run
record, such as ``perceive``, do not depend on it). Nothing is created: the
nearest existing directory on the path must accept a new file, which is tried
with a temporary file that is removed at once.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from servo_app.config.app import AppConfig
from servo_app.config.errors import ConfigError, Problem


def writable_dir_problem(path: Path) -> str | None:
    """Why ``path`` cannot be (created and) written as a directory, or None when it can."""
    target = Path(path).expanduser().absolute()
    probe = target
    while not probe.exists():
        if probe.parent == probe:
            return f"no part of {target} exists"
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a directory"
    where = f"{probe}" if probe == target else f"{probe} (where it would be created)"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{where} is not writable"
    try:
        fd, name = tempfile.mkstemp(prefix=".rgbd-servo-write-test-", dir=probe)
    except OSError as exc:
        return f"cannot write in {where}: {exc.strerror or exc}"
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)
    return None


def check_log_dir(cfg: AppConfig, log_dir: str | Path | None = None, key: str = "run.log_dir") -> None:
    """Raise :class:`ConfigError` naming ``key`` when the run record could not be written.

    Args:
        cfg: the config (``run.log_dir`` is checked unless ``log_dir`` is given).
        log_dir: a directory given another way (``run --log-dir``); ``key`` then names that option.
        key: what the message names.
    """
    path = Path(cfg.run.log_dir if log_dir is None else log_dir)
    why = writable_dir_problem(path)
    if why is not None:
        expected = "a writable directory, or one that can be created in a writable directory"
        raise ConfigError(cfg.source, [Problem(key, f"got {str(path)!r}: {why}; expected {expected}")])
