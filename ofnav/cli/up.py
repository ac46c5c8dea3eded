"""``ofnav up``: start the real-time system: simulator, link emulator, flight software, ground station.

ofnav up [--config FILE] [--out DIR] [--test-truth-estimator]

Starts the four processes (:mod:`ofnav.launch`), waits until each reports ready and its links are up,
prints the address of the GCS web panel and the state of each link, then watches them: Ctrl-C (or
SIGTERM) stops them all; if one dies, it says which and why and stops the others. Creates the radio
signing key first if there is none (as ``ofnav keygen`` does), and the access token when something is
served beyond loopback and there is none; the panel's address is then printed with the token
(``http://host:8080/?token=...``), as the browser must open it. The processes' event logs are in
``--out`` (default ``out/up``), and so is the flight as the ground station recorded it
(``ground.tlog``, ``ground.frames``: ``ofnav replay`` plays it back).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from ofnav.cli.keygen import create_key
from ofnav.launch import START_ORDER, Launcher, LaunchError
from ofnav.launcher_faults import GroundRestarts
from protocol.faults import parse_fault_request
from protocol.runtime.config import CONTROL_LINKS, ConfigError, OfnavConfig, endpoint_host_port, load_config
from protocol.runtime.control import ControlServer, launcher_faults_key
from protocol.runtime.token import (
    control_token,
    create_token,
    panel_token,
    read_token,
    token_needed,
)
from protocol.runtime.zenoh_bus import open_session
from protocol.topics import Topics

READY_TIMEOUT_S = 60.0
LINKS_TIMEOUT_S = 20.0

#: Events worth a line on the terminal while the system runs.
_SHOWN = {"mode", "uplink_lost", "uplink_back", "link_settings", "vehicle_says", "failed", "error", "link"}


def _listening_endpoints(config: OfnavConfig) -> list[tuple[str, str]]:
    links = config.links
    endpoints = [
        ("radio (onboard)", links.radio.listen),
        ("radio (link emulator)", links.radio.relay_listen),
        ("wiring", links.wiring.listen),
        ("video", links.video.listen),
        ("truth", links.truth.listen),
        ("link emulator control", links.linkemu_control.listen),
        ("GCS control", links.gcs_control.listen),
        ("sim control", links.sim_control.listen),
        ("onboard control", links.onboard_control.listen),
        ("launcher control", links.launcher_control.listen),
    ]
    if config.onboard.test_truth_estimator:
        endpoints.append(("truth feed (test only)", links.truth_feed.listen))
    if config.mavlink.enabled:
        endpoints.append(("MAVLink endpoint", config.mavlink.listen))
    return endpoints


def ports_in_use(config: OfnavConfig) -> list[str]:
    """The listening endpoints of this machine that something holds (bound UDP ports)."""
    busy = []
    for label, endpoint in _listening_endpoints(config):
        host, port = endpoint_host_port(endpoint)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind((host, port))
            except OSError as error:
                if error.errno != 99:  # EADDRNOTAVAIL: not an address of this machine (compose)
                    busy.append(f"{label} {endpoint}")
    return busy


def wanted_links(config: OfnavConfig) -> list[tuple[str, str]]:
    wanted = [
        ("ground", "radio"),
        ("onboard", "radio"),
        ("onboard", "wiring"),
        ("sim", "wiring"),
        ("ground", "video"),
        ("ground", "truth"),
    ]
    if config.onboard.test_truth_estimator:
        wanted.append(("onboard", "truth_feed"))
    return wanted


#: Links whose changes are shown (the control links come and go with each `ofnav link`).
_VEHICLE_LINKS = {"radio", "wiring", "video", "truth", "truth_feed"}


def _show(name: str, event: dict[str, Any]) -> None:
    kind = event.get("event")
    if kind not in _SHOWN or (kind == "link" and event.get("link") not in _VEHICLE_LINKS):
        return
    t = event.get("t_us", 0) / 1e6
    if kind == "mode":
        text = f"mode {event.get('previous')} -> {event.get('mode')}"
    elif kind == "uplink_lost":
        text = f"no valid uplink since t={event.get('last_uplink_us', 0) / 1e6:.3f} s: link lost"
    elif kind == "uplink_back":
        text = "uplink back"
    elif kind == "link_settings":
        text = f"radio {event.get('op')} ({event.get('direction') or 'both directions'})"
    elif kind == "vehicle_says":
        text = f"vehicle: {event.get('text')}"
    elif kind == "link":
        text = f"link {event.get('link')} {event.get('state')}"
    else:
        text = f"{kind}: {event.get('message') or event.get('reason')}"
    print(f"  [{name:7s} {t:9.3f} s] {text}", flush=True)


def _summary(config: OfnavConfig, launcher: Launcher, links: dict) -> list[str]:
    links_cfg = config.links
    state = {key: "up" if up else "DOWN" for key, up in links.items()}
    onboard = launcher.children["onboard"].last("ready") or {}
    lines = [f"{name:8s} pid {launcher.children[name].pid:<7d} ready" for name in START_ORDER]
    lines += [
        "links (each its own Zenoh session over UDP):",
        f"  radio   ground -> {links_cfg.radio.relay_connect} (link emulator) -> "
        f"{links_cfg.radio.connect} (onboard): "
        f"ground {state[('ground', 'radio')]}, onboard {state[('onboard', 'radio')]}",
        f"  wiring  onboard -> {links_cfg.wiring.connect} (sim): {state[('onboard', 'wiring')]}",
        f"  video   ground -> {links_cfg.video.connect} (sim): {state[('ground', 'video')]}",
        f"  truth   ground -> {links_cfg.truth.connect} (sim): {state[('ground', 'truth')]}",
    ]
    if config.onboard.test_truth_estimator:
        lines.append(
            f"  truth feed (TEST ONLY) onboard -> {links_cfg.truth_feed.connect} (sim): "
            f"{state[('onboard', 'truth_feed')]}"
        )
    lines.append(f"vehicle flies on: {onboard.get('estimator')}")
    if config.onboard.test_truth_estimator:
        lines.append("  TEST ONLY: the flight software reads the simulator's truth, not vision")
    ground = launcher.children["ground"].last("ready") or {}
    panel = ground.get("gcs_panel")
    if panel:
        lines += _panel_lines(config, panel)
        if panel != ground.get("gcs_panel_configured"):
            lines.append(f"     ({ground.get('gcs_panel_configured')} was taken: the next free port is used)")
    else:
        lines.append("GCS web panel: off (ground.gcs_enabled = false)")
    lines += [
        f"     operator commands also as JSON requests on ofnav/{config.vehicle.id}/gcs/command at "
        f"{links_cfg.gcs_control.connect}; the radio: `ofnav link cut|restore|loss PCT|delay MS|status`",
        *_control_access_lines(config),
        *_mavlink_lines(ground.get("mavlink")),
        f"logs: {launcher.out_dir}/<process>.jsonl      Ctrl-C stops everything",
        f"the flight is recorded: `ofnav replay {launcher.out_dir}/ground.tlog` plays it back on the panel",
    ]
    return lines


def _panel_lines(config: OfnavConfig, panel: str) -> list[str]:
    """Where the panel is; beyond loopback, with the token in the address, as Jupyter prints its own."""
    token = panel_token(config)
    if token is None:
        return [f"GCS web panel: {panel}   (open it in a browser: fly, watch, cut the link)"]
    host, _, port = panel.removeprefix("http://").rpartition(":")
    if host in ("0.0.0.0", "::", "[::]"):
        # Every address of this machine: another device reaches it by the machine's name or address.
        host = socket.gethostname()
    return [
        f"GCS web panel: http://{host}:{port}/?token={token}",
        f"     (served on {panel}, beyond this machine: a browser needs the token, from "
        f"{config.token_path}; keep it to yourself)",
    ]


def _control_access_lines(config: OfnavConfig) -> list[str]:
    """Which control links ask for the token (those listening beyond loopback)."""
    remote = [link for link in CONTROL_LINKS if control_token(config, link) is not None]
    if not remote:
        return []
    return [
        f"     {' and '.join(f'links.{link}' for link in remote)} listen beyond loopback: each request "
        f'carries "token" from {config.token_path} (`ofnav link` and the panel send it)'
    ]


def _mavlink_lines(addresses: dict[str, str] | None) -> list[str]:
    """Where stock ground stations and MAVLink tools connect (the ground's ``ready`` event says)."""
    if not addresses:
        return ["MAVLink endpoint: off (mavlink.enabled = false)"]
    host, port = endpoint_host_port(addresses["listen"])
    lines = [
        f"MAVLink endpoint: {host}:{port}   (mavproxy.py --master=udpout:{host}:{port}, or a UDP link to it)"
    ]
    for name, label, hint in (
        ("gcs_peer", "QGroundControl", "it listens there: it just connects"),
        ("api_peer", "API clients", "MAVSDK: udpin://0.0.0.0:{port}"),
    ):
        if name in addresses:
            peer_host, peer_port = endpoint_host_port(addresses[name])
            lines.append(
                f"     sending to {label} at {peer_host}:{peer_port} ({hint.format(port=peer_port)})"
            )
    return lines


class LauncherFaultLink:
    """``ofnav up``'s own control link (``links.launcher_control``): the ground restarts asked by
    ``ofnav fault ground_restart`` and the panel, answered on the Zenoh thread that brings them (the
    restart itself runs on a thread of its own)."""

    def __init__(self, config: OfnavConfig, launcher: Launcher) -> None:
        self.restarts = GroundRestarts(launcher, lambda line: print(f"  [launcher] {line}", flush=True))
        self.session = open_session([config.links.launcher_control.listen], [], config.zenoh)
        self.server = ControlServer(
            self.session,
            launcher_faults_key(Topics(config.vehicle.id)),
            parse_fault_request,
            self.restarts.service.handle,
            lambda key, function: function(),
            token=control_token(config, "launcher_control"),
        )

    def close(self) -> None:
        """No more requests; a restart under way ends first (its worker ends after the processes are
        stopped: :meth:`GroundRestarts.close`)."""
        with contextlib.suppress(zenoh.ZError):
            self.session.close()
        self.restarts.wait(10.0)


def up(config_path: Path | None, out_dir: Path, test_truth_estimator: bool) -> int:
    env: dict[str, str] = {}
    if test_truth_estimator:
        env["OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR"] = "true"
    try:
        config = load_config(config_path, {**os.environ, **env})
        try:
            config.signing_key()
        except ConfigError:
            if config.key_path.exists():
                raise
            create_key(config.key_path)
            print(f"ofnav: no radio signing key yet: created {config.key_path} (ofnav keygen)")
            config.signing_key()
        if token_needed(config) and not config.token_path.exists():
            create_token(config.token_path)
            print(f"ofnav: served beyond loopback, no access token yet: created {config.token_path}")
        if token_needed(config):
            read_token(config.token_path)  # a token file that cannot be read stops here, with the reason
    except ConfigError as error:
        print(f"ofnav up: {error}", file=sys.stderr)
        return 2
    busy = ports_in_use(config)
    if busy:
        print(f"ofnav up: ports already in use (another `ofnav up`?): {', '.join(busy)}", file=sys.stderr)
        return 1
    stop_requested = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop_requested
        stop_requested = True

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    launcher = Launcher(out_dir, config_path, env, on_event=lambda name, e: None)
    status = 0
    fault_link: LauncherFaultLink | None = None
    try:
        print(f"ofnav up: starting {', '.join(START_ORDER)} (config {config.path})", flush=True)
        launcher.start()
        launcher.wait_ready(READY_TIMEOUT_S)
        links = launcher.wait_links(wanted_links(config), LINKS_TIMEOUT_S)
        fault_link = LauncherFaultLink(config, launcher)
        for line in _summary(config, launcher, links):
            print(line, flush=True)
        print("faults: `ofnav fault KIND [--duration S] [--magnitude X]`, `ofnav fault status`", flush=True)
        launcher.on_event = _show
        while not stop_requested:
            dead = launcher.first_dead()
            if dead is not None:
                print(f"ofnav up: {dead.why()}; stopping the others", file=sys.stderr, flush=True)
                status = 1
                break
            time.sleep(0.2)
    except LaunchError as error:
        print(f"ofnav up: {error}; stopping the others", file=sys.stderr, flush=True)
        status = 1
    finally:
        launcher.on_event = None
        if fault_link is not None:
            fault_link.close()
        statuses = launcher.stop()
        if fault_link is not None:
            fault_link.restarts.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    summary = ", ".join(f"{name} {code}" for name, code in statuses.items())
    busy = ports_in_use(config)
    ports = "ports released" if not busy else f"STILL BOUND: {', '.join(busy)}"
    print(f"ofnav up: stopped ({summary}; exit statuses), {ports}", flush=True)
    return status


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav up`` to the ``ofnav`` command."""
    parser = subparsers.add_parser(
        "up", help="start the real-time system: simulator, link emulator, flight software, ground station"
    )
    parser.add_argument("--config", type=Path, help="configuration file (default config/ofnav.toml)")
    parser.add_argument("--out", type=Path, default=Path("out/up"), help="where the process logs go")
    parser.add_argument(
        "--test-truth-estimator",
        action="store_true",
        help="TEST ONLY: let the flight software fly on the simulator's truth instead of vision",
    )
    parser.set_defaults(func=lambda args: up(args.config, args.out, args.test_truth_estimator))
