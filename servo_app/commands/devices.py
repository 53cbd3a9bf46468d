"""``rgbd-servo devices``: what every backend can see on this machine.

Each backend's ``find()`` is called; a backend whose vendor runtime is missing
is listed as unavailable with the reason (which package or library to install)
instead of failing the whole command.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from drivers import registry
from drivers.errors import DriverError


def list_devices(kinds: tuple[str, ...] = ("camera", "robot", "agv")) -> list[dict]:
    """One row per backend: kind, backend name, status, and the devices found."""
    rows: list[dict] = []
    for kind in kinds:
        for name in registry.names(kind):  # type: ignore[arg-type]
            row: dict = {"kind": kind, "backend": name, "status": "ok", "devices": []}
            try:
                cls = registry.resolve(kind, name)  # type: ignore[arg-type]
                row["devices"] = [asdict(d) for d in cls.find()]
            except (DriverError, ImportError, OSError) as exc:
                row["status"] = "unavailable"
                row["reason"] = str(exc)
            rows.append(row)
    return rows


def _run(args: argparse.Namespace) -> int:
    kinds = tuple(args.kind) if args.kind else ("camera", "robot", "agv")
    rows = list_devices(kinds)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        head = f"{row['kind']:<7} {row['backend']:<11}"
        if row["status"] != "ok":
            print(f"{head} unavailable: {row['reason']}")
        elif not row["devices"]:
            print(f"{head} no devices found")
        else:
            for d in row["devices"]:
                fw = f" fw {d['firmware']}" if d.get("firmware") else ""
                print(f"{head} {d['model']} serial {d['serial']}{fw}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("devices", help="list the devices each backend can find")
    p.add_argument("--kind", action="append", choices=["camera", "robot", "agv"], help="limit to a kind")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_run)
