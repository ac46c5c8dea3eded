"""``ofnav fault``: break a part of a running system (``ofnav up``) on purpose, and see what is broken.

ofnav fault KIND [--duration S] [--magnitude X] [--sensor N]   inject a fault (protocol.faults)
ofnav fault clear                                              end the sensor, camera and CPU faults
ofnav fault status                                             what each part has in effect

Each fault goes to the process that carries it out (:mod:`protocol.runtime.fault_client`): the
simulator's sensors and camera, the flight software's CPU (``cpu_starve``), the launcher
(``ground_restart``), the link emulator (``radio_cut``, ``radio_restore``, as ``ofnav link``). Prints
the status of each part the request went to.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ofnav.cli.link import format_status as format_link_status
from protocol.faults import FAULT_UNITS, Fault, FaultKind, FaultRequest, FaultTarget, parse_fault
from protocol.runtime.arguments import RequestError
from protocol.runtime.config import ConfigError, OfnavConfig, load_config
from protocol.runtime.control import ControlClient, ControlError, linkemu_control_key
from protocol.runtime.fault_client import (
    FAULT_LINK_TARGETS,
    FaultClient,
    UnreachableError,
    describe,
    targets_of,
)
from protocol.runtime.link_requests import LinkRequest, LinkStatus
from protocol.runtime.token import client_token
from protocol.topics import Topics

STATUS = "status"


def fault_of(args: argparse.Namespace) -> Fault:
    """The fault the command line asks for; RequestError naming the bad option."""
    body: dict[str, object] = {"kind": args.kind}
    for key, value in (("duration_s", args.duration), ("magnitude", args.magnitude), ("sensor", args.sensor)):
        if value is not None:
            body[key] = value
    try:
        fault = parse_fault(body)
    except RequestError as error:
        if error.key == "kind":
            raise RequestError(
                "KIND",
                f"must be one of {', '.join(k.value for k in FaultKind)} or {STATUS}; got {args.kind!r}",
            ) from None
        raise RequestError(f"--{_OPTIONS.get(error.key, error.key)}", error.reason) from None
    if fault.target is FaultTarget.LINK and fault.duration_s is not None:
        raise RequestError(
            "--duration", f"{fault.kind.value} lasts until the radio is restored (radio_restore)"
        )
    return fault


#: The command line's option for each key of a fault.
_OPTIONS = {"duration_s": "duration", "magnitude": "magnitude", "sensor": "sensor"}


def _radio(config: OfnavConfig, fault: Fault, timeout_s: float) -> LinkStatus:
    request = LinkRequest.cut() if fault.kind is FaultKind.RADIO_CUT else LinkRequest.restore()
    endpoint = config.links.linkemu_control.connect
    try:
        with ControlClient(endpoint, config.zenoh, client_token(config)) as client:
            return client.ask(
                linkemu_control_key(Topics(config.vehicle.id)), request.to_json(), LinkStatus, timeout_s
            )
    except ControlError as error:
        raise ControlError(f"the link emulator (python -m sim.linkemu) at {endpoint}: {error}") from None


def fault(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(f"ofnav fault: {error}", file=sys.stderr)
        return 2
    try:
        wanted = None if args.kind == STATUS else fault_of(args)
    except RequestError as error:
        print(f"ofnav fault: {error}", file=sys.stderr)
        return 2
    failed = False
    with FaultClient(config.links, Topics(config.vehicle.id), config.zenoh, client_token(config)) as client:
        if wanted is not None and wanted.target is FaultTarget.LINK:
            try:
                lines = format_link_status(_radio(config, wanted, args.timeout))
            except ControlError as error:
                print(f"ofnav fault: {error} (is the system up? `ofnav up`)", file=sys.stderr)
                return 1
            print("\n".join(lines))
            return 0
        if wanted is None:
            requests = [(target, FaultRequest()) for target in FAULT_LINK_TARGETS]
        else:
            requests = [(target, FaultRequest(wanted)) for target in targets_of(wanted)]
        for target, request in requests:
            try:
                status = client.ask(target, request, args.timeout)
            except ControlError as error:
                hint = " (is the system up? `ofnav up`)" if isinstance(error, UnreachableError) else ""
                print(f"ofnav fault: {error}{hint}", file=sys.stderr)
                failed = True
                continue
            print("\n".join(describe(status)))
    return 1 if failed else 0


def _kinds_help() -> str:
    units = ", ".join(
        f"{kind.value} [{unit}, default {default:g}]" for kind, (unit, default) in FAULT_UNITS.items()
    )
    return f"the magnitude's unit and default: {units}"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav fault`` to the ``ofnav`` command."""
    parser = subparsers.add_parser(
        "fault",
        help="inject a fault into the running system (sensors, camera, CPU, ground restart, radio)",
        epilog=_kinds_help(),
    )
    parser.add_argument(
        "kind", metavar="KIND", help=f"a fault kind ({', '.join(k.value for k in FaultKind)}), or status"
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="how long it lasts [s] (default: until clear)"
    )
    parser.add_argument("--magnitude", type=float, metavar="X", help="how hard, in the kind's unit")
    parser.add_argument(
        "--sensor", type=int, metavar="N", help="which of the redundant sensors (0: the primary)"
    )
    parser.add_argument("--config", type=Path, help="configuration file (default config/ofnav.toml)")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for each process")
    parser.set_defaults(func=fault)
