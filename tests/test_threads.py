"""Numerical libraries run one thread unless the user set otherwise (``servo_app.threads``)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from servo_app.threads import THREAD_VARS, pin_numeric_threads


def test_unset_variables_become_one_and_set_ones_are_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    pin_numeric_threads()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1" and os.environ["OMP_NUM_THREADS"] == "1"
    assert os.environ["MKL_NUM_THREADS"] == "3"


def test_the_suite_itself_runs_pinned() -> None:
    assert all(os.environ.get(v) for v in THREAD_VARS)


def test_the_cli_pins_before_numpy_loads() -> None:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    code = (
        "import os, sys\n"
        "from servo_app.cli import main\n"
        "rc = main(['config', 'check', 'sim'])\n"
        "print(rc, os.environ.get('OPENBLAS_NUM_THREADS'), 'numpy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    rc, threads, numpy_loaded = out.stdout.split()[-3:]
    assert (rc, threads, numpy_loaded) == ("0", "1", "True"), out.stderr[-2000:]
