"""What the ground station knows, as its control link answers ``ofnav/<vehicle>/gcs/status`` (and as
its event log's ``status`` lines carry it): the vehicle as its telemetry shows it, the simulator's
truth where there is a simulator, the links' counts, the operator's commands and the optic flow.

Times are the ground's; positions are world NED from the take-off point [m]; None where the ground
has nothing yet.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from protocol.mavlink.codec import LinkStats


@dataclass(frozen=True)
class VehicleStatus:
    """The vehicle's latest HEARTBEAT, EXTENDED_SYS_STATE, LOCAL_POSITION_NED and STATUSTEXT.

    Attributes:
        mode: the flight mode's name (None before the first heartbeat).
        landed_state: MAV_LANDED_STATE.
        heartbeat_age_s: since the last heartbeat [s].
        height_m: above the take-off point [m].
    """

    mode: str | None = None
    armed: bool = False
    landed_state: int = 0
    heartbeat_age_s: float | None = None
    height_m: float | None = None
    position_ned_m: tuple[float, float, float] | None = None
    last_text: str | None = None


@dataclass(frozen=True)
class TruthStatus:
    """The simulator's truth (evaluation and display only)."""

    height_m: float
    position_ned_m: tuple[float, float, float]
    on_ground: bool


@dataclass(frozen=True)
class FramesRefused:
    """The camera's frames (or frame pairs) the ground refused, by reason, since its start
    (:mod:`ground.frame_checks`).

    Attributes:
        corrupt: frames whose pixels failed the header's CRC-32.
        duplicate: frames whose sequence number (or time) came already.
        out_of_order: frames older than one taken before them.
        late: frames that came much later than the video link usually brings them.
        dark, saturated: frame pairs not measured: an image with nearly every pixel black, or white.
        frozen: frame pairs not measured: their two images identical (a camera sending one image
            again and again), and the pair that follows such a run.
    """

    corrupt: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    late: int = 0
    dark: int = 0
    saturated: int = 0
    frozen: int = 0


@dataclass(frozen=True)
class VideoStatus:
    """The video link's frames: received, malformed, missing (gaps in the sequence numbers), refused
    by reason; ``camera_fault``: what the camera is doing wrong now, in words ("" when fine)."""

    frames_received: int = 0
    frames_malformed: int = 0
    frames_missing: int = 0
    last_frame_time_us: int | None = None
    refused: FramesRefused = field(default_factory=FramesRefused)
    camera_fault: str = ""


@dataclass(frozen=True)
class CommandFate:
    """One operator command's fate, as the command log has it.

    Attributes:
        number: the command log's number (the CommandReply's ``number``).
        label: what was sent (``take-off``, ``mode MANUAL``, ...).
        outcome: ``waiting``, ``accepted``, ``refused`` (by the vehicle, ``result`` says how),
            ``no answer`` (given up after ``attempts``), or ``sent`` (a setpoint: MAVLink does not
            acknowledge them).
        attempts: times sent (1 + the retransmissions).
        result: the COMMAND_ACK's MAV_RESULT name (None before it, and for setpoints).
        reason: the vehicle's words about a refusal ("" when none).
    """

    number: int
    label: str
    outcome: str
    attempts: int
    result: str | None = None
    reason: str = ""


@dataclass(frozen=True)
class CommandsStatus:
    """The operator's commands: sent, acknowledged, still waiting (their labels), the median round
    trip of the last thousand [ms], the copies sent again for a missing acknowledgement, the commands
    refused and those given up unanswered, and the latest commands' fates, newest last."""

    sent: int = 0
    acks: int = 0
    outstanding: tuple[str, ...] = ()
    round_trip_p50_ms: float | None = None
    retransmissions: int = 0
    refused: int = 0
    unanswered: int = 0
    recent: tuple[CommandFate, ...] = ()


@dataclass(frozen=True)
class FlowRateStatus:
    """The optic flow the ground sent over the last 10 s (:class:`ground.flow_rate.FlowRate`).

    Attributes:
        rate_hz: flow fields per second.
        max_gap_ms: the longest interval between two [ms].
        gaps_over_150ms: intervals longer than the 120 ms pair plus a frame period.
        frame_to_flow_p99_ms, frame_to_flow_max_ms: from the newer frame's publication to the
            field's (real time only) [ms].
        fields_published, pairs_failed: since the start.
    """

    rate_hz: float | None = None
    max_gap_ms: float | None = None
    gaps_over_150ms: int | None = None
    frame_to_flow_p99_ms: float | None = None
    frame_to_flow_max_ms: float | None = None
    fields_published: int | None = None
    pairs_failed: int | None = None


@dataclass(frozen=True)
class TrajectoryStatus:
    """The trajectory being flown: its name, the time since its start and its length [s]."""

    name: str
    elapsed_s: float
    duration_s: float


@dataclass(frozen=True)
class GroundStatus:
    """The ground station's whole status (module docstring).

    Attributes:
        radio, truth_link: the radio's and the truth link's codec counts.
        manual_sticks: roll, pitch, yaw, thrust being streamed as MANUAL_CONTROL, if any.
        gcs: the GCS panel's own figures (loop counts, CPU, clients), None without a panel.
        links: each Zenoh link of the process, up or not (status requests only).
    """

    vehicle: VehicleStatus
    truth: TruthStatus | None
    radio: LinkStats
    truth_link: LinkStats
    video: VideoStatus
    commands: CommandsStatus
    manual_sticks: tuple[float, float, float, float] | None
    flow: FlowRateStatus
    trajectory: TrajectoryStatus | None
    gcs: dict[str, float] | None = None
    links: dict[str, bool] = field(default_factory=dict)
