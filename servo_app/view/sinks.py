"""Where a live view's rerun recording goes: a native viewer, a local web viewer, a running viewer, a file.

Each factory returns a :class:`ViewSink`: the ``rerun.RecordingStream`` to log to, what it
is connected to (for messages), and :meth:`ViewSink.problem`, which tells when the viewer has
gone (its process exited, or its address stopped answering), so that the view can say so once
and stop logging while the run goes on.

* :func:`spawn_viewer` (``run --view``): starts the native viewer bundled with ``rerun-sdk``
  (the ``rerun`` binary of ``rerun_cli``), listening on 127.0.0.1 only, detached from this
  process's session (it stays open after the run, as ``rerun.spawn`` does), and connects to it.
  A viewer that cannot start (no display) is a :class:`~servo_app.view.address.ViewError`.
* :func:`serve_web` (``run --view web``): starts the same binary as a gRPC proxy plus the web
  viewer's HTTP server, both bound to 127.0.0.1 (``rerun.serve_grpc`` / ``rerun.serve_web_viewer``
  in-process would listen on every interface), and connects to it; ``web_url`` is the page to
  open. The server buffers what was logged (``server_memory_limit``), so a page opened late
  still gets the run; it is ended when the view closes (an open page keeps what it received).
* :func:`connect_viewer` (``run --view-connect ADDR``): a viewer that is already running; an
  address where nothing answers is a ``ViewError`` before anything is logged.
* :func:`file_sink` / :func:`memory_sink`: a ``.rrd`` file or memory (tests, ``bench servo``).

rerun is imported here, so this module is imported only when a view is asked for.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import shutil
import subprocess
import tempfile
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path

import rerun as rr

from servo_app.view.address import ViewerAddress, ViewError, free_port, parse_viewer_url, probe

#: The application id of every recording of a run (the viewer groups recordings by it).
APPLICATION_ID = "rgbd-servo"

#: Default ports (used when free, else any free port): the viewer's gRPC port, the web page's.
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090

#: How often :meth:`ViewSink.problem` looks at the viewer (s, wall clock).
CHECK_PERIOD_S = 1.0


def new_recording(recording_id: str | None = None) -> rr.RecordingStream:
    """A fresh recording stream of :data:`APPLICATION_ID` (not the global one; no log_time/log_tick)."""
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    rec.set_log_time_enabled(False)  # the view's own timelines: run_time (s) and frame
    rec.set_log_tick_enabled(False)
    return rec


class ViewSink:
    """A recording stream and what it streams to (see the module docstring).

    Args:
        rec: the recording to log to (already connected).
        description: for messages ("native viewer at rerun+http://127.0.0.1:9876/proxy").
        address: the viewer's gRPC URL, if any.
        web_url: the web page to open (``serve_web``), if any.
        process: a viewer or server process this sink started.
        stop_process: end ``process`` on :meth:`close` (the web server), else leave it running.
        check: extra liveness check (None = fine, else why not), run at most every ``CHECK_PERIOD_S``.
        log_file: where ``process`` writes its output (removed on close when the process is ended).
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        description: str,
        *,
        address: str | None = None,
        web_url: str | None = None,
        process: subprocess.Popen[bytes] | None = None,
        stop_process: bool = False,
        check: Callable[[], str | None] | None = None,
        log_file: Path | None = None,
    ) -> None:
        self.rec = rec
        self.description = description
        self.address = address
        self.web_url = web_url
        self.process = process
        self.stop_process = stop_process
        self.log_file = log_file
        self.memory: rr.MemoryRecording | None = None
        self._check = check
        self._next_check = 0.0
        self._problem: str | None = None
        self._closed = False

    def problem(self) -> str | None:
        """None while the viewer is there; once it is gone, why (and the same answer from then on)."""
        if self._problem is not None:
            return self._problem
        if self.process is not None and self.process.poll() is not None:
            self._problem = f"{self.description} exited (status {self.process.returncode})"
            return self._problem
        now = time.monotonic()
        if self._check is not None and now >= self._next_check:
            self._next_check = now + CHECK_PERIOD_S
            why = self._check()
            if why is not None:
                self._problem = f"{self.description} does not answer ({why})"
        return self._problem

    def close(self, flush_timeout_s: float = 2.0) -> None:
        """Flush (at most ``flush_timeout_s``, s) and disconnect; end the process when it is ours to end."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.problem() is None:
                with contextlib.suppress(RuntimeError):  # "flush timed out": what is sent is sent
                    self.rec.flush(timeout_sec=flush_timeout_s)
            self.rec.disconnect()
        finally:
            if self.process is not None and self.stop_process:
                _end(self.process)
                if self.log_file is not None:
                    with contextlib.suppress(OSError):
                        self.log_file.unlink()


def _end(proc: subprocess.Popen[bytes]) -> None:
    """Terminate a process this module started (then kill it if it does not end within 3 s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(3.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(3.0)


def viewer_binary() -> str:
    """The ``rerun`` executable bundled with ``rerun-sdk`` (``rerun_cli``), else one on PATH.

    Raises:
        ViewError: neither exists.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        bundled = Path(spec.origin).parent / "rerun"
        if bundled.is_file() and os.access(bundled, os.X_OK):
            return str(bundled)
    found = shutil.which("rerun")
    if found is None:
        raise ViewError("the rerun viewer is not installed (pip install rerun-sdk)")
    return found


def _tail(path: Path, lines: int = 3) -> str:
    """The last non-empty lines of a process's output, for an error message."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    text = re.sub(r"\x1b\[[0-9;]*m", "", text)  # the viewer colours its log lines
    keep = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in keep if ln.lower().startswith("error") or " ERROR " in ln]
    return " | ".join((errors or keep)[-lines:])


def _start(
    argv: list[str], what: str, port: int, timeout_s: float, settle_s: float
) -> tuple[subprocess.Popen[bytes], Path]:
    """Start ``argv`` (detached from this session), wait until ``port`` on 127.0.0.1 answers and the
    process is still alive ``settle_s`` later (a native viewer without a display listens briefly,
    then exits); its output goes to a temporary log file.

    Raises:
        ViewError: it exited or did not listen within ``timeout_s`` (nothing is left running).
    """
    fd, name = tempfile.mkstemp(prefix="rgbd-servo-view-", suffix=".log")
    log_file = Path(name)
    with os.fdopen(fd, "wb") as out:
        try:
            proc = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )
        except OSError as exc:
            raise ViewError(f"{what} could not be started: {exc}") from None
    try:
        return _wait_listening(proc, log_file, what, port, timeout_s, settle_s)
    except BaseException:  # interrupted (Ctrl-C) or failed: leave nothing running
        _end(proc)
        with contextlib.suppress(OSError):
            log_file.unlink()
        raise


