"""What the mode machine reports: typed events, each with the words of its STATUSTEXT.

A :class:`ModeEvent` says what happened (its :class:`ModeEventKind`), in which mode, and with the
figures of its words (a take-off height, a timeout). The onboard node sends each one to the ground as a
STATUSTEXT in the words stock ground stations show (:attr:`ModeEvent.text`) and logs it with its kind,
so that tests and tools match the kind and its figures, never the words.

The kinds that enter a mode read "<MODE>: <why>" (``EMERGENCY_LAND: link lost for 5.0 s``); the others
say what changed without a mode change (blind flight, the link's return during an emergency landing).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from protocol.flight_modes import FlightMode


class ModeEventKind(enum.Enum):
    """What can happen to the flight mode. Each value is the words of the STATUSTEXT, a format string
    over the event's fields (``{height_m}``, ``{timeout_s}``, ``{previous}``, ``{mode}``)."""

    #: IDLE: the motors armed on the ground.
    ARMED = "armed"
    #: DISARMED: disarmed on the ground.
    DISARMED = "disarmed"
    #: DISARMED: a forced disarm in the air (the kill switch).
    MOTORS_KILLED = "motors killed in the air"
    #: HOVER, LAND or EMERGENCY_LAND on the operator's command.
    COMMANDED = "commanded"
    #: TAKEOFF to ``height_m``.
    TAKEOFF_STARTED = "climbing to {height_m:.2f} m"
    #: HOVER: the take-off reached ``height_m``.
    TAKEOFF_HEIGHT_REACHED = "take-off height {height_m:.2f} m reached"
    #: VELOCITY on a velocity reference.
    VELOCITY_REFERENCE = "velocity reference"
    #: POSITION on a position reference.
    POSITION_REFERENCE = "position reference"
    #: MANUAL: the pilot took over.
    PILOT_IN_CONTROL = "pilot in control"
    #: DISARMED: a landing touched down.
    TOUCHDOWN = "touchdown"
    #: IDLE: the vehicle came down in ``previous``, a mode that does not land.
    TOUCHDOWN_MOTORS_IDLE = "touchdown in {previous}, motors idle"
    #: DISARMED: armed for ``timeout_s`` without a take-off.
    IDLE_TIMEOUT = "no take-off within {timeout_s:.0f} s"
    #: EMERGENCY_LAND, the failsafe: no valid uplink for ``timeout_s`` (paper 6.1).
    LINK_LOST = "link lost for {timeout_s:.1f} s"
    #: EMERGENCY_LAND, the failsafe: the state estimate unusable for ``timeout_s``.
    ESTIMATE_LOST = "state estimate unusable for {timeout_s:.1f} s"
    #: LAND, the failsafe: an IMU failed; the vehicle lands on the one left (no redundancy any more).
    IMU_REDUNDANCY_LOST = "IMU redundancy lost"
    #: EMERGENCY_LAND, the failsafe: every IMU failed; the descent is flown without attitude sensing.
    IMUS_LOST = "no IMU left: level descent on baro"
    #: The uplink is back during a link-loss emergency landing, which goes on until a command.
    LINK_RESTORED = "link restored: continuing emergency landing until commanded"
    #: Blind flight started: level on the barometer, an emergency landing after ``timeout_s``.
    BLIND_STARTED = "estimate lost: level on baro, lands in {timeout_s:.1f} s"
    #: Blind flight started in LAND, which goes on down level.
    BLIND_LANDING = "estimate lost: landing level on baro"
    #: Blind flight ended: the estimate is back and ``mode`` resumes.
    BLIND_ENDED = "estimate back: {mode} resumed"

    @property
    def enters_mode(self) -> bool:
        """True for the kinds that switch the flight mode."""
        return self not in _WITHOUT_MODE_CHANGE


_WITHOUT_MODE_CHANGE = frozenset(
    {
        ModeEventKind.LINK_RESTORED,
        ModeEventKind.BLIND_STARTED,
        ModeEventKind.BLIND_LANDING,
        ModeEventKind.BLIND_ENDED,
    }
)


@dataclass(frozen=True)
class ModeEvent:
    """One thing the mode machine reports.

    Attributes:
        kind: what happened.
        time_us: when [us] (the machine's time).
        mode: the mode entered (for the kinds that enter one), else the active mode.
        previous: the mode before the event (``mode`` itself when none was entered).
        height_m: the take-off height [m] (TAKEOFF_STARTED, TAKEOFF_HEIGHT_REACHED), else NaN.
        timeout_s: the timeout that ran out or will [s] (IDLE_TIMEOUT, LINK_LOST, ESTIMATE_LOST,
            BLIND_STARTED), else NaN.
    """

    kind: ModeEventKind
    time_us: int
    mode: FlightMode
    previous: FlightMode
    height_m: float = math.nan
    timeout_s: float = math.nan

    @property
    def text(self) -> str:
        """The words of its STATUSTEXT, e.g. ``EMERGENCY_LAND: link lost for 5.0 s``."""
        words = self.kind.value.format(
            height_m=self.height_m, timeout_s=self.timeout_s, previous=self.previous.name, mode=self.mode.name
        )
        return f"{self.mode.name}: {words}" if self.kind.enters_mode else words
