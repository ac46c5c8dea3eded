"""The panel's status in words, and which controls fit the vehicle's mode. Pure functions of a
:class:`ground.gcs.feed.Snapshot` (and what the panel knows of the link emulator)."""

from __future__ import annotations

import html
import math
import re
from dataclasses import dataclass
from typing import Any

from ground.gcs.feed import Snapshot, mavlink_severity_name
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.messages import VisionHealth
from protocol.runtime.link_requests import LinkStatus

#: The vehicle's link-loss failsafe: no valid uplink for this long in the air and it lands itself
#: (docs/architecture.md section 5, the paper's section 6.1). The ground counts down to it while the uplink is
#: silent as far as it can tell.
LINK_LOSS_TIMEOUT_S = 5.0
#: A downlink silent for this long is taken as a link that is down both ways (telemetry comes at 10 Hz).
DOWNLINK_SILENT_S = 1.5
#: A heartbeat older than this: the telemetry on the panel is stale.
STALE_S = 3.0

_LANDED = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "unknown",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on the ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in the air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "taking off",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}
_AIRBORNE = {"TAKEOFF", "HOVER", "VELOCITY", "POSITION", "LAND", "MANUAL", "EMERGENCY_LAND"}
_FLYING = {"HOVER", "VELOCITY", "POSITION"}
_VISION_FLAGS = (
    (VisionHealth.INITIALISED, "initialised"),
    (VisionHealth.FLOW_OK, "flow ok"),
    (VisionHealth.COASTING, "COASTING"),
    (VisionHealth.UNHEALTHY, "UNHEALTHY"),
)

#: Every control of the panel, by name (:func:`enabled_controls`).
CONTROLS = (
    "arm",
    "disarm",
    "takeoff",
    "land",
    "hover",
    "jog",
    "goto",
    "trajectory",
    "stop_trajectory",
    "manual_takeover",
    "manual_sticks",
    "back_to_autonomous",
    "emergency_land",
    "kill",
)


def landed_state_name(landed_state: int) -> str:
    return _LANDED.get(landed_state, str(landed_state))


def enabled_controls(mode: str | None, trajectory_running: bool = False) -> dict[str, bool]:
    """Which controls fit the mode (unknown mode: none). Take-off stays enabled on the ground even
    when disarmed: the vehicle has the last word, and its refusal says what to do."""
    if mode is None:
        return dict.fromkeys(CONTROLS, False)
    airborne = mode in _AIRBORNE
    return {
        "arm": mode == "DISARMED",
        "disarm": mode == "IDLE",
        "takeoff": not airborne,
        "land": airborne and mode != "LAND",
        "hover": airborne and mode not in ("HOVER", "MANUAL"),
        "jog": mode in _FLYING,
        "goto": mode in _FLYING,
        "trajectory": mode in _FLYING and not trajectory_running,
        "stop_trajectory": trajectory_running,
        "manual_takeover": airborne and mode != "MANUAL",
        "manual_sticks": mode == "MANUAL",
        "back_to_autonomous": mode == "MANUAL",
        "emergency_land": airborne and mode != "EMERGENCY_LAND",
        "kill": mode != "DISARMED",
    }


@dataclass(frozen=True)
class LinkEmulatorView:
    """What the panel knows of the link emulator.

    Attributes:
        status: its last status reply (None: not reachable).
        uplink_cut_since_us: since when (ground clock) the panel has seen the uplink cut.
        error: why it could not be reached, or why the last request failed.
    """

    status: LinkStatus | None = None
    uplink_cut_since_us: int | None = None
    error: str = ""


def uplink_silence_s(snapshot: Snapshot, link: LinkEmulatorView) -> float | None:
    """How long the uplink has been silent as far as the ground can tell [s]: since the panel cut it,
    or as long as the downlink has been silent (a link down both ways); None when it seems fine."""
    candidates = []
    if link.uplink_cut_since_us is not None:
        candidates.append((snapshot.time_us - link.uplink_cut_since_us) / 1e6)
    age = snapshot.downlink_age_s
    if age is not None and age > DOWNLINK_SILENT_S:
        candidates.append(age)
    return max(candidates) if candidates else None


def failsafe_line(snapshot: Snapshot, link: LinkEmulatorView) -> str:
    """The failsafe countdown, or what the failsafe is doing ("" when there is nothing to say)."""
    if snapshot.mode == "EMERGENCY_LAND":
        return "**EMERGENCY_LAND**: the vehicle is landing itself (level, 0.4 m/s descent)"
    silence = uplink_silence_s(snapshot, link)
    if silence is None or snapshot.mode not in _AIRBORNE:
        return ""
    left = LINK_LOSS_TIMEOUT_S - silence
    if left > 0:
        return f"**uplink silent {silence:.1f} s: failsafe in {left:.1f} s** (EMERGENCY_LAND after 5.0 s)"
    return f"**uplink silent {silence:.1f} s: the failsafe is due** (EMERGENCY_LAND)"


def _num(value: float | None, fmt: str = ".2f", unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:{fmt}}{unit}"


def vision_line(snapshot: Snapshot) -> str:
    v = snapshot.vision
    if v is None:
        return "vision estimator: no OFNAV_VISION_STATE from the vehicle (not flying on vision)"
    flags = [name for bit, name in _VISION_FLAGS if v.health & bit] or ["no flags"]
    return (
        f"vision estimator: {', '.join(flags)}; {v.vectors_used} vectors used, "
        f"NIS {_num(v.nis, '.1f')}, "
        f"height {_num(v.height_m)} +- {_num(v.height_std_m)} m"
    )


