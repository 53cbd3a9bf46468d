"""The live-view options of ``rgbd-servo run`` (and of the ``calibrate`` wizard) and their wiring.

``--view`` (or ``--view native``) starts the native rerun viewer; ``--view web`` serves the
web viewer on 127.0.0.1 and prints the page's address; ``--view-connect ADDR`` logs to a
viewer that is already running (``rerun+http://HOST:PORT/proxy``, ``HOST:PORT`` or ``PORT``).
The viewer is started or probed before any device opens: a viewer that cannot start, or an
address where nothing answers, is one error line (exit status 2) and nothing moves.

rerun itself is imported only by :func:`open_view` when one of the options is given.
"""

from __future__ import annotations

import argparse
from typing import IO, Any

from servo_app.view.address import ViewerAddress, parse_viewer_url

#: ``--view`` values.
VIEW_MODES = ("native", "web")


def viewer_address(text: str) -> ViewerAddress:
    """argparse type of ``--view-connect``: a viewer address (``servo_app.view.address``)."""
    try:
        return parse_viewer_url(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--view [native|web]`` and ``--view-connect ADDR`` (mutually exclusive) to ``p``."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--view",
        nargs="?",
        const="native",
        choices=VIEW_MODES,
        default=None,
        help="live view with rerun: the native viewer (default), or 'web': serve the web viewer on "
        "127.0.0.1 and print its address",
    )
    g.add_argument(
        "--view-connect",
        type=viewer_address,
        default=None,
        metavar="ADDR",
        help="live view in a rerun viewer that is already running: rerun+http://HOST:PORT/proxy, "
        "HOST:PORT or PORT",
    )


def requested(args: argparse.Namespace) -> bool:
    """A live view was asked for."""
    return getattr(args, "view", None) is not None or getattr(args, "view_connect", None) is not None


def open_view(args: argparse.Namespace, out: IO[str]) -> Any:
    """The view's sink (``servo_app.view.sinks.ViewSink``) for the options, or None without them.

    Prints where the view is (the web page to open) on ``out``.

    Raises:
        servo_app.view.address.ViewError: the viewer did not start, or nothing answers at the address.
    """
    if not requested(args):
        return None
    from servo_app.view import sinks

    if args.view_connect is not None:
        sink = sinks.connect_viewer(args.view_connect)
        print(f"live view: logging to {sink.description}", file=out, flush=True)
    elif args.view == "web":
        sink = sinks.serve_web()
        print(f"live view: open {sink.web_url} (served on 127.0.0.1 only)", file=out, flush=True)
    else:
        sink = sinks.spawn_viewer()
        print(f"live view: {sink.description} at {sink.address}", file=out, flush=True)
    return sink


def attach(session: Any, sink: Any, warn: Any) -> Any:
    """A ``LiveView`` on ``sink`` following ``session`` (its vision step hands it every frame)."""
    from servo_app.view.live import LiveView

    view = LiveView(sink, warn=warn)
    view.attach(session)
    session.viewer = view
    return view
