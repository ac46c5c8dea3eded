"""The configuration of the real-time system: one TOML file for every process, overridable by environment.

The file (default ``config/ofnav.toml`` at the repository root, or the path in ``OFNAV_CONFIG``) holds the
endpoints of each link, the vehicle id, the rates, the signing key file and the settings of each
process. Any key can be overridden by an environment variable named ``OFNAV_`` followed by the key's
path in capitals with dots as underscores (``links.wiring.listen`` -> ``OFNAV_LINKS_WIRING_LISTEN``),
which is how compose configures the containers. An environment value is read as a TOML value when it
is one (``true``, ``25.0``, ``"text"``) and as text otherwise.

Every value is checked when loaded; a bad one raises :class:`ConfigError` naming the key, where it
came from (the file or the variable) and the reason. So does an unknown key in the file, and an
unknown ``OFNAV_*`` variable whose name starts like a section (a mistyped override would otherwise be
ignored without a word).
"""

from __future__ import annotations

import ipaddress
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, get_type_hints

from protocol.geometry.geodesy import SIMULATED_SITE

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

#: The repository's configuration folder (``config/`` next to the packages).
CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
DEFAULT_CONFIG_PATH = CONFIG_DIR / "ofnav.toml"
ENV_PREFIX = "OFNAV_"
#: Environment variables of the ``OFNAV_`` family that are not configuration keys.
ENV_RESERVED = frozenset({"OFNAV_CONFIG"})
SIGNING_KEY_BYTES = 32

