"""`gatewayctl`: the technician's tool — validate, header, codegen, dump, status, write, clean, doctor, profiles.

Each command is a function `(args) -> int` so tests run them in-process. `dump`, `write` and `clean` use the
segments directly and work while the daemon is hung or down; only `status` and `capture` need the control socket.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from gatewayd import health
from gatewayd.config import validate
from gatewayd.ctl import doctor, dump, write
from gatewayd.ctl.control_client import request
from gatewayd.defaults import EX_CONFIG, config_path
from gatewayd.errors import ConfigError, GatewayError, Problem
from gatewayd.model import Config, ZenohSettings

EX_USAGE = 64
EX_UNAVAILABLE = 69


def _load(args: argparse.Namespace, positional: str | None = None) -> Config:
    path = positional or config_path(args.config)
    config, problems = validate(path)
    errors = [p for p in problems if not p.warning]
    if config is None:
        raise ConfigError(errors)
    return config


def cmd_validate(args: argparse.Namespace) -> int:
    """Print every problem of a map; exit 78 if any is an error. --expand prints the map, profiles expanded."""
    path = args.file or config_path(args.config)
    config, problems = validate(path)
    if args.expand:
        return _expand(path, config, problems)
    for p in problems:
        print(p)
    errors = sum(1 for p in problems if not p.warning)
    warnings = len(problems) - errors
    if config is None:
        print(f"{path}: {errors} error(s), {warnings} warning(s)", file=sys.stderr)
        return EX_CONFIG
    segs = len(config.segments())
    print(f"{path}: ok — {len(config.buses)} bus(es), {len(config.devices)} device(s), {segs} segment(s)"
          + (f", {warnings} warning(s)" if warnings else ""))
    return 0


def _expand(path: str, config: Config | None, problems: list[Problem]) -> int:
    """The map with profiles expanded on stdout (pasteable YAML), then what the built-in device kinds generate
    as comments; problems on stderr."""
    from gatewayd.config.builtins import generated_comment
    from gatewayd.config.render import render_map

    for p in problems:
        print(p, file=sys.stderr)
    if config is None:
        print(f"{path}: {sum(1 for p in problems if not p.warning)} error(s)", file=sys.stderr)
        return EX_CONFIG
    sys.stdout.write(render_map(config))
    sys.stdout.write(generated_comment(config))
    return 0


def cmd_profiles(args: argparse.Namespace) -> int:
    """List what a device entry can name: the YAML profiles (shipped, and those in profiles.d/ next to the map),
    then the built-in kinds (BMS protocols, CiA 402 drives, DBC) with their keys and the segments they make."""
    import textwrap

    from gatewayd.config.builtins import KINDS, describe_segment, example_device
    from gatewayd.config.catalog import catalog
    from gatewayd.config.profiles import ProfileLibrary

    library = ProfileLibrary.for_map(args.file or config_path(args.config))
    found = catalog(library)
    for info in found:
        source = info.source
        shadows = f"  (shadows the shipped {source.shadows.file})" if source.shadows else ""
        print(f"{source.name}  {source.file}{shadows}")
        if info.description:
            print(f"    {info.description}")
        params = ", ".join(p.shown() for p in info.parameters) or "none"
        print(f"    parameters: {params}")
        segments = ", ".join(f"{name} ({direction})" for name, direction in info.segments) or "none"
        print(f"    segments: {segments}")
        for p in info.problems:
            print(f"    {p}")
    print(f"{len(found)} profile(s) from {library.searched()}")
    print()
    print("Built-in device kinds (named in a device entry like a profile):")
    for kind in KINDS:
        print(f"{kind.name}  {kind.selector}, on a {kind.bus_kind} bus  ({kind.doc})")
        print(f"    {kind.description}")
        print(textwrap.fill("keys: " + ", ".join(kind.keys), 110, initial_indent="    ", subsequent_indent="      "))
        device = example_device(kind)
        if device is None:
            print(f"    segments: from {kind.segments_from}")
            continue
        print(f"    segments of `{kind.example}`:")
        for segment in device.segments:
            for line in describe_segment(segment, 100):
                print(f"      {line}")
    print(f"{len(KINDS)} built-in kind(s)")
    return 0


def cmd_header(args: argparse.Namespace) -> int:
    """Write the C header of every segment struct (robin_bridge structs.h style)."""
    from gatewayd.codegen.header import render_header

    text = render_header(_load(args, args.file))
    if args.output:
        Path(args.output).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def cmd_codegen(args: argparse.Namespace) -> int:
    """Generate the ROS 1 or ROS 2 package, or the PLCopen XML for CODESYS, of a map's segments."""
    config = _load(args, args.file)
    try:
        if args.target == "plcopen":
            from gatewayd.codegen.plcopen import render_plcopen

            xml = render_plcopen(config)
            if args.output:
                Path(args.output).write_bytes(xml)
            else:
                sys.stdout.buffer.write(xml)
            return 0
        if not args.output:
            print(f"gatewayctl: codegen {args.target} needs -o DIR (a workspace's src/ folder)", file=sys.stderr)
            return EX_USAGE
        if args.target == "ros1":
            from gatewayd.codegen.ros1 import render_ros1 as render
        else:
            from gatewayd.codegen.ros2 import render_ros2 as render
        written = render(config, Path(args.output), args.package)
    except ValueError as exc:
        print(f"gatewayctl: codegen {args.target}: {exc}", file=sys.stderr)
        return EX_CONFIG
    print(f"wrote {len(written)} file(s) under {args.output}")
    return 0