def status_markdown(snapshot: Snapshot | None, link: LinkEmulatorView, flow_view: dict[str, Any]) -> str:
    """The status panel's text.

    Args:
        snapshot: the latest snapshot (None before the first).
        link: the link emulator as the panel knows it.
        flow_view: the latest flow field's figures: ``valid`` (count), ``quality`` (mean of the
            valid ones), ``mode`` (prediction mode).
    """
    if snapshot is None:
        return "waiting for the ground station..."
    s = snapshot
    hb = s.heartbeat_age_s
    stale = hb is None or hb > STALE_S
    mode = s.mode or "unknown (no heartbeat yet)"
    lines = [
        f"### {mode}" + (" (telemetry STALE)" if stale and s.mode else ""),
        f"**armed** {'yes' if s.armed else 'no'} &nbsp; **landed state** {landed_state_name(s.landed_state)}",
    ]
    failsafe = failsafe_line(s, link)
    if failsafe:
        lines.append(failsafe)
    position = s.position_ned_m
    height = None if position is None else -position[2]
    truth_height = None if s.truth_position_ned_m is None else -s.truth_position_ned_m[2]
    on_ground = {True: "on the ground", False: "airborne", None: "-"}[s.truth_on_ground]
    lines.append(
        f"**height** {_num(height)} m (baro {_num(s.baro_height_m)}, truth {_num(truth_height)}) &nbsp; "
        f"**truth** {on_ground}"
    )
    if s.trajectory is not None:
        t = s.trajectory
        lines.append(f"**trajectory** {t.name}: {t.elapsed_s:.0f} of {t.duration_s:.0f} s")
    lines.append(vision_line(s))
    lines.append(
        f"optic flow: {flow_view.get('valid', 0)}/9 valid, "
        f"mean quality {_num(flow_view.get('quality'), '.0f')}, "
        f"prediction {flow_view.get('mode', '-')}, {_num(s.flow_rate_hz, '.1f')} Hz"
    )
    if s.camera_notice:
        lines.append(f"**camera** {s.camera_notice}")
    radio = s.radio
    rtt = next((c for c in reversed(s.commands) if "accepted (" in c.text), None)
    lines.append(
        f"**link** heartbeat age {_num(hb, '.1f')} s, "
        f"loss {_num(s.downlink_loss_pct, '.1f')} % (downlink), "
        f"{'signed' if s.signed else 'UNSIGNED'} "
        f"({radio.get('bad_signature', 0)} bad signatures, {radio.get('unsigned', 0)} unsigned dropped)"
        + (f", last round trip {rtt.text.rsplit('(', 1)[1].rstrip(')')}" if rtt else "")
    )
    if s.commands:
        last = s.commands[-1]
        lines.append(f"**last command** {'REFUSED ' if last.refused else ''}{last.text}")
    refusal = next((c for c in reversed(s.commands) if c.refused), None)
    if refusal is not None and refusal is not (s.commands[-1] if s.commands else None):
        lines.append(f"last refusal: {refusal.text}")
    if s.texts:
        lines.append(f"**vehicle says** {last_text(s.texts)}")
    return "\n\n".join(lines)


#: STATUSTEXT carries 50 bytes; a longer text comes in chunks sent back to back.
_CHUNK_BYTES = 50
_CHUNK_GAP_US = 200_000


def last_text(texts: tuple[tuple[int, int, str], ...]) -> str:
    """The vehicle's last STATUSTEXT with its severity, its chunks joined again."""
    received_us, severity, text = texts[-1]
    i = len(texts) - 2
    while i >= 0:
        t_us, _, previous = texts[i]
        if len(previous.encode()) != _CHUNK_BYTES or received_us - t_us > _CHUNK_GAP_US:
            break
        text, received_us = previous + text, t_us
        i -= 1
    return f"({mavlink_severity_name(severity)}) {text}"


def link_markdown(link: LinkEmulatorView) -> str:
    """The link emulator's state, in words."""
    if link.status is None:
        return "link emulator: not reachable" + (f" ({link.error})" if link.error else "")
    lines = []
    for name, d in link.status.directions.items():
        st, c = d.settings, d.counters
        lines.append(
            f"**{name}** {'CUT' if st.cut else 'open'}, loss {st.loss_pct:g} %, "
            f"delay {st.latency_ms:g} ms (jitter {st.jitter_ms:g}); passed {c.passed}, "
            f"dropped {c.dropped_cut} (cut) + {c.dropped_loss} (loss)"
        )
    if link.error:
        lines.append(f"last request: {link.error}")
    return "\n\n".join(lines)


#: The status box's height [em of the panel's text]: the usual status (10 lines, a few wrapped) fits,
#: and a longer one scrolls inside the box instead of pushing the controls below it down.
STATUS_BOX_EM = 21.0
_BOLD = re.compile(r"\*\*(.+?)\*\*")


def status_html(markdown: str, height_em: float = STATUS_BOX_EM) -> str:
    """The status's text (:func:`status_markdown`: paragraphs, a ``###`` heading, ``**bold**`` and
    ``&nbsp;``) as HTML in a box of fixed height, so that the controls under it stay where they are
    while its lines change (a button that moves as the operator aims at it is missed)."""
    paragraphs = []
    for block in markdown.split("\n\n"):
        text = html.escape(block.strip(), quote=False).replace("&amp;nbsp;", "&nbsp;")
        text = _BOLD.sub(r"<b>\1</b>", text)
        if text.startswith("### "):
            paragraphs.append(f"<h3 style='margin:0 0 0.3em 0;font-size:1.5em'>{text[4:]}</h3>")
        elif text:
            paragraphs.append(f"<p style='margin:0 0 0.35em 0'>{text}</p>")
    return (
        f"<div style='height:{height_em}em;overflow-y:auto;font-size:0.875em;line-height:1.35;"
        f"padding:0 0.5em'>{''.join(paragraphs)}</div>"
    )
