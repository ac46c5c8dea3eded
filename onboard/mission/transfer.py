"""The MISSION transfer protocol, the vehicle's side (https://mavlink.io/en/services/mission.html).

Upload (client -> vehicle)::

    client  MISSION_COUNT(n) ------------------>  vehicle
            <------------- MISSION_REQUEST_INT(0)           (asked again every item_timeout_s,
            MISSION_ITEM_INT(0) --------------->             item_retries times, then given up)
            ...
            MISSION_ITEM_INT(n-1) ------------->
            <------------------ MISSION_ACK(result)

Each item is checked as it arrives (:mod:`onboard.mission.plan`); the first the vehicle cannot fly ends
the upload with its MAV_MISSION_RESULT and a STATUSTEXT saying why. The mission is replaced only by a
complete, accepted upload: a refused, cancelled or timed-out upload keeps the previous one. A client
that answers with the legacy MISSION_ITEM is asked with the legacy MISSION_REQUEST from then on. A final
item sent again (its MISSION_ACK was lost) is answered with the MISSION_ACK again. A count of 0 clears
the mission.

Download (vehicle -> client)::

    client  MISSION_REQUEST_LIST --------------->  vehicle
            <------------------ MISSION_COUNT(n)
            MISSION_REQUEST_INT(i) ------------->
            <------------------ MISSION_ITEM_INT(i)           (MISSION_REQUEST: MISSION_ITEM)
            ...
            MISSION_ACK ------------------------>

The client drives a download (it asks again for what it lost); the vehicle serves each client the
mission as it was at its MISSION_REQUEST_LIST, and forgets a download left alone for
``download_timeout_s``. Any number of clients may download at once; one uploads at a time (another's
MISSION_COUNT meanwhile is answered MAV_MISSION_DENIED). MISSION_CLEAR_ALL clears the mission. Only
flight plans are kept: the other mission types (geofence, rally points) are answered
MAV_MISSION_UNSUPPORTED. While a mission is being flown, uploads and clears are MAV_MISSION_DENIED.
Every reply is addressed to the client that asked.
"""

from __future__ import annotations

from dataclasses import dataclass

from onboard.mission.items import MissionItem, enum_name
from onboard.mission.output import MissionOutput, Partner
from onboard.mission.params import MissionParams
from onboard.mission.plan import MissionPlan, PlanError, Planner
from protocol.conventions import us_to_seconds
from protocol.mavlink import ofnav as mavlink

_MISSION = mavlink.MAV_MISSION_TYPE_MISSION

#: The messages :meth:`MissionTransfer.on_message` takes.
TRANSFER_MESSAGES = (
    mavlink.MAVLink_mission_count_message,
    mavlink.MAVLink_mission_item_int_message,
    mavlink.MAVLink_mission_item_message,
    mavlink.MAVLink_mission_request_list_message,
    mavlink.MAVLink_mission_request_int_message,
    mavlink.MAVLink_mission_request_message,
    mavlink.MAVLink_mission_ack_message,
    mavlink.MAVLink_mission_clear_all_message,
)
TransferMessage = (
    mavlink.MAVLink_mission_count_message
    | mavlink.MAVLink_mission_item_int_message
    | mavlink.MAVLink_mission_item_message
    | mavlink.MAVLink_mission_request_list_message
    | mavlink.MAVLink_mission_request_int_message
    | mavlink.MAVLink_mission_request_message
    | mavlink.MAVLink_mission_ack_message
    | mavlink.MAVLink_mission_clear_all_message
)


@dataclass
class _Upload:
    """An upload under way: what has come, and when the vehicle last asked."""

    partner: Partner
    count: int
    items: list[MissionItem]
    asked_us: int
    retries: int = 0
    #: The client answered with the legacy MISSION_ITEM: ask it with MISSION_REQUEST.
    legacy: bool = False


@dataclass
class _Download:
    """A download under way: the mission as it was when the client asked for the list."""

    items: tuple[MissionItem, ...]
    active_us: int


@dataclass
class TransferCounts:
    """What the transfers came to.

    Attributes:
        uploads_accepted, uploads_refused, uploads_timed_out, uploads_cancelled: uploads, by outcome.
        downloads_started: MISSION_REQUEST_LIST answered.
        ignored: messages that belonged to no transfer (a stray item, an ack for nothing).
    """

    uploads_accepted: int = 0
    uploads_refused: int = 0
    uploads_timed_out: int = 0
    uploads_cancelled: int = 0
    downloads_started: int = 0
    ignored: int = 0