def _wait_listening(
    proc: subprocess.Popen[bytes], log_file: Path, what: str, port: int, timeout_s: float, settle_s: float
) -> tuple[subprocess.Popen[bytes], Path]:
    """Wait for ``_start``'s process to listen (see there)."""
    deadline = time.monotonic() + timeout_s
    listening_since: float | None = None
    while True:
        if proc.poll() is not None:
            detail = _tail(log_file)
            raise ViewError(
                f"{what} did not start (exit status {proc.returncode})" + (f": {detail}" if detail else "")
            )
        now = time.monotonic()
        if listening_since is None and probe("127.0.0.1", port, 0.2) is None:
            listening_since = now
        if listening_since is not None and now - listening_since >= settle_s:
            return proc, log_file
        if now > deadline:
            raise ViewError(f"{what} did not listen on 127.0.0.1:{port} within {timeout_s:.0f} s")
        time.sleep(0.05)


def spawn_viewer(
    *,
    port: int | None = None,
    memory_limit: str = "25%",
    timeout_s: float = 20.0,
    recording_id: str | None = None,
) -> ViewSink:
    """Start the native viewer on 127.0.0.1 (``port``, default 9876 when free) and connect to it.

    The viewer outlives the run (close its window to end it); ``memory_limit`` bounds what it keeps
    (it drops the oldest data beyond).

    Raises:
        ViewError: it could not start (e.g. no display: the viewer's own message is included).
    """
    port = free_port(DEFAULT_GRPC_PORT) if port is None else port
    argv = [
        viewer_binary(),
        "--bind",
        "127.0.0.1",
        "--port",
        str(port),
        "--memory-limit",
        memory_limit,
        "--hide-welcome-screen",
    ]
    proc, log_file = _start(argv, "the rerun viewer", port, timeout_s, settle_s=1.5)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    rec = new_recording(recording_id)
    rec.connect_grpc(url)
    return ViewSink(
        rec,
        f"the rerun viewer (pid {proc.pid})",
        address=url,
        process=proc,
        stop_process=False,
        log_file=log_file,
    )


