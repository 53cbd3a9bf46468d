"""``rgbd-servo run --view / --view web / --view-connect``: options, errors before any motion, viewers."""

from __future__ import annotations

import argparse
import io
import json
import os
import time

import pytest
import yaml

from servo_app.commands import run as run_cmd
from servo_app.view.address import ViewerAddress, free_port, parse_viewer_url, probe
from tests.fakes.configs import mock_config_data
from tests.view.helpers import grpc_proxy


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    run_cmd.register(p.add_subparsers())
    return p


def execute(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = run_cmd.execute(parser().parse_args(["run", *argv]), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def mock_cfg(tmp_path):
    path = tmp_path / "mock.yaml"
    path.write_text(yaml.safe_dump(mock_config_data(width=160, height=120)))
    return str(path)


@pytest.fixture
def no_devices(monkeypatch):
    """Fail the test if the command opens any device (i.e. could move anything)."""

    def refuse(cfg):
        raise AssertionError("a device was opened")

    monkeypatch.setattr(run_cmd, "open_devices", refuse)


def test_view_options_parse():
    p = parser()
    assert p.parse_args(["run"]).view is None and p.parse_args(["run"]).view_connect is None
    assert p.parse_args(["run", "--view"]).view == "native"
    assert p.parse_args(["run", "--view", "web"]).view == "web"
    a = p.parse_args(["run", "--view-connect", "9877"]).view_connect
    assert a == ViewerAddress("rerun+http://127.0.0.1:9877/proxy", "127.0.0.1", 9877)


@pytest.mark.parametrize(
    ("text", "url"),
    [
        ("rerun+http://127.0.0.1:9876/proxy", "rerun+http://127.0.0.1:9876/proxy"),
        ("rerun://viewer.local:1234/proxy", "rerun://viewer.local:1234/proxy"),
        ("localhost:9000", "rerun+http://localhost:9000/proxy"),
        ("rerun+http://localhost/proxy", "rerun+http://localhost:9876/proxy"),
    ],
)
def test_viewer_addresses(text, url):
    assert parse_viewer_url(text).url == url


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--view-connect", "http://localhost:9876/proxy"], "scheme"),
        (["--view-connect", "rerun+http://localhost:9876/"], "/proxy"),
        (["--view-connect", "localhost:99999"], "out of range"),
        (["--view-connect", ""], "empty"),
        (["--view", "browser"], "invalid choice"),
        (["--view", "--view-connect", "9876"], "not allowed with"),
    ],
)
def test_bad_view_options_are_usage_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        parser().parse_args(["run", *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_a_view_connect_address_where_nothing_answers_fails_before_any_device_opens(mock_cfg, no_devices):
    port = free_port()
    code, _, err = execute("--config", mock_cfg, "--no-log", "--view-connect", str(port))
    assert code == 2
    assert err.startswith(f"error: no viewer answers at rerun+http://127.0.0.1:{port}/proxy")
    assert "a device was opened" not in err


HAS_DISPLAY = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@pytest.mark.skipif(HAS_DISPLAY, reason="a display is there: the native viewer would start")
def test_a_native_viewer_that_cannot_start_fails_before_any_device_opens(mock_cfg, no_devices):
    pytest.importorskip("rerun")
    code, _, err = execute("--config", mock_cfg, "--no-log", "--view")
    assert code == 2
    assert err.startswith("error: the rerun viewer did not start") and "DISPLAY" in err


@pytest.fixture
def grpc_server():
    """A headless rerun gRPC proxy (``tests.view.helpers.grpc_proxy``): (port, process)."""
    pytest.importorskip("rerun")
    with grpc_proxy() as server:
        yield server


def test_view_connect_streams_a_run_to_a_running_viewer(mock_cfg, grpc_server):
    port, _ = grpc_server
    code, out, err = execute(
        "--config", mock_cfg, "--no-log", "--quiet", "--json", "--max-time", "1", "--view-connect", str(port)
    )
    assert code in (0, 1), err
    assert f"live view: logging to the viewer at rerun+http://127.0.0.1:{port}/proxy" in err
    view = json.loads(out)["view"]
    assert view["error"] is None and view["frames"] > 10 and view["dropped"] == 0


def test_a_viewer_that_dies_during_the_run_is_reported_once(mock_cfg, grpc_server, monkeypatch):
    port, proc = grpc_server
    from servo_app.loop import session as session_mod

    original = session_mod.ServoSession.view_frame
    seen = {"n": 0}

    def view_frame(self, *a, **k):
        seen["n"] += 1
        if seen["n"] == 5:  # the viewer goes away mid-run
            proc.kill()
            proc.wait(5)
            time.sleep(1.2)  # past the sink's check period
        original(self, *a, **k)

    monkeypatch.setattr(session_mod.ServoSession, "view_frame", view_frame)
    code, out, err = execute(
        "--config", mock_cfg, "--no-log", "--quiet", "--json", "--max-time", "1", "--view-connect", str(port)
    )
    assert code in (0, 1), err
    summary = json.loads(out)
    assert err.count("live view stopped") == 1 and "does not answer" in err
    assert summary["view"]["error"] is not None and summary["iterations"] > 10


def test_view_web_serves_on_localhost_and_prints_the_page(mock_cfg):
    pytest.importorskip("rerun")
    code, out, err = execute(
        "--config", mock_cfg, "--no-log", "--quiet", "--json", "--max-time", "0.5", "--view", "web"
    )
    assert code in (0, 1), err
    line = next(ln for ln in err.splitlines() if ln.startswith("live view: open "))
    url = line.split()[3]
    assert url.startswith("http://127.0.0.1:") and "?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url
    view = json.loads(out)["view"]
    assert view["web_url"] == url and view["error"] is None and view["frames"] > 0
    port = int(url.split(":")[2].split("/")[0])
    assert probe("127.0.0.1", port, 0.5) is not None  # the server was ended with the run
