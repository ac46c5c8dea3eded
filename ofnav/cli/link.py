"""``ofnav link``: cut, restore and impair the radio of a running system (the link emulator).

ofnav link status
ofnav link cut [--direction uplink|downlink]        drop everything (an outage)
ofnav link restore [--direction ...]                end the outage
ofnav link loss PCT [--direction ...]               random loss [%]
ofnav link delay MS [--jitter MS] [--direction ...] latency (and jitter) [ms]
ofnav link bandwidth BPS [--direction ...]          serialisation rate [bit/s], 0 for unlimited

Without ``--direction`` a change applies to both directions. Prints the emulator's status after it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from protocol.runtime.arguments import RequestError
from protocol.runtime.config import ConfigError, load_config
from protocol.runtime.control import ControlClient, ControlError, linkemu_control_key
from protocol.runtime.link_requests import LinkStatus, parse_link_request
from protocol.runtime.token import client_token
from protocol.topics import Topics


def format_status(status: LinkStatus) -> list[str]:
    lines = []
    for name, d in status.directions.items():
        s, c = d.settings, d.counters
        state = "CUT" if s.cut else "open"
        bandwidth = "unlimited" if not s.bandwidth_bps else f"{s.bandwidth_bps:.0f} bit/s"
        lines.append(
            f"{name:8s} {state:4s}  loss {s.loss_pct:g} %  delay {s.latency_ms:g} ms "
            f"(jitter {s.jitter_ms:g} ms)  bandwidth {bandwidth}   "
            f"passed {c.passed}, dropped {c.dropped_cut} by outage and {c.dropped_loss} by loss"
        )
    relay = status.relay
    (host, port), (up_host, up_port) = status.listen, status.upstream
    lines.append(
        f"relay    {host}:{port} -> {up_host}:{up_port}, "
        f"{relay.clients} ground peer(s), {relay.unreachable_uplink} + {relay.unreachable_downlink} "
        "datagrams the network refused (up + down)"
    )
    return lines


def link(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config or args.config_before_op)
    except ConfigError as error:
        print(f"ofnav link: {error}", file=sys.stderr)
        return 2
    body: dict[str, Any] = {"op": args.op}
    if args.direction:
        body["direction"] = args.direction
    if args.op == "loss":
        body["pct"] = args.value
    elif args.op == "delay":
        body["ms"] = args.value
        if args.jitter is not None:
            body["jitter_ms"] = args.jitter
    elif args.op == "bandwidth":
        body["bps"] = args.value
    try:
        request = parse_link_request(body)
    except RequestError as error:
        print(f"ofnav link: {error}", file=sys.stderr)
        return 2
    endpoint = config.links.linkemu_control.connect
    try:
        with ControlClient(endpoint, config.zenoh, client_token(config)) as client:
            key = linkemu_control_key(Topics(config.vehicle.id))
            status = client.ask(key, request.to_json(), LinkStatus, args.timeout)
    except ControlError as error:
        print(f"ofnav link: {error} (is the system up? `ofnav up`)", file=sys.stderr)
        return 1
    for line in format_status(status):
        print(line)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav link`` to the ``ofnav`` command."""
    parser = subparsers.add_parser("link", help="cut, restore or impair the radio of the running system")
    parser.add_argument("--config", dest="config_before_op", type=Path, help=argparse.SUPPRESS)
    ops = parser.add_subparsers(dest="op", required=True)
    for op, help_text in (
        ("status", "show the radio's settings and counts"),
        ("cut", "cut the radio"),
        ("restore", "restore the radio"),
    ):
        ops.add_parser(op, help=help_text)
    ops.add_parser("loss", help="random loss").add_argument("value", type=float, metavar="PCT")
    delay = ops.add_parser("delay", help="latency")
    delay.add_argument("value", type=float, metavar="MS")
    delay.add_argument("--jitter", type=float, metavar="MS", help="jitter (standard deviation) [ms]")
    ops.add_parser("bandwidth", help="bandwidth (0: unlimited)").add_argument(
        "value", type=float, metavar="BPS"
    )
    for sub in ops.choices.values():
        sub.add_argument("--direction", choices=("uplink", "downlink"), help="one direction only")
        sub.add_argument("--config", type=Path, help="configuration file (default config/ofnav.toml)")
        sub.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the emulator")
    parser.set_defaults(func=link)