def _remote_settings(args: argparse.Namespace) -> ZenohSettings:
    """How `--remote` reaches the zenoh network: `--connect`, else the map's `zenoh:` section, else 127.0.0.1."""
    if args.connect:
        return ZenohSettings(connect=tuple(args.connect))
    try:
        config = _load(args)
    except ConfigError:
        return ZenohSettings()
    return config.zenoh or ZenohSettings()


def _remote(args: argparse.Namespace, what: str) -> int:
    """`--remote ROBOT dump DEVICE` / `status`: the robot's answer over zenoh, shown as locally."""
    from gatewayd.ctl import remote
    from gatewayd.errors import RemoteError

    settings = _remote_settings(args)
    try:
        if what == "dump":
            state = remote.dump(settings, args.remote, args.device)
        else:
            state = remote.status(settings, args.remote)
    except RemoteError as exc:
        print(f"gatewayctl: {exc}", file=sys.stderr)
        return EX_UNAVAILABLE
    if args.json:
        print(json.dumps(state, indent=None if what == "dump" else 2))
    elif what == "dump":
        print(dump.render(state))
    else:
        dump.print_status(state)
    return 0


def cmd_dump(args: argparse.Namespace) -> int:
    """Show a device's segments: fields with values and units, quality, age, sequence."""
    if args.remote:
        return _remote(args, "dump")
    config = _load(args)
    try:
        device = config.device(args.device)
    except KeyError:
        names = ", ".join(d.name for d in config.devices)
        print(f"gatewayctl: no device {args.device!r} in {config.path} (devices: {names})", file=sys.stderr)
        return EX_USAGE
    return dump.run(device, as_json=args.json, watch=args.watch, interval=args.interval)


def cmd_status(args: argparse.Namespace) -> int:
    """Ask the running daemon for its per-device picture over the control socket."""
    if args.remote:
        return _remote(args, "status")
    socket = args.socket
    if socket is None:
        socket = _load(args).gateway.control_socket
    try:
        reply = asyncio.run(request(socket, "status"))
    except (OSError, TimeoutError) as exc:
        print(f"gatewayctl: no answer on {socket}: {exc} (is gatewayd running? `gatewayctl dump` works without it)",
              file=sys.stderr)
        return EX_UNAVAILABLE
    if args.json:
        print(json.dumps(reply["status"], indent=2))
    else:
        dump.print_status(reply["status"])
    return 0


def cmd_capture(args: argparse.Namespace) -> int:
    """Capture a bus's traffic from the running daemon into a file (CAN: .asc/.log; Modbus, UART: a hex log)."""
    from gatewayd.ctl.capture import capture  # python-can only for this command

    socket = args.socket if args.socket is not None else _load(args).gateway.control_socket
    return asyncio.run(capture(socket, args.bus, args.seconds, Path(args.output)))


def _seconds(text: str) -> float:
    """--seconds: a number of seconds in (0, 3600]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < value <= 3600:  # the daemon's bound (runtime/capture.py MAX_SECONDS) says the same
        raise argparse.ArgumentTypeError(f"seconds must be in (0, 3600], not {text}")
    return value


def cmd_write(args: argparse.Namespace) -> int:
    """Write fields of a to_device segment and advance its writer sequence (commissioning)."""
    return write.run(_load(args), args.segment, args.assignments, hold=args.hold)


def cmd_clean(args: argparse.Namespace) -> int:
    """Unlink every segment, sidecar and semaphore of a map, and its health segment (the daemon never does)."""
    from gatewayd.shm.client import unlink

    config = _load(args, args.file)
    names = [*(segment.name for _, segment in config.segments()), *health.segment_names(config)]
    removed = sum(unlink(name) for name in names)
    print(f"removed {removed} object(s) of {len(names)} segment(s)")
    return 0


def cmd_doctor(args: argparse.Namespace) -> int:
    """Check the sysctl, owners, modes and group membership of a map's segments; say what to change."""
    return doctor.run(_load(args, args.file), args.ros_user)