class MissionTransfer:
    """The mission the vehicle holds and the transfers of it.

    Args:
        params: the transfer's timeouts and the mission's size limit.
        planner: checks each item and the whole mission.

    Attributes:
        plan: the mission held (empty at first).
        revision: counts the missions stored (each accepted upload and each clear).
        counts: what the transfers came to.
    """

    def __init__(self, params: MissionParams, planner: Planner) -> None:
        self.params = params
        self.planner = planner
        self.plan = MissionPlan()
        self.revision = 0
        self.counts = TransferCounts()
        self._upload: _Upload | None = None
        self._downloads: dict[Partner, _Download] = {}
        # The client and final item of the latest accepted upload, to answer that item again.
        self._completed: tuple[Partner, int] | None = None

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def on_message(self, message: TransferMessage, now_us: int, flying: bool) -> MissionOutput:
        """Take one transfer message (addressed to the vehicle); ``flying``: a mission is being flown.

        Returns:
            the replies, and status texts for the refusals and the outcome of an upload.
        """
        out = MissionOutput()
        partner = Partner.of(message)
        match message:
            case mavlink.MAVLink_mission_count_message():
                self._on_count(message, partner, now_us, flying, out)
            case mavlink.MAVLink_mission_item_int_message() | mavlink.MAVLink_mission_item_message():
                self._on_item(message, partner, now_us, out)
            case mavlink.MAVLink_mission_request_list_message():
                self._on_request_list(message, partner, now_us, out)
            case mavlink.MAVLink_mission_request_int_message() | mavlink.MAVLink_mission_request_message():
                self._on_request(message, partner, now_us, out)
            case mavlink.MAVLink_mission_ack_message():
                self._on_ack(message, partner, out)
            case mavlink.MAVLink_mission_clear_all_message():
                self._on_clear_all(message, partner, flying, out)
        return out

    def step(self, now_us: int) -> MissionOutput:
        """Ask again for an item that has not come, give an upload up after its retries, forget
        abandoned downloads."""
        out = MissionOutput()
        upload = self._upload
        if upload is not None and us_to_seconds(now_us - upload.asked_us) >= self.params.item_timeout_s:
            if upload.retries >= self.params.item_retries:
                self._upload = None
                self.counts.uploads_timed_out += 1
                self._ack(out, upload.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED)
                out.warn(
                    f"mission upload timed out waiting for item {len(upload.items)} of {upload.count}; "
                    "the previous mission is kept"
                )
            else:
                upload.retries += 1
                self._ask(upload, now_us, out)
        for partner, download in list(self._downloads.items()):
            if us_to_seconds(now_us - download.active_us) >= self.params.download_timeout_s:
                del self._downloads[partner]
        return out

    # --- upload ---------------------------------------------------------------------------------

    def _on_count(
        self,
        message: mavlink.MAVLink_mission_count_message,
        partner: Partner,
        now_us: int,
        flying: bool,
        out: MissionOutput,
    ) -> None:
        if not self._mission_type_supported(message.mission_type, partner, out):
            return
        upload = self._upload
        if upload is not None and upload.partner != partner:
            self._ack(out, partner, mavlink.MAV_MISSION_DENIED)
            out.warn("mission upload refused: another client's upload is under way")
            return
        if flying:
            self._upload = None
            self._ack(out, partner, mavlink.MAV_MISSION_DENIED)
            out.warn("mission upload refused: a mission is being flown (pause it first)")
            return
        count = int(message.count)
        if count > self.params.max_items:
            self._upload = None
            self.counts.uploads_refused += 1
            self._ack(out, partner, mavlink.MAV_MISSION_NO_SPACE)
            out.warn(f"mission of {count} items refused: the vehicle holds at most {self.params.max_items}")
            return
        self._completed = None
        if count == 0:
            self._upload = None
            self._store(MissionPlan())
            self.counts.uploads_accepted += 1
            self._ack(out, partner, mavlink.MAV_MISSION_ACCEPTED)
            out.say("mission cleared (an empty mission was uploaded)")
            return
        # A MISSION_COUNT from the uploading client itself starts its upload again (its first was lost
        # or it changed its mind).
        self._upload = _Upload(partner, count, [], now_us)
        self._ask(self._upload, now_us, out)

    def _on_item(
        self,
        message: mavlink.MAVLink_mission_item_int_message | mavlink.MAVLink_mission_item_message,
        partner: Partner,
        now_us: int,
        out: MissionOutput,
    ) -> None:
        upload = self._upload
        if upload is None or upload.partner != partner:
            if self._completed == (partner, message.seq):
                self._ack(out, partner, mavlink.MAV_MISSION_ACCEPTED)  # our MISSION_ACK was lost
            else:
                self.counts.ignored += 1
            return
        if message.mission_type != _MISSION:
            self._refuse_upload(
                out, PlanError(mavlink.MAV_MISSION_UNSUPPORTED, message.seq, "not a flight plan item")
            )
            return
        expected = len(upload.items)
        if message.seq < expected:
            self.counts.ignored += 1  # a duplicate: already have it
            return
        if message.seq > expected:
            self._ask(upload, now_us, out)  # one went missing: ask for it
            return
        upload.legacy = isinstance(message, mavlink.MAVLink_mission_item_message)
        item = MissionItem.from_message(message)
        try:
            self.planner.step(item)
        except PlanError as error:
            self._refuse_upload(out, error)
            return
        upload.items.append(item)
        upload.retries = 0
        if len(upload.items) < upload.count:
            self._ask(upload, now_us, out)
            return
        try:
            plan = self.planner.plan(upload.items)
        except PlanError as error:
            self._refuse_upload(out, error)
            return
        self._upload = None
        self._completed = (partner, upload.count - 1)
        self._store(plan)
        self.counts.uploads_accepted += 1
        self._ack(out, partner, mavlink.MAV_MISSION_ACCEPTED)
        out.say(f"mission received: {len(plan)} items")

    def _refuse_upload(self, out: MissionOutput, error: PlanError) -> None:
        upload = self._upload
        assert upload is not None, "only an upload under way is refused"
        self._upload = None
        self.counts.uploads_refused += 1
        self._ack(out, upload.partner, error.result)
        out.warn(f"{error}; the previous mission is kept")

    def _ask(self, upload: _Upload, now_us: int, out: MissionOutput) -> None:
        """Ask the uploading client for the next item."""
        target = upload.partner
        seq = len(upload.items)
        if upload.legacy:
            out.send(mavlink.MAVLink_mission_request_message(target.system, target.component, seq, _MISSION))
        else:
            out.send(
                mavlink.MAVLink_mission_request_int_message(target.system, target.component, seq, _MISSION)
            )
        upload.asked_us = now_us

    def _store(self, plan: MissionPlan) -> None:
        self.plan = plan
        self.revision += 1

    # --- download -------------------------------------------------------------------------------

    def _on_request_list(
        self,
        message: mavlink.MAVLink_mission_request_list_message,
        partner: Partner,
        now_us: int,
        out: MissionOutput,
    ) -> None:
        if not self._mission_type_supported(message.mission_type, partner, out):
            return
        self._downloads[partner] = _Download(self.plan.items, now_us)
        self.counts.downloads_started += 1
        out.send(
            mavlink.MAVLink_mission_count_message(partner.system, partner.component, len(self.plan), _MISSION)
        )

    def _on_request(
        self,
        message: mavlink.MAVLink_mission_request_int_message | mavlink.MAVLink_mission_request_message,
        partner: Partner,
        now_us: int,
        out: MissionOutput,
    ) -> None:
        if not self._mission_type_supported(message.mission_type, partner, out):
            return
        download = self._downloads.get(partner)
        if download is None:
            # A client whose download was forgotten (or that never asked for the list): the mission as it is.
            download = self._downloads[partner] = _Download(self.plan.items, now_us)
        download.active_us = now_us
        seq = int(message.seq)
        if seq >= len(download.items):
            self._ack(out, partner, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            out.warn(f"mission item {seq} requested: the mission has {len(download.items)} items")
            return
        item = download.items[seq]
        if isinstance(message, mavlink.MAVLink_mission_request_int_message):
            out.send(item.to_item_int(partner.system, partner.component))
        else:
            out.send(item.to_item(partner.system, partner.component))

    def _on_ack(
        self, message: mavlink.MAVLink_mission_ack_message, partner: Partner, out: MissionOutput
    ) -> None:
        if self._downloads.pop(partner, None) is not None:
            return
        upload = self._upload
        if upload is not None and upload.partner == partner:
            # The client ends its own upload (MAVSDK's cancel sends MAV_MISSION_OPERATION_CANCELLED).
            self._upload = None
            self.counts.uploads_cancelled += 1
            out.say(
                f"mission upload ended by the client ({enum_name('MAV_MISSION_RESULT', message.type)}); "
                "the previous mission is kept"
            )
            return
        self.counts.ignored += 1

    # --- clear ----------------------------------------------------------------------------------

    def _on_clear_all(
        self,
        message: mavlink.MAVLink_mission_clear_all_message,
        partner: Partner,
        flying: bool,
        out: MissionOutput,
    ) -> None:
        if message.mission_type != mavlink.MAV_MISSION_TYPE_ALL and not self._mission_type_supported(
            message.mission_type, partner, out
        ):
            return
        upload = self._upload
        if flying or (upload is not None and upload.partner != partner):
            self._ack(out, partner, mavlink.MAV_MISSION_DENIED, message.mission_type)
            why = (
                "a mission is being flown (pause it first)"
                if flying
                else "another client's upload is under way"
            )
            out.warn(f"mission clear refused: {why}")
            return
        self._upload = None
        self._completed = None
        self._store(MissionPlan())
        self._ack(out, partner, mavlink.MAV_MISSION_ACCEPTED, message.mission_type)
        out.say("mission cleared")

    # --- helpers --------------------------------------------------------------------------------

    def _mission_type_supported(self, mission_type: int, partner: Partner, out: MissionOutput) -> bool:
        if mission_type == _MISSION:
            return True
        self._ack(out, partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        name = enum_name("MAV_MISSION_TYPE", mission_type).removeprefix("MAV_MISSION_TYPE_")
        out.warn(f"mission type {name} is not supported: the vehicle keeps flight plans only")
        return False

    @staticmethod
    def _ack(out: MissionOutput, partner: Partner, result: int, mission_type: int = _MISSION) -> None:
        out.send(mavlink.MAVLink_mission_ack_message(partner.system, partner.component, result, mission_type))
