"""Fixtures of the config tests: the stub backends of ``tests/fakes/config_stubs.py``."""

from __future__ import annotations

import pytest

from tests.fakes.config_stubs import STUB_SIM_PARAMS_TARGETS, use_stubs


@pytest.fixture
def stubs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every registered backend name resolves to a stub; sim params to StubWorldParams."""
    use_stubs(monkeypatch)
    monkeypatch.setattr("servo_app.config.loader.SIM_PARAMS_TARGETS", STUB_SIM_PARAMS_TARGETS)