def cmd_unit_network(args: argparse.Namespace) -> int:
    """Print the unit's IP allow-list drop-in for a map's Modbus hosts and zenoh endpoints (tools/install.sh)."""
    from gatewayd.ctl import unitnet

    return unitnet.run(_load(args, args.file), args)


def parser() -> argparse.ArgumentParser:
    """The command line of `gatewayctl`: one subcommand per job."""
    p = argparse.ArgumentParser(prog="gatewayctl", description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--config", "-c", help="device map (default $GATEWAYD_CONFIG or /etc/gatewayd/gatewayd.yaml)")
    p.add_argument("--remote", metavar="ROBOT", help="dump/status: ask ROBOT's gatewayd over zenoh (fleet.robot)")
    p.add_argument("--connect", action="append", metavar="LOCATOR",
                   help="with --remote: the zenoh router (default: the map's zenoh.connect, else tcp/127.0.0.1:7447)")
    sub = p.add_subparsers(dest="command", required=True)

    def add(name: str, fn: Callable[[argparse.Namespace], int], help: str) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help)
        sp.set_defaults(fn=fn)
        return sp

    sp = add("validate", cmd_validate, "check a map; exit 78 on errors")
    sp.add_argument("file", nargs="?")
    sp.add_argument("--expand", action="store_true", help="print the map with profiles expanded, as YAML")
    sp = add("header", cmd_header, "C header of the segment structs")
    sp.add_argument("file", nargs="?")
    sp.add_argument("-o", "--output")
    sp = add("codegen", cmd_codegen, "generate the ROS 1 / ROS 2 package or PLCopen XML of a map's segments")
    sp.add_argument("target", choices=["ros1", "ros2", "plcopen"])
    sp.add_argument("file", nargs="?")
    sp.add_argument("-o", "--output", help="ros1/ros2: the folder (a workspace's src/); plcopen: the .xml file")
    sp.add_argument("--package", help="ros1/ros2: package name (default gatewayd_<map file stem>)")
    sp = add("dump", cmd_dump, "a device's segments, read directly from shared memory")
    sp.add_argument("device")
    sp.add_argument("--json", action="store_true")
    sp.add_argument("--watch", action="store_true")
    sp.add_argument("--interval", type=float, default=0.5)
    sp = add("status", cmd_status, "the daemon's per-device status")
    sp.add_argument("--socket")
    sp.add_argument("--json", action="store_true")
    sp = add("capture", cmd_capture, "capture a bus's frames from the running daemon into a file (docs/capture.md)")
    sp.add_argument("bus", help="the bus's name in the map (gatewayctl status lists them)")
    sp.add_argument("--seconds", type=_seconds, required=True, metavar="N", help="how long (at most 3600)")
    sp.add_argument("-o", "--output", required=True, metavar="FILE",
                    help="CAN: FILE.asc (Vector ASC) or FILE.log (candump -L); Modbus and serial: a hex log")
    sp.add_argument("--socket", help="the control socket (default: the map's gateway.control_socket)")
    sp = add("write", cmd_write, "write FIELD=VALUE into a to_device segment, advancing its sequence")
    sp.add_argument("segment")
    sp.add_argument("assignments", nargs="+", metavar="FIELD=VALUE")
    sp.add_argument("--hold", type=float, nargs="?", const=0.0, default=None, metavar="SECONDS",
                    help="keep advancing the sequence (hold-to-run) for SECONDS, or until Ctrl-C")
    add("clean", cmd_clean, "unlink a map's segments").add_argument("file", nargs="?")
    dr = add("doctor", cmd_doctor, "check users, modes and groups")
    dr.add_argument("file", nargs="?")
    dr.add_argument("--ros-user", metavar="USER",
                    help="the user robin_bridge runs as (default: you); checked against fs.protected_regular")
    add("profiles", cmd_profiles, "list the device profiles a map can use").add_argument("file", nargs="?")
    sp = add("unit-network", cmd_unit_network, "the unit's IP allow-list drop-in for a map (tools/install.sh)")
    sp.add_argument("file", nargs="?")
    sp.add_argument("--allow", action="append", metavar="NET", help="also allow this address or subnet")
    sp.add_argument("-o", "--output", help="write the drop-in here (default: stdout)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `gatewayctl`; returns the exit status."""
    args = parser().parse_args(argv)
    try:
        rc: int = args.fn(args)
        return rc
    except ConfigError as exc:
        for p in exc.problems:
            print(p, file=sys.stderr)
        return EX_CONFIG
    except GatewayError as exc:
        print(f"gatewayctl: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `gatewayctl dump x | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