_ENDPOINT = re.compile(r"^udp/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})$")


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the key, its source and the reason."""


# --- checks: each returns None when the value is fine, else the reason -----------------------------


def _positive(value: float) -> str | None:
    return None if math.isfinite(value) and value > 0 else "must be a positive number"


def _non_negative(value: float) -> str | None:
    return None if math.isfinite(value) and value >= 0 else "must be a number >= 0"


def _percent(value: float) -> str | None:
    return None if 0.0 <= value <= 100.0 else "must be a percentage in [0, 100]"


def _at_least(minimum: float) -> Callable[[float], str | None]:
    def check(value: float) -> str | None:
        return None if math.isfinite(value) and value >= minimum else f"must be >= {minimum:g}"

    return check


def _port(value: int) -> str | None:
    return None if 1 <= value <= 65535 else "must be a port number in [1, 65535]"


def _endpoint(value: str) -> str | None:
    match = _ENDPOINT.match(value)
    if match is None:
        return "must be a UDP endpoint 'udp/<host>:<port>' (e.g. 'udp/127.0.0.1:7447')"
    return _port(int(match["port"]))


def _endpoint_or_off(value: str) -> str | None:
    return None if value == "" else _endpoint(value)


def _vehicle_id(value: str) -> str | None:
    ok = re.fullmatch(r"[A-Za-z0-9_-]{1,32}", value)
    return None if ok else "must be 1-32 letters, digits, '-' or '_' (it is part of every topic name)"


def _mavlink_id(value: int) -> str | None:
    return None if 1 <= value <= 254 else "must be a MAVLink system id in [1, 254] (255 is the GCS)"


def _not_empty(value: str) -> str | None:
    return None if value.strip() else "must not be empty"


def _check(check: Callable[[Any], str | None], default: Any = None, **kwargs: Any) -> Any:
    return field(default=default, metadata={"check": check}, **kwargs)


# --- the sections -----------------------------------------------------------------------------------


def _origin_latitude(value: float) -> str | None:
    ok = math.isfinite(value) and abs(value) <= 89.0
    return None if ok else "must be a latitude in degrees within [-89, 89] (the local map needs a pole away)"


def _longitude(value: float) -> str | None:
    return (
        None
        if math.isfinite(value) and abs(value) <= 180.0
        else "must be a longitude in degrees in [-180, 180]"
    )


def _finite(value: float) -> str | None:
    return None if math.isfinite(value) else "must be a finite number"


@dataclass(frozen=True)
class VehicleSection:
    """Attributes:
    id: the topic prefix, ``ofnav/<id>/...``.
    system_id: the vehicle's MAVLink system id (the ground station is 255).
    origin_lat_deg, origin_lon_deg, origin_alt_m: where the local frame's origin (the take-off point
        on the ground) is on the Earth: latitude and longitude [deg, WGS-84] and altitude above mean
        sea level [m]. The vehicle reports its vision estimate converted through it
        (GLOBAL_POSITION_INT, HOME_POSITION, GPS_GLOBAL_ORIGIN) and converts global targets back; it
        never reads a GPS. The default is the simulator's site (``sim.sensors``), so that its GPS and
        the vehicle agree.
    """

    id: str = _check(_vehicle_id, "1")
    system_id: int = _check(_mavlink_id, 1)
    origin_lat_deg: float = _check(_origin_latitude, SIMULATED_SITE.lat_deg)
    origin_lon_deg: float = _check(_longitude, SIMULATED_SITE.lon_deg)
    origin_alt_m: float = _check(_finite, SIMULATED_SITE.alt_msl_m)


@dataclass(frozen=True)
class RadioSection:
    """Attributes:
    key_file: the 32-byte MAVLink signing key, as 64 hex digits (``ofnav keygen`` writes it); a
        relative path is relative to the configuration file's folder.
    """

    key_file: str = _check(_not_empty, "radio.key")


@dataclass(frozen=True)
class LinkEndpoints:
    """One link's Zenoh endpoints: where the listening side binds, and where the other side connects
    (the same address on one machine; a container's name under compose)."""

    listen: str = _check(_endpoint, "udp/127.0.0.1:7447")
    connect: str = _check(_endpoint, "udp/127.0.0.1:7447")


@dataclass(frozen=True)
class RadioEndpoints:
    """The radio: the onboard listens (``listen``); the link emulator connects to it (``connect``) and
    relays for the ground, which connects to ``relay_connect`` where the emulator listens
    (``relay_listen``)."""

    listen: str = _check(_endpoint, "udp/127.0.0.1:7447")
    connect: str = _check(_endpoint, "udp/127.0.0.1:7447")
    relay_listen: str = _check(_endpoint, "udp/127.0.0.1:7446")
    relay_connect: str = _check(_endpoint, "udp/127.0.0.1:7446")


def _local(port: int) -> LinkEndpoints:
    return LinkEndpoints(f"udp/127.0.0.1:{port}", f"udp/127.0.0.1:{port}")


@dataclass(frozen=True)
class ControlEndpoints(LinkEndpoints):
    """A control link's endpoints. Whoever reaches a control link commands the vehicle or its radio, so
    ``listen`` is loopback unless ``allow_remote`` says otherwise; beyond loopback every request must
    carry the access token (``access.token_file``, :mod:`protocol.runtime.token`).

    Attributes:
        allow_remote: accept an address other than loopback for ``listen``.
    """

    allow_remote: bool = False


#: The control links (:class:`LinksSection`); beyond loopback their servers ask for the access token.
CONTROL_LINKS = ("gcs_control", "linkemu_control", "sim_control", "onboard_control", "launcher_control")


def _control(port: int) -> ControlEndpoints:
    return ControlEndpoints(f"udp/127.0.0.1:{port}", f"udp/127.0.0.1:{port}")


@dataclass(frozen=True)
class LinksSection:
    """Every link of docs/architecture.md section 4 as its own Zenoh session, plus the control links: the
    link emulator's, the ground's, and the fault links of the simulator, the flight software and the
    launcher (``ofnav up``)."""

    radio: RadioEndpoints = field(default_factory=RadioEndpoints)
    wiring: LinkEndpoints = field(default_factory=lambda: _local(7448))
    video: LinkEndpoints = field(default_factory=lambda: _local(7449))
    truth: LinkEndpoints = field(default_factory=lambda: _local(7450))
    truth_feed: LinkEndpoints = field(default_factory=lambda: _local(7451))
    linkemu_control: ControlEndpoints = field(default_factory=lambda: _control(7452))
    gcs_control: ControlEndpoints = field(default_factory=lambda: _control(7453))
    sim_control: ControlEndpoints = field(default_factory=lambda: _control(7454))
    onboard_control: ControlEndpoints = field(default_factory=lambda: _control(7455))
    launcher_control: ControlEndpoints = field(default_factory=lambda: _control(7456))


@dataclass(frozen=True)
class ZenohSection:
    """Session settings, the same for every link (see :mod:`protocol.runtime.zenoh_bus` for why these values).

    Attributes:
        lease_ms: a session with no traffic at all for this long is closed [ms].
        keep_alive_per_lease: keep-alive messages sent per lease period.
        open_timeout_ms: a session handshake that got no answer gives up after this long [ms].
        retry_period_init_ms, retry_period_max_ms, retry_period_increase_factor: the connecting side
            retries every ``init`` ms, multiplied by the factor after each failure up to ``max``.
    """

    lease_ms: int = _check(_at_least(1000), 10_000)
    keep_alive_per_lease: int = _check(_at_least(1), 4)
    open_timeout_ms: int = _check(_at_least(100), 1000)
    retry_period_init_ms: int = _check(_at_least(10), 250)
    retry_period_max_ms: int = _check(_at_least(10), 1000)
    retry_period_increase_factor: float = _check(_at_least(1.0), 2.0)


@dataclass(frozen=True)
class RatesSection:
    """Task rates [Hz] (docs/architecture.md section 5)."""

    physics: float = _check(_at_least(500.0), 500.0)
    imu: float = _check(_positive, 50.0)
    baro: float = _check(_positive, 50.0)
    gps: float = _check(_positive, 4.0)
    camera: float = _check(_positive, 25.0)
    truth: float = _check(_positive, 50.0)
    control: float = _check(_positive, 50.0)
    telemetry: float = _check(_positive, 10.0)
    heartbeat: float = _check(_at_least(1.0), 1.0)
    gcs_heartbeat: float = _check(_at_least(1.0), 2.0)


#: Where the real-time simulator renders the camera (``sim.camera_render``).
CAMERA_RENDER_MODES = ("thread", "process", "physics")


def _camera_render(value: str) -> str | None:
    if value in CAMERA_RENDER_MODES:
        return None
    return (
        "must be 'thread' (a render thread of the simulator), 'process' (a child process) or "
        "'physics' (on the physics thread, which then waits for each frame)"
    )


def _fifo_priority(value: int) -> str | None:
    ok = 0 <= value <= 99
    return None if ok else "must be 0 (the normal scheduler) or a SCHED_FIFO priority in [1, 99]"


@dataclass(frozen=True)
class SimSection:
    """Attributes:
    seed: seeds the simulator's random processes.
    ground: the ground texture (``sim.world.make_ground``).
    camera: render and send the camera frames.
    camera_render: where the frames are rendered, off the physics step or on it: ``thread`` (a
        thread of the simulator, ``sim.render_worker.RenderThread``), ``process`` (a child process,
        ``sim.render_worker.RenderWorker``) or ``physics`` (on the runner's thread, between physics
        steps: a frame that takes longer than the 2 ms physics period delays the steps and sensor
        samples after it). The frames are the same whichever.
    video_latency_ms: the camera pipeline's latency before a frame leaves the video receiver [ms].
    fifo_priority: 0, the normal scheduler; 1-99, ask for the real-time scheduler (``SCHED_FIFO``) at
        this priority for every thread of the simulator (and its render child), so that the other
        work of the machine cannot make the physics late. It needs the privilege (root or
        ``CAP_SYS_NICE``); without it the simulator says so in its log and runs as usual.
    """

    seed: int = _check(_at_least(0), 1)
    ground: str = _check(_not_empty, "grass")
    camera: bool = True
    camera_render: str = _check(_camera_render, "thread")
    video_latency_ms: float = _check(_non_negative, 40.0)
    fifo_priority: int = _check(_fifo_priority, 0)


@dataclass(frozen=True)
class OnboardSection:
    """Attributes:
    test_truth_estimator: TEST ONLY. Fly on the simulator's truth (``onboard.testing.truth_estimator``)
        instead of the vision estimator; the simulator then offers its truth feed to the onboard.
    parameters_file: where the vehicle keeps the parameters set over MAVLink (PARAM_SET) across
        restarts, one ``NAME VALUE`` line each (the format MAVProxy's ``param load`` reads); a
        relative path is relative to the configuration file's folder.
    """

    test_truth_estimator: bool = False
    parameters_file: str = _check(_not_empty, "parameters.parm")


@dataclass(frozen=True)
class GroundSection:
    """Attributes:
    gcs_enabled: serve the GCS web panel (off: the ground station runs without it).
    gcs_host, gcs_port: where the GCS web panel is served (when the port is taken, the next free
        one is used and the ground logs the address it really serves).
    gcs_allow_remote: accept a ``gcs_host`` other than loopback (``0.0.0.0``: every address of the
        machine). Whoever opens the panel flies the vehicle, so beyond loopback it asks for the
        access token (``access.token_file``): ``ofnav up`` prints the address with it.
    command_retries: times an unacknowledged command is sent again (the radio is UDP: best effort).
    command_retry_s: wait for the COMMAND_ACK before sending again [s].
    synthetic_flow: BENCHMARK ONLY. Send an OFNAV_FLOW_FIELD with every vector flagged invalid on
        every frame that closes a 100 ms flow interval, so that the flow path can be timed before the
        optic flow exists.
    """

    gcs_enabled: bool = True
    gcs_host: str = _check(_not_empty, "127.0.0.1")
    gcs_port: int = _check(_port, 8080)
    gcs_allow_remote: bool = False
    command_retries: int = _check(_at_least(0), 2)
    command_retry_s: float = _check(_positive, 0.7)
    synthetic_flow: bool = False


def parse_networks(text: str) -> tuple[ipaddress.IPv4Network | ipaddress.IPv6Network, ...]:
    """The comma-separated addresses and networks in ``text`` (host bits allowed: ``10.0.0.7/24`` is
    10.0.0.0/24); ValueError naming the one that is neither."""
    networks = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        try:
            networks.append(ipaddress.ip_network(item, strict=False))
        except ValueError:
            raise ValueError(
                f"{item!r} is not an IP address or network (e.g. 192.168.1.20, 10.0.0.0/24)"
            ) from None
    return tuple(networks)


def _networks_reason(text: str) -> str | None:
    try:
        parse_networks(text)
    except ValueError as error:
        return f"must be comma-separated IP addresses or networks: {error}"
    return None


@dataclass(frozen=True)
class MavlinkSection:
    """The ground's plain MAVLink 2 endpoint for stock ground stations and MAVLink tools
    (QGroundControl, MAVProxy, MAVSDK, pymavlink), next to the signed radio, as PX4 SITL serves one.

    One UDP socket, bound to ``listen``: the vehicle's messages go from it to the two peers and to
    every client that wrote to it; what a client sends to the vehicle is re-signed by the ground and
    sent over the radio (:mod:`ground.mavlink_endpoint`). The endpoint itself is unsigned and
    unauthenticated, as a stock station expects: whoever reaches it flies the vehicle. Hence
    loopback only, unless ``allow_remote`` says otherwise.

    Attributes:
        enabled: serve the endpoint.
        listen: where the ground listens for clients that write first (MAVProxy's
            ``--master=udpout:127.0.0.1:14580``, a QGroundControl UDP link to a server), and the
            address the vehicle's messages are sent from.
        gcs_peer: sent to without being asked, where QGroundControl listens (14550); "" for none.
        api_peer: likewise where MAVSDK-style API clients listen (14540); "" for none.
        allow_remote: accept addresses other than loopback for ``listen`` and the peers. The risk:
            anyone who can send a datagram to the endpoint can arm and fly the vehicle, and the
            ground signs what they send with the radio's key; turn it on only on a network of your
            own (a container's, behind a port published on the host's loopback, as compose does).
        client_max_rate_hz: datagrams per second one client may send, with a burst of one second's
            worth; the rest are counted as flooded and dropped unread [Hz].
        client_timeout_s: a client silent this long is forgotten, with the MAVLink identities it
            was seen with (a peer stays, its identities go) [s].
        max_clients: clients at once besides the peers; a new address beyond them is refused and
            counted until one is forgotten.
        allowed_clients: the addresses, besides loopback and the peers, whose datagrams are read:
            comma-separated IP addresses or networks (``"192.168.1.20, 10.0.0.0/24"``); a datagram
            from any other address is counted and dropped unanswered. "" for none: with
            ``allow_remote`` the endpoint then answers loopback and the peers alone.
    """

    enabled: bool = True
    listen: str = _check(_endpoint, "udp/127.0.0.1:14580")
    gcs_peer: str = _check(_endpoint_or_off, "udp/127.0.0.1:14550")
    api_peer: str = _check(_endpoint_or_off, "udp/127.0.0.1:14540")
    allow_remote: bool = False
    client_max_rate_hz: float = _check(_at_least(10.0), 200.0)
    client_timeout_s: float = _check(_positive, 10.0)
    max_clients: int = _check(_at_least(1), 16)
    allowed_clients: str = _check(_networks_reason, "")

    def networks(self) -> tuple[ipaddress.IPv4Network | ipaddress.IPv6Network, ...]:
        """``allowed_clients`` as networks (an address is a network of one)."""
        return parse_networks(self.allowed_clients)

    def addresses(self) -> dict[str, str]:
        """The endpoint's addresses in use by name (``listen``, ``gcs_peer``, ``api_peer``)."""
        named = {"listen": self.listen, "gcs_peer": self.gcs_peer, "api_peer": self.api_peer}
        return {name: endpoint for name, endpoint in named.items() if endpoint}


@dataclass(frozen=True)
class AccessSection:
    """Attributes:
    token_file: the access token the GCS panel and the control links ask for when they are served
        beyond loopback (``ground.gcs_allow_remote``, ``links.*_control.allow_remote``): 32 random
        bytes as 64 hex digits, readable by its owner only (``ofnav keygen`` and ``ofnav up`` write
        it); a relative path is relative to the configuration file's folder. On loopback alone
        nothing asks for it (whoever can reach loopback is on this machine already).
    """

    token_file: str = _check(_not_empty, "access.token")


@dataclass(frozen=True)
class DirectionSection:
    """The link emulator's initial impairment of one direction
    (``protocol.runtime.link_requests.LinkSettings``); ``bandwidth_bps`` 0 means unlimited."""

    cut: bool = False
    loss_pct: float = _check(_percent, 0.0)
    latency_ms: float = _check(_non_negative, 0.0)
    jitter_ms: float = _check(_non_negative, 0.0)
    bandwidth_bps: float = _check(_non_negative, 0.0)


@dataclass(frozen=True)
class LinkemuSection:
    """Attributes:
    seed: seeds the random loss and jitter.
    drop_log_period_s: the drops are logged as counts per direction over this period [s].
    max_clients: ground-side peers relayed at once (each gets its own upstream socket).
    client_idle_s: a ground-side peer silent for this long is forgotten [s].
    """

    seed: int = _check(_at_least(0), 1)
    drop_log_period_s: float = _check(_positive, 1.0)
    max_clients: int = _check(_at_least(1), 16)
    client_idle_s: float = _check(_positive, 30.0)
    uplink: DirectionSection = field(default_factory=DirectionSection)
    downlink: DirectionSection = field(default_factory=DirectionSection)


@dataclass(frozen=True)
class RealtimeSection:
    """Attributes:
    late_message_ms: a message handled this long after it was published counts as late [ms].
    status_period_s: each process logs its status this often [s].
    latency_probes: attach the publication time to every message (17 bytes) so that receivers
        measure the latency of each path.
    """

    late_message_ms: float = _check(_positive, 20.0)
    status_period_s: float = _check(_positive, 1.0)
    latency_probes: bool = True


@dataclass(frozen=True)
class OfnavConfig:
    """The whole configuration. ``path`` is the file it was read from (None: defaults only)."""

    vehicle: VehicleSection = field(default_factory=VehicleSection)
    radio: RadioSection = field(default_factory=RadioSection)
    access: AccessSection = field(default_factory=AccessSection)
    links: LinksSection = field(default_factory=LinksSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    rates: RatesSection = field(default_factory=RatesSection)
    sim: SimSection = field(default_factory=SimSection)
    onboard: OnboardSection = field(default_factory=OnboardSection)
    ground: GroundSection = field(default_factory=GroundSection)
    mavlink: MavlinkSection = field(default_factory=MavlinkSection)
    linkemu: LinkemuSection = field(default_factory=LinkemuSection)
    realtime: RealtimeSection = field(default_factory=RealtimeSection)
    path: Path | None = field(default=None, compare=False)

    @property
    def folder(self) -> Path:
        """The folder relative paths are resolved against."""
        return self.path.parent if self.path is not None else CONFIG_DIR

    @property
    def key_path(self) -> Path:
        return self._beside(self.radio.key_file)

    @property
    def token_path(self) -> Path:
        """The access token's file (``access.token_file``)."""
        return self._beside(self.access.token_file)

    @property
    def parameters_path(self) -> Path:
        """The onboard's parameter file (``onboard.parameters_file``)."""
        return self._beside(self.onboard.parameters_file)

    def _beside(self, name: str) -> Path:
        path = Path(name).expanduser()
        return path if path.is_absolute() else self.folder / path

    def signing_key(self) -> bytes:
        """The radio's signing key; ConfigError saying what to do when it is missing or malformed."""
        return read_signing_key(self.key_path)


def read_signing_key(path: Path) -> bytes:
    """The 32-byte key in ``path`` (64 hex digits); ConfigError naming ``radio.key_file`` otherwise."""
    return read_secret(path, "radio.key_file", "the radio signing key", "`ofnav keygen --force`")


def read_secret(path: Path, setting: str, what: str, remake: str) -> bytes:
    """The 32 bytes written as 64 hex digits in ``path``; ConfigError naming ``setting`` and saying how
    to make ``what`` (``ofnav keygen``) or make it again (``remake``) otherwise."""
    try:
        text = path.read_text().strip()
    except FileNotFoundError:
        raise ConfigError(f"{setting}: {path} does not exist; create {what} with `ofnav keygen`") from None
    except OSError as error:
        raise ConfigError(f"{setting}: cannot read {path}: {error.strerror}") from None
    except UnicodeDecodeError:
        text = ""  # not hex digits either: said below
    if not re.fullmatch(r"[0-9A-Fa-f]{64}", text):
        raise ConfigError(
            f"{setting}: {path} must hold {SIGNING_KEY_BYTES} bytes as 64 hex digits; make a new one with "
            f"{remake}"
        )
    return bytes.fromhex(text)


def write_signing_key(path: Path, key: bytes) -> None:
    """Write ``key`` as hex, readable by the owner only."""
    if len(key) != SIGNING_KEY_BYTES:
        raise ValueError(f"a signing key has {SIGNING_KEY_BYTES} bytes, got {len(key)}")
    write_secret(path, key)


def write_secret(path: Path, secret: bytes) -> None:
    """Write ``secret`` as hex, readable by the owner only (its folder made if need be)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w") as handle:
        handle.write(secret.hex() + "\n")


def endpoint_host_port(endpoint: str) -> tuple[str, int]:
    """The host and port of a ``udp/<host>:<port>`` endpoint (brackets of an IPv6 host removed)."""
    match = _ENDPOINT.match(endpoint)
    if match is None:
        raise ValueError(f"not a UDP endpoint: {endpoint!r}")
    return match["host"].strip("[]"), int(match["port"])


# --- loading ----------------------------------------------------------------------------------------


def _env_name(path: str) -> str:
    return ENV_PREFIX + path.replace(".", "_").replace("-", "_").upper()


def _keys(cls: type, prefix: str = "") -> dict[str, tuple[type, Any]]:
    """Every leaf key of a section class: path -> (type, check)."""
    out: dict[str, tuple[type, Any]] = {}
    hints = get_type_hints(cls)
    for f in fields(cls):
        if f.name == "path":
            continue
        kind = hints[f.name]
        path = f"{prefix}{f.name}"
        if isinstance(kind, type) and is_dataclass(kind):
            out.update(_keys(kind, path + "."))
        else:
            out[path] = (kind, f.metadata.get("check"))
    return out


_INT64 = (-(2**63), 2**63 - 1)


def _convert(kind: type, value: Any) -> Any:
    """``value`` as ``kind`` (an int is a fine float; a bool is not a number); TypeError otherwise."""
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise TypeError("must be true or false")
    if kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if not _INT64[0] <= value <= _INT64[1]:  # TOML's integers; Python reads any
                raise TypeError("must be a whole number of 64 bits")
            return value
        raise TypeError("must be a whole number")
    if kind is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:  # an integer of more than 308 digits
                raise TypeError("must be a number a float can hold") from None
        raise TypeError("must be a number")
    if kind is str:
        if isinstance(value, str):
            return value
        raise TypeError("must be text (a quoted string)")
    raise TypeError(f"unsupported type {kind}")


def _parse_env_value(raw: str, kind: type) -> Any:
    if kind is str and not raw.startswith(('"', "'")):
        return raw  # OFNAV_VEHICLE_ID=7 is the text "7"
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except (ValueError, RecursionError):  # not TOML (or an integer longer than Python reads): text
        return raw


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, path + "."))
        else:
            out[path] = value
    return out


_Section = TypeVar("_Section", bound="DataclassInstance")


def _build(default: _Section, values: Mapping[str, Any], prefix: str = "") -> _Section:
    """``default`` (a section instance) with the ``values`` under ``prefix`` applied, recursively, so
    that a section keeps its own defaults (each link its own port) where nothing overrides them."""
    changes: dict[str, Any] = {}
    for f in fields(default):
        if f.name == "path":
            continue
        path = f"{prefix}{f.name}"
        current = getattr(default, f.name)
        if is_dataclass(current) and not isinstance(current, type):
            changes[f.name] = _build(current, values, path + ".")
        elif path in values:
            changes[f.name] = values[path]
    return replace(default, **changes)


def load_config(
    path: Path | str | None = None, environ: Mapping[str, str] | None = None, *, use_file: bool = True
) -> OfnavConfig:
    """Read the configuration file and apply the environment's overrides.

    Args:
        path: the TOML file; default ``$OFNAV_CONFIG`` or ``config/ofnav.toml``.
        environ: the environment (default ``os.environ``).
        use_file: False to start from the defaults alone (tests).

    Raises:
        ConfigError: the file is missing or not TOML, or a key is unknown or has a bad value.
    """
    env = os.environ if environ is None else environ
    file_path: Path | None = None
    if use_file:
        file_path = Path(path or env.get("OFNAV_CONFIG") or DEFAULT_CONFIG_PATH).expanduser().resolve()
    schema = _keys(OfnavConfig)
    raw: dict[str, tuple[Any, str]] = {}
    if file_path is not None:
        try:
            table = tomllib.loads(file_path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"configuration file {file_path} does not exist") from None
        except OSError as error:
            raise ConfigError(f"configuration file {file_path}: cannot read: {error.strerror}") from None
        except ValueError as error:  # not UTF-8, not TOML, or an integer longer than Python reads
            raise ConfigError(f"{file_path}: not valid TOML: {error}") from None
        except RecursionError:
            raise ConfigError(f"{file_path}: not valid TOML: nested deeper than the parser goes") from None
        for key, value in _flatten(table).items():
            if key not in schema:
                raise ConfigError(f"{file_path}: {key}: unknown key{_suggest(key, schema)}")
            raw[key] = (value, f"{file_path.name}: {key}")
    sections = {name.split(".")[0] for name in schema}
    env_names = {_env_name(key): key for key in schema}
    for name, text in env.items():
        if not name.startswith(ENV_PREFIX) or name in ENV_RESERVED:
            continue
        env_key = env_names.get(name)
        if env_key is None:
            section = name[len(ENV_PREFIX) :].split("_")[0].lower()
            if section in sections:
                raise ConfigError(f"environment {name}: no such setting{_suggest_env(name, env_names)}")
            continue
        raw[env_key] = (_parse_env_value(text, schema[env_key][0]), f"environment {name} ({env_key})")
    values: dict[str, Any] = {}
    for key, (value, source) in raw.items():
        kind, check = schema[key]
        try:
            converted = _convert(kind, value)
        except TypeError as error:
            raise ConfigError(f"{source} = {value!r}: {error}") from None
        reason = check(converted) if check is not None else None
        if reason is not None:
            raise ConfigError(f"{source} = {value!r}: {reason}")
        values[key] = converted
    config = _build(OfnavConfig(), values)
    _check_consistency(config)
    return replace(config, path=file_path)


def _check_consistency(config: OfnavConfig) -> None:
    z = config.zenoh
    if z.retry_period_max_ms < z.retry_period_init_ms:
        raise ConfigError(
            f"zenoh.retry_period_max_ms = {z.retry_period_max_ms}: must be >= zenoh.retry_period_init_ms "
            f"({z.retry_period_init_ms})"
        )
    if z.lease_ms / z.keep_alive_per_lease < 100:
        raise ConfigError(
            f"zenoh.keep_alive_per_lease = {z.keep_alive_per_lease}: more than one keep-alive per 100 ms "
            f"of the {z.lease_ms} ms lease"
        )
    m = config.mavlink
    if m.enabled and not m.allow_remote:
        for name, endpoint in m.addresses().items():
            if not is_loopback(endpoint_host_port(endpoint)[0]):
                raise ConfigError(
                    f"mavlink.{name} = {endpoint!r}: not a loopback address; whoever reaches the MAVLink "
                    f"endpoint can fly the vehicle: set mavlink.allow_remote = true to mean it"
                )
    g = config.ground
    if not g.gcs_allow_remote and not is_loopback(g.gcs_host):
        raise ConfigError(
            f"ground.gcs_host = {g.gcs_host!r}: not a loopback address; whoever opens the GCS panel can "
            f"fly the vehicle: set ground.gcs_allow_remote = true to serve it there (it then asks for the "
            f"access token, access.token_file)"
        )
    for name in CONTROL_LINKS:
        link = getattr(config.links, name)
        if not link.allow_remote and not is_loopback(endpoint_host_port(link.listen)[0]):
            raise ConfigError(
                f"links.{name}.listen = {link.listen!r}: not a loopback address; whoever reaches a control "
                f"link commands the vehicle or its radio: set links.{name}.allow_remote = true to listen "
                f"there (requests then need the access token, access.token_file)"
            )


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine's loopback (127.0.0.0/8, ::1 or ``localhost``); another name is
    not, whatever it resolves to today."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _suggest(key: str, schema: Mapping[str, Any]) -> str:
    section = key.rsplit(".", 1)[0]
    near = [k for k in schema if k.rsplit(".", 1)[0] == section]
    return f" (known in {section}: {', '.join(k.rsplit('.', 1)[1] for k in near)})" if near else ""


def _suggest_env(name: str, env_names: Mapping[str, str]) -> str:
    stem = name.rsplit("_", 1)[0]
    near = sorted(n for n in env_names if n.startswith(stem))
    return f" (similar: {', '.join(near[:6])})" if near else ""


def as_dict(config: OfnavConfig) -> dict[str, Any]:
    """The configuration as nested dicts (for logs)."""

    def section(obj: DataclassInstance) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(obj):
            if f.name == "path":
                continue
            value = getattr(obj, f.name)
            out[f.name] = section(value) if is_dataclass(value) and not isinstance(value, type) else value
        return out

    return section(config)
