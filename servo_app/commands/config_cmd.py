"""``rgbd-servo config``: validate and show run configurations.

* ``rgbd-servo config check FILE [FILE ...]`` validates each file (no device is
  opened) and that its ``run.log_dir`` can be written, and prints ``OK: FILE``
  with a short summary, or the error on stderr; exit status 0 when all are
  valid, 2 otherwise.
* ``rgbd-servo config show FILE`` prints the fully resolved configuration
  (every default filled in) as YAML.

Both accept ``--set KEY=VALUE`` (repeatable) to override a dotted key.

``FILE`` may also be the name of a shipped config (``mock``, ``sim``, ``lab``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from servo_app.config import (
    AppConfig,
    ConfigError,
    apply_overrides,
    check_log_dir,
    config_path_or_name,
    dump_config,
    load_config,
    parse_override,
)


def summary(cfg: AppConfig) -> str:
    """Short human summary: devices, estimator, law, hand-eye source, clock."""
    devices = ", ".join(f"{kind}={sec.backend}" for kind, sec in cfg.devices().items())
    if cfg.sim is not None:
        devices += ", sim"
    law = f"{cfg.servo.law} ({cfg.servo.law_params().describe()})"
    if cfg.hand_eye is None:
        hand_eye = "none"
    elif cfg.hand_eye.file is not None:
        hand_eye = str(cfg.hand_eye.file)
    else:
        hand_eye = "inline"
    lines = [
        f"  devices:    {devices}",
        f"  perception: {cfg.perception.estimator}",
        f"  servo:      {law}, caps {cfg.servo.mapping.v_max:g} m/s / {cfg.servo.mapping.omega_max:g} rad/s, "
        f"safety factor {cfg.servo.smoother.safety_factor:g}",
        f"  workspace:  {_workspace(cfg)}",
        f"  hand-eye:   {hand_eye}",
        f"  run:        {cfg.run.clock} clock, max {cfg.run.max_duration_s:g} s, logs in {cfg.run.log_dir}",
    ]
    if cfg.description:
        lines.insert(0, f"  {cfg.description}")
    return "\n".join(lines)


def _workspace(cfg: AppConfig) -> str:
    """``servo.mapping.workspace`` in one line (base frame, m)."""
    ws = cfg.servo.mapping.workspace
    if not ws.enabled:
        return "no guard (servo.mapping.workspace.enabled: false)"
    parts = []
    if ws.box is not None:
        parts.append(f"box {list(ws.box.min)}..{list(ws.box.max)} m")
    if ws.half_spaces:
        parts.append(f"{len(ws.half_spaces)} half-space(s) ({', '.join(h.name for h in ws.half_spaces)})")
    parts.append(f"camera and flange >= {ws.min_camera_height_m:g} m above the table at z {ws.table_z_m:g} m")
    parts.append(f"reach {ws.reach_m:g} m")
    return ", ".join(parts)


class _Dumper(yaml.SafeDumper):
    """Block-style mappings; lists of numbers/strings on one line (``[0.08, 0.05, 0.04]``)."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flat = all(not isinstance(x, (list, dict)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)


def to_yaml(data: dict) -> str:
    """YAML text of a dumped config (readable: nested blocks, short lists inline)."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=100)


def _load(path: Path, args: argparse.Namespace) -> AppConfig:
    """Load ``path`` and apply the ``--set KEY=VALUE`` overrides."""
    cfg = load_config(path)
    return apply_overrides(cfg, dict(args.overrides or []))


def _override(text: str) -> tuple[str, object]:
    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _check(args: argparse.Namespace) -> int:
    status = 0
    for arg in args.files:
        path = config_path_or_name(arg)
        try:
            cfg = _load(path, args)
            check_log_dir(cfg)
        except ConfigError as exc:
            print(str(exc), file=sys.stderr)
            status = 2
            continue
        print(f"OK: {path}")
        print(summary(cfg))
    return status


def _show(args: argparse.Namespace) -> int:
    path = config_path_or_name(args.file)
    try:
        cfg = _load(path, args)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    print(f"# resolved configuration of {path}")
    print(to_yaml(dump_config(cfg)), end="")
    return 0


def _add_set(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        type=_override,
        metavar="KEY=VALUE",
        help="override a key (dotted path, YAML value), e.g. --set servo.mapping.v_max=0.1; repeatable",
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "config",
        help="validate or show a configuration file",
        description="Validate run configurations (YAML) without opening any device.",
    )
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    check = csub.add_parser(
        "check",
        help="validate config files; exit 0 if all are valid, 2 otherwise",
        description="Validate each FILE (a path, or a shipped config name: mock, sim, lab).",
    )
    check.add_argument("files", nargs="+", metavar="FILE", help="YAML config file(s)")
    _add_set(check)
    check.set_defaults(func=_check)
    show = csub.add_parser(
        "show",
        help="print the resolved config (defaults filled in) as YAML",
        description="Print FILE's configuration with every default filled in.",
    )
    show.add_argument("file", metavar="FILE", help="YAML config file")
    _add_set(show)
    show.set_defaults(func=_show)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])
