"""The PARAM protocol (https://mavlink.io/en/services/parameter.html) over the flight software's tunables.

- PARAM_REQUEST_LIST: every parameter as PARAM_VALUE, in index order, paced (``values_per_tick`` each
  node tick: 100 a second at 50 Hz, so that a list of a few dozen takes a fraction of a second and never
  floods the radio); a new request starts the list again. A client that misses some asks for them
  with PARAM_REQUEST_READ, as MAVSDK and QGroundControl do.
- PARAM_REQUEST_READ: one PARAM_VALUE, by name (param_index -1) or by index; an unknown one is answered
  with a STATUSTEXT only (there is no value to send).
- PARAM_SET: checked (:meth:`onboard.parameters.table.ParameterTable.set`). Accepted, the new value is
  broadcast as PARAM_VALUE and kept in the store; refused, the current value is sent back (which is how
  a client learns the set failed) with a STATUSTEXT saying why.

Values travel as MAVLink's float: REAL32 as itself, INT32 bytewise (its four bytes in the float's,
PX4's encoding, which MAVSDK uses for a generic autopilot and AUTOPILOT_VERSION's
PARAM_ENCODE_BYTEWISE states). A PARAM_SET is read in the type the client declares and must be a
value of the parameter's own type (a whole number for an INT32).
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from onboard.parameters.spec import Effect, ParameterSpec, ParamKind
from onboard.parameters.store import ParameterStore, StoreError
from onboard.parameters.table import ParameterTable
from protocol.mavlink import ofnav as mavlink

_P = mavlink
#: struct formats of the integer types, read from the first bytes of the float (little-endian).
_BYTEWISE = {
    _P.MAV_PARAM_TYPE_UINT8: ("<B", 1),
    _P.MAV_PARAM_TYPE_INT8: ("<b", 1),
    _P.MAV_PARAM_TYPE_UINT16: ("<H", 2),
    _P.MAV_PARAM_TYPE_INT16: ("<h", 2),
    _P.MAV_PARAM_TYPE_UINT32: ("<I", 4),
    _P.MAV_PARAM_TYPE_INT32: ("<i", 4),
}


def encode_value(kind: ParamKind, value: float) -> float:
    """The float PARAM_VALUE carries for ``value`` of a parameter of ``kind``."""
    if kind is ParamKind.INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(param_type: int, raw: float) -> float:
    """The value a PARAM_SET's float carries in the type the client declares.

    Raises:
        ValueError: a type that does not fit in the float (64-bit ones) or is not a MAV_PARAM_TYPE.
    """
    if param_type == mavlink.MAV_PARAM_TYPE_REAL32:
        return float(raw)
    if param_type not in _BYTEWISE:
        entry = mavlink.enums["MAV_PARAM_TYPE"].get(param_type)
        raise ValueError(f"param_type {entry.name if entry else param_type} is not supported")
    fmt, size = _BYTEWISE[param_type]
    return float(struct.unpack(fmt, struct.pack("<f", raw)[:size])[0])


def param_name(param_id: str | bytes) -> str:
    """A param_id as text: up to its first NUL (a 16-character name has none)."""
    text = param_id.decode("ascii", errors="replace") if isinstance(param_id, bytes) else str(param_id)
    return text.split("\x00", 1)[0]


@dataclass
class ParamReply:
    """What the service answers one message with.

    Attributes:
        messages: PARAM_VALUE to send.
        text: a STATUSTEXT to send ("" for none); ``severity`` its MAV_SEVERITY.
        changed: the parameter whose value changed (the node applies the new settings), or None.
    """

    messages: list[mavlink.MAVLink_message] = field(default_factory=list)
    text: str = ""
    severity: int = mavlink.MAV_SEVERITY_INFO
    changed: ParameterSpec | None = None


class ParameterService:
    """The PARAM protocol of one vehicle.

    Args:
        table: the tunables' values.
        store: where accepted values are kept.
        values_per_tick: PARAM_VALUE sent of a list per :meth:`step`.
    """

    def __init__(self, table: ParameterTable[Any], store: ParameterStore, values_per_tick: int = 2) -> None:
        if values_per_tick < 1:
            raise ValueError(f"values_per_tick must be at least 1, got {values_per_tick}")
        self.table = table
        self.store = store
        self.values_per_tick = values_per_tick
        self._queue: deque[int] = deque()
        self.lists_requested = 0
        self.sets_accepted = 0
        self.sets_refused = 0

    def value_message(self, index: int) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE of parameter ``index``."""
        spec = self.table.spec(index)
        return mavlink.MAVLink_param_value_message(
            spec.name.encode(),
            encode_value(spec.kind, self.table.value(index)),
            spec.kind.mav_param_type,
            len(self.table),
            index,
        )

    @property
    def listing(self) -> bool:
        """A list is being sent."""
        return bool(self._queue)

    def on_request_list(self) -> None:
        """Start (or start again) sending every parameter."""
        self.lists_requested += 1
        self._queue = deque(range(len(self.table)))

    def step(self) -> list[mavlink.MAVLink_message]:
        """The next PARAM_VALUEs of the list being sent."""
        out: list[mavlink.MAVLink_message] = []
        while self._queue and len(out) < self.values_per_tick:
            out.append(self.value_message(self._queue.popleft()))
        return out

    def on_request_read(self, m: mavlink.MAVLink_param_request_read_message) -> ParamReply:
        if m.param_index >= 0:
            if m.param_index >= len(self.table):
                return self._warning(
                    f"no parameter with index {m.param_index} ({len(self.table)} parameters)"
                )
            return ParamReply([self.value_message(m.param_index)])
        name = param_name(m.param_id)
        index = self.table.index_of(name)
        if index is None:
            return self._warning(f"no parameter {name!r}")
        return ParamReply([self.value_message(index)])

    def on_set(self, m: mavlink.MAVLink_param_set_message) -> ParamReply:
        name = param_name(m.param_id)
        index = self.table.index_of(name)
        if index is None:
            self.sets_refused += 1
            return self._warning(f"no parameter {name!r}")
        try:
            value = decode_value(m.param_type, m.param_value)
        except ValueError as error:
            return self._refused(index, f"{name}: {error}")
        result = self.table.set(index, value)
        if not result.accepted:
            return self._refused(index, result.reason)
        self.sets_accepted += 1
        spec = self.table.spec(index)
        reply = ParamReply([self.value_message(index)], changed=spec)
        try:
            self.store.save(self.table.changed())
        except StoreError as error:
            reply.text, reply.severity = f"{name} set but not kept: {error}", mavlink.MAV_SEVERITY_WARNING
            return reply
        if spec.effect is not Effect.IMMEDIATE:
            reply.text = f"{name} set to {result.value:g}: flown {spec.effect.value}"
            reply.severity = mavlink.MAV_SEVERITY_NOTICE
        return reply

    def _refused(self, index: int, reason: str) -> ParamReply:
        self.sets_refused += 1
        return ParamReply(
            [self.value_message(index)], f"parameter refused: {reason}", mavlink.MAV_SEVERITY_WARNING
        )

    @staticmethod
    def _warning(text: str) -> ParamReply:
        return ParamReply([], text, mavlink.MAV_SEVERITY_WARNING)