def serve_web(
    *,
    grpc_port: int | None = None,
    web_port: int | None = None,
    server_memory_limit: str = "1GiB",
    timeout_s: float = 20.0,
    recording_id: str | None = None,
) -> ViewSink:
    """Serve the web viewer on 127.0.0.1 (``web_port``, default 9090 when free) fed by a local gRPC
    proxy (``grpc_port``, default 9876 when free); ``web_url`` of the sink is the page to open.

    Raises:
        ViewError: the server could not start.
    """
    grpc_port = free_port(DEFAULT_GRPC_PORT) if grpc_port is None else grpc_port
    web_port = free_port(DEFAULT_WEB_PORT) if web_port is None else web_port
    if web_port == grpc_port:
        web_port = free_port()
    argv = [
        viewer_binary(),
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        "--server-memory-limit",
        server_memory_limit,
    ]
    proc, log_file = _start(argv, "the rerun web server", web_port, timeout_s, settle_s=0.2)
    if probe("127.0.0.1", grpc_port, 2.0) is not None:
        _end(proc)
        raise ViewError(f"the rerun web server does not listen on its gRPC port 127.0.0.1:{grpc_port}")
    url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    page = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(url, safe='')}"
    rec = new_recording(recording_id)
    rec.connect_grpc(url)
    return ViewSink(
        rec,
        f"the rerun web server (pid {proc.pid})",
        address=url,
        web_url=page,
        process=proc,
        stop_process=True,
        log_file=log_file,
    )


def connect_viewer(
    address: str | ViewerAddress, *, timeout_s: float = 2.0, recording_id: str | None = None
) -> ViewSink:
    """Connect to a viewer that is already running at ``address`` (``--view-connect``).

    Raises:
        ValueError: not a viewer address (``parse_viewer_url``).
        ViewError: nothing answers there within ``timeout_s`` (s).
    """
    a = parse_viewer_url(address) if isinstance(address, str) else address
    why = probe(a.host, a.port, timeout_s)
    if why is not None:
        raise ViewError(f"no viewer answers at {a.url} ({why}); start one with `rerun` or check the address")
    rec = new_recording(recording_id)
    rec.connect_grpc(a.url)
    return ViewSink(rec, f"the viewer at {a.url}", address=a.url, check=lambda: probe(a.host, a.port, 1.0))


def file_sink(path: str | Path, *, recording_id: str | None = None) -> ViewSink:
    """Log to the ``.rrd`` file ``path`` (``rerun PATH`` opens it)."""
    rec = new_recording(recording_id)
    rec.save(str(path))
    return ViewSink(rec, f"the file {path}")


def memory_sink(*, recording_id: str | None = None) -> ViewSink:
    """Log to memory (``sink.memory``: a ``rerun.MemoryRecording``)."""
    rec = new_recording(recording_id)
    sink = ViewSink(rec, "a memory recording")
    sink.memory = rec.memory_recording()
    return sink
