"""``ofnav replay``: a recorded flight on the GCS panel, with play / pause / speed / seek.

ofnav replay FLIGHT.tlog [--frames FILE] [--speed X] [--start S] [--paused] [--config FILE]
ofnav replay FLIGHT.tlog --summary

Plays a tlog that ``ofnav run`` (``flight.tlog``) or ``ofnav up`` (``out/up/ground.tlog``) wrote, with
the frames file beside it (``flight.frames``, ``ground.frames``), into a ground station whose panel
is served where the configuration's ``ground.gcs_host`` and ``ground.gcs_port`` say (the next free
port when that one is taken): the camera view with the recorded flow, the plots, the 3D scene, the
status, as they were in flight (:mod:`ofnav.replay`). Nothing is sent to any vehicle. ``--summary``
says what the recording holds, decodes every record and exits. A tlog that cannot be read says why;
what cannot be read of one is skipped and counted. Ctrl-C (or SIGTERM) stops.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

from ground.gcs.panel import GcsPanel, PanelConfig
from ground.mavlink_endpoint import EndpointSettings, MavlinkEndpoint
from ofnav.replay import (
    Recording,
    Replay,
    ReplayError,
    ReplayPlayer,
    check_recording,
    check_speed,
    load_recording,
)
from protocol.runtime.config import ConfigError, OfnavConfig, load_config
from protocol.runtime.realtime import Inbox
from protocol.runtime.token import panel_token


def _fail(message: str, status: int = 2) -> int:
    print(f"ofnav replay: {message}", file=sys.stderr)
    return status


def replay(
    tlog: Path,
    frames: Path | None,
    speed: float,
    start_s: float,
    paused: bool,
    config_path: Path | None,
    summary: bool,
) -> int:
    try:
        config = load_config(config_path, os.environ)
        check_speed(speed)
    except (ConfigError, ValueError) as error:
        return _fail(str(error))
    try:
        recording = load_recording(tlog, frames, default_system_id=config.vehicle.system_id)
    except ReplayError as error:
        return _fail(str(error))
    for line in recording.summary.lines():
        print(line, flush=True)
    if summary:
        for line in check_recording(recording).lines():
            print(line)
        return 0
    duration_s = recording.duration_us / 1e6
    if not 0.0 <= start_s <= duration_s:
        return _fail(f"--start {start_s:g} s is outside the recording (0 to {duration_s:.1f} s)")
    return _serve(recording, config, speed, start_s, paused)


def _serve(recording: Recording, config: OfnavConfig, speed: float, start_s: float, paused: bool) -> int:
    try:
        token = panel_token(config)  # beyond loopback the replay's panel asks for it too
    except ConfigError as error:
        return _fail(str(error))
    inbox = Inbox()
    endpoint = None
    if config.mavlink.enabled:
        # The same endpoint as the live ground station's, so a stock station replays the flight too;
        # what its clients send goes nowhere (a replay has no vehicle to command).
        settings = EndpointSettings.from_config(config.mavlink, recording.vehicle_system_id)
        try:
            endpoint = MavlinkEndpoint(settings, inbox, lambda message: None, on_event=_log_endpoint)
        except OSError as error:
            return _fail(
                f"mavlink.listen: cannot serve the MAVLink endpoint on {config.mavlink.listen}: {error}", 1
            )
    player = ReplayPlayer(Replay(recording, sink=endpoint), speed=speed, playing=not paused, inbox=inbox)
    if start_s > 0:
        player.seek(start_s)
        player.step()
    panel = GcsPanel(
        PanelConfig(host=config.ground.gcs_host, port=config.ground.gcs_port, token=token),
        player.feed,
        player.replay.camera,
        on_event=lambda event, **fields: print(f"  [panel] {event} {fields}", file=sys.stderr),
        replay=player,
    )
    try:
        address = panel.start()
    except OSError as error:
        if endpoint is not None:
            endpoint.stop()
        return _fail(f"ground.gcs_host/gcs_port: cannot serve the GCS panel: {error}", 1)
    stop = threading.Event()
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, frame: stop.set()) for s in signals}
    if endpoint is not None:
        endpoint.start()
        peers = [a for name, a in config.mavlink.addresses().items() if name != "listen"]
        print(
            f"ofnav replay: MAVLink endpoint at {endpoint.endpoint}, sending to {', '.join(peers)}",
            flush=True,
        )
    player.start()
    shown = address if token is None else f"{address}/?token={token}"
    print(f"ofnav replay: GCS panel at {shown}   (Ctrl-C stops)", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        player.stop()
        panel.stop()
        if endpoint is not None:
            endpoint.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    print("ofnav replay: stopped", flush=True)
    return 0


def _log_endpoint(event: str, **fields: object) -> None:
    print(f"  [mavlink] {event} {fields}", file=sys.stderr, flush=True)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav replay`` to the ``ofnav`` command."""
    parser = subparsers.add_parser(
        "replay", help="replay a recorded flight (a tlog and its frames) on the GCS panel"
    )
    parser.add_argument("tlog", type=Path, help="the flight's tlog (flight.tlog, out/up/ground.tlog)")
    parser.add_argument("--frames", type=Path, help="its frames file (default: the .frames beside it)")
    parser.add_argument("--speed", type=float, default=1.0, help="recorded seconds per second (default 1)")
    parser.add_argument("--start", type=float, default=0.0, help="start this many seconds into the flight")
    parser.add_argument("--paused", action="store_true", help="start paused")
    parser.add_argument("--config", type=Path, help="configuration file (default config/ofnav.toml)")
    parser.add_argument(
        "--summary", action="store_true", help="say what the recording holds, decode it all, and exit"
    )
    parser.set_defaults(
        func=lambda args: replay(
            args.tlog, args.frames, args.speed, args.start, args.paused, args.config, args.summary
        )
    )
