"""Viewer addresses for ``rgbd-servo run --view-connect``: parsing and a reachability probe.

Pure Python (no rerun import): the command line parses ``--view-connect`` with
:func:`parse_viewer_url` before anything is opened, and :func:`probe` checks that
something answers there before any device opens (so a wrong address is one error
line, never a run without its view).

A viewer address is a rerun gRPC proxy URL, ``rerun+http://HOST:PORT/proxy``
(``rerun://`` and ``rerun+https://`` are accepted too); ``HOST:PORT`` and a bare
``PORT`` (on 127.0.0.1) are shorthands for the ``rerun+http`` form.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from urllib.parse import urlsplit

#: The port a rerun viewer listens on unless told otherwise.
DEFAULT_GRPC_PORT = 9876

#: URL schemes of a rerun gRPC proxy.
SCHEMES = ("rerun", "rerun+http", "rerun+https")


class ViewError(Exception):
    """The live view cannot be set up: a bad address, no viewer there, a viewer that did not start."""


@dataclass(frozen=True)
class ViewerAddress:
    """A parsed viewer address: ``url`` (what the SDK connects to), ``host`` and ``port`` (for the probe)."""

    url: str
    host: str
    port: int


def parse_viewer_url(text: str) -> ViewerAddress:
    """``text`` as a viewer address (module docstring).

    Raises:
        ValueError: not a URL of a rerun gRPC proxy, ``HOST:PORT`` or ``PORT``; the message says why.
    """
    raw = text.strip()
    if not raw:
        raise ValueError("empty viewer address; expected rerun+http://HOST:PORT/proxy, HOST:PORT or PORT")
    if raw.isdigit():
        raw = f"127.0.0.1:{raw}"
    if "://" not in raw:
        raw = f"rerun+http://{raw}/proxy"
    try:
        parts = urlsplit(raw)
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"{text!r}: {exc}") from None
    if parts.scheme not in SCHEMES:
        raise ValueError(f"{text!r}: scheme {parts.scheme!r}; expected one of {', '.join(SCHEMES)}")
    if not parts.hostname:
        raise ValueError(f"{text!r}: no host; expected rerun+http://HOST:PORT/proxy")
    if parts.path.rstrip("/") != "/proxy":
        raise ValueError(f"{text!r}: path {parts.path or '(none)'!r}; a rerun viewer's path is /proxy")
    if parts.query or parts.fragment:
        raise ValueError(f"{text!r}: unexpected query or fragment")
    if port is None:
        port = 443 if parts.scheme == "rerun+https" else DEFAULT_GRPC_PORT
    if not 0 < port < 65536:
        raise ValueError(f"{text!r}: port {port} out of range")
    host = parts.hostname
    netloc = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    return ViewerAddress(f"{parts.scheme}://{netloc}/proxy", host, port)


def probe(host: str, port: int, timeout_s: float = 2.0) -> str | None:
    """None when a TCP connection to ``host:port`` opens within ``timeout_s`` (s), else why not."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except OSError as exc:
        return exc.strerror or type(exc).__name__


def free_port(preferred: int | None = None) -> int:
    """``preferred`` when nothing listens on it at 127.0.0.1 (and it can be bound), else a free port."""
    if preferred is not None:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", preferred))
                return preferred
            except OSError:
                pass
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
