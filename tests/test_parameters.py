"""The tunables and the PARAM protocol: specs, the table over the flight software's settings, the
parameter file, the wire encoding, and PARAM_REQUEST_LIST / _READ / PARAM_SET message by message."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pytest

from onboard.mavlink.parameters import ParameterService, decode_value, encode_value, param_name
from onboard.node import OnboardConfig
from onboard.parameters.spec import Effect, ParameterSpec, ParamKind
from onboard.parameters.store import (
    MemoryStore,
    ParameterFile,
    StoreError,
    format_parameters,
    parse_parameters,
)
from onboard.parameters.table import ParameterTable
from onboard.parameters.tunables import TUNABLES
from protocol.mavlink import ofnav as mavlink


@dataclass(frozen=True)
class Inner:
    rate: float = 0.5
    count: int = 3

    def __post_init__(self) -> None:
        if self.rate > 2 * self.count:
            raise ValueError(f"rate must be at most twice count, got {self.rate} and {self.count}")


@dataclass(frozen=True)
class Settings:
    inner: Inner = field(default_factory=Inner)
    enabled: bool = True
    gain: float = 1.0


SPECS = (
    ParameterSpec("RATE", "inner.rate", "m/s", 0.1, 10.0, "a rate"),
    ParameterSpec("COUNT", "inner.count", "", 1, 10, "a count", kind=ParamKind.INT32),
    ParameterSpec("ENABLED", "enabled", "", 0, 1, "a switch", kind=ParamKind.INT32),
    ParameterSpec("GAIN", "gain", "1/s", 0.0, 5.0, "a gain", effect=Effect.RESTART),
)


def table() -> ParameterTable[Settings]:
    return ParameterTable(SPECS, Settings())


# --- specs and the table ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"name": "lower"}, "capitals"),
        ({"name": "A" * 17}, "1-16"),
        ({"minimum": 2.0, "maximum": 1.0}, "finite and ordered"),
        ({"minimum": 0.5, "kind": ParamKind.INT32}, "whole numbers"),
    ],
)
def test_bad_specs_are_refused(kwargs: dict[str, Any], words: str) -> None:
    good = ParameterSpec("X", "gain", "", 0.0, 1.0, "d")
    with pytest.raises(ValueError, match=words):
        replace(good, **kwargs)


def test_the_defaults_are_the_settings_values_and_a_set_rebuilds_the_settings() -> None:
    t = table()
    assert [t.value(i) for i in range(len(t))] == [0.5, 3.0, 1.0, 1.0]
    assert t.index_of("COUNT") == 1 and t.index_of("NOPE") is None
    assert t.set(0, 2.5).accepted
    assert t.set(2, 0).accepted
    assert t.settings == Settings(Inner(rate=2.5, count=3), enabled=False)
    assert isinstance(t.settings.enabled, bool) and isinstance(t.settings.inner.count, int)
    assert t.changed() == {"RATE": 2.5, "ENABLED": 0.0}


@pytest.mark.parametrize(
    ("index", "value", "words"),
    [
        (0, 11.0, "RATE: 11 is outside [0.1, 10] m/s"),
        (0, math.nan, "RATE: nan is not a number"),
        (1, 2.5, "COUNT: must be a whole number, got 2.5"),
        (0, 7.0, "RATE: rate must be at most twice count"),  # in range, refused by the settings' own check
    ],
)
def test_a_refused_value_keeps_the_current_one_and_says_why(index: int, value: float, words: str) -> None:
    t = table()
    result = t.set(index, value)
    assert not result.accepted and words in result.reason
    assert result.value == t.value(index) == t.default(index)
    assert t.settings == Settings()


def test_load_sets_what_it_can_and_reports_the_rest() -> None:
    t = table()
    problems = t.load({"RATE": 1.5, "BOGUS": 1.0, "COUNT": 99.0})
    assert t.value(0) == 1.5 and t.value(1) == 3.0
    assert problems == ["BOGUS: no such parameter (ignored)", "COUNT: 99 is outside [1, 10] (kept 3)"]


def test_a_table_whose_path_or_kind_is_wrong_is_refused() -> None:
    with pytest.raises(ValueError, match=r"no setting 'inner\.nope'"):
        ParameterTable([ParameterSpec("N", "inner.nope", "", 0, 1, "d")], Settings())
    with pytest.raises(ValueError, match="must be INT32"):
        ParameterTable([ParameterSpec("N", "inner.count", "", 0, 5, "d")], Settings())
    with pytest.raises(ValueError, match="must be REAL32"):
        ParameterTable([ParameterSpec("N", "gain", "", 0, 5, "d", kind=ParamKind.INT32)], Settings())
    with pytest.raises(ValueError, match="listed twice"):
        ParameterTable([SPECS[0], SPECS[0]], Settings())


def test_the_flight_softwares_tunables_fit_its_settings_and_their_ranges() -> None:
    t = ParameterTable(TUNABLES, OnboardConfig())
    names = [spec.name for spec in TUNABLES]
    assert len(set(names)) == len(names) and all(len(n) <= 16 for n in names)
    for i, spec in enumerate(TUNABLES):
        assert spec.rejection(t.default(i)) is None, (
            f"{spec.name}'s default {t.default(i)} is outside its range"
        )
        assert spec.description and spec.unit is not None
    link = TUNABLES[t.index_of("LINK_TIMEOUT") or 0]
    assert t.default(t.index_of("LINK_TIMEOUT") or 0) == 5.0
    # The link-loss failsafe cannot be turned off: no value switches it off or puts it out of reach.
    assert link.minimum > 0 and link.maximum <= 30.0
    for value in (0.0, -1.0, math.inf, 1e9):
        assert not t.set(t.index_of("LINK_TIMEOUT") or 0, value).accepted


# --- the parameter file ------------------------------------------------------------------------------


def test_the_file_round_trips_and_reads_mavproxys_format(tmp_path: Path) -> None:
    store = ParameterFile(tmp_path / "p.parm")
    assert store.load() == {}
    store.save({"TKO_HEIGHT": 2.0, "CTL_VEL_BW": 2.25})
    assert store.load() == {"TKO_HEIGHT": 2.0, "CTL_VEL_BW": 2.25}
    assert (tmp_path / "p.parm").read_text().startswith("# ofnav onboard parameters")
    assert parse_parameters("A 1\n# c\n\nB,2.5  # trailing\n", "f") == {"A": 1.0, "B": 2.5}
    assert parse_parameters(format_parameters({"X": 0.1 + 0.2}), "f") == {"X": 0.1 + 0.2}


@pytest.mark.parametrize(
    ("text", "words"),
    [("A\n", "f:1: expected 'NAME VALUE'"), ("A 1\nB x\n", "f:2: B: 'x'"), ("A inf\n", "not a finite")],
)
def test_a_bad_file_line_is_named(text: str, words: str) -> None:
    with pytest.raises(StoreError, match=words):
        parse_parameters(text, "f")


def test_a_file_that_cannot_be_written_says_so_and_keeps_the_old_one(tmp_path: Path) -> None:
    missing = ParameterFile(tmp_path / "no" / "such" / "folder" / "p.parm")
    with pytest.raises(StoreError, match="cannot write beside"):
        missing.save({"A": 1.0})
    # The rename over the old file fails (here: a folder is in the way): nothing is left half-written.
    blocked = tmp_path / "blocked.parm"
    blocked.mkdir()
    (blocked / "keep").write_text("x")
    with pytest.raises(StoreError, match="cannot write"):
        ParameterFile(blocked).save({"A": 2.0})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocked.parm"]


# --- the wire ----------------------------------------------------------------------------------------


def test_int32_values_travel_bytewise_and_reals_as_themselves() -> None:
    for value in (0, 1, -7, 255, 2**31 - 1):
        carried = encode_value(ParamKind.INT32, value)
        # The float's four bytes are the int32's (PX4's encoding, MAVSDK's for a generic autopilot).
        assert struct.pack("<f", carried) == struct.pack("<i", value)
        assert decode_value(mavlink.MAV_PARAM_TYPE_INT32, carried) == value
    assert encode_value(ParamKind.REAL32, 0.25) == 0.25
    assert decode_value(mavlink.MAV_PARAM_TYPE_UINT8, struct.unpack("<f", bytes([200, 0, 0, 0]))[0]) == 200
    with pytest.raises(ValueError, match="MAV_PARAM_TYPE_REAL64 is not supported"):
        decode_value(mavlink.MAV_PARAM_TYPE_REAL64, 1.0)


def test_param_names_stop_at_the_first_nul() -> None:
    assert param_name("RATE\x00\x00junk") == "RATE"
    assert param_name(b"SIXTEEN_CHARS_AB") == "SIXTEEN_CHARS_AB"


def service(store: MemoryStore | None = None) -> ParameterService:
    return ParameterService(table(), store or MemoryStore(), values_per_tick=2)


def values(messages: list[mavlink.MAVLink_message]) -> list[tuple[str, float, int]]:
    out = []
    for m in messages:
        assert isinstance(m, mavlink.MAVLink_param_value_message)
        assert m.param_count == len(SPECS)
        out.append((param_name(m.param_id), decode_value(m.param_type, m.param_value), m.param_index))
    return out


def test_a_list_is_paced_and_starts_again_on_a_new_request() -> None:
    s = service()
    assert s.step() == []
    s.on_request_list()
    assert values(s.step()) == [("RATE", 0.5, 0), ("COUNT", 3.0, 1)]
    s.on_request_list()  # asked again mid-way: from the start
    assert values(s.step()) == [("RATE", 0.5, 0), ("COUNT", 3.0, 1)]
    assert values(s.step()) == [("ENABLED", 1.0, 2), ("GAIN", 1.0, 3)]
    assert s.step() == [] and not s.listing and s.lists_requested == 2


def read(name: str = "", index: int = -1) -> mavlink.MAVLink_param_request_read_message:
    return mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), index)


def test_read_by_name_and_by_index_and_what_is_not_there() -> None:
    s = service()
    assert values(s.on_request_read(read("COUNT")).messages) == [("COUNT", 3.0, 1)]
    assert values(s.on_request_read(read("ignored", 3)).messages) == [("GAIN", 1.0, 3)]
    missing = s.on_request_read(read("NOPE"))
    assert missing.messages == [] and missing.text == "no parameter 'NOPE'"
    assert s.on_request_read(read(index=9)).text == "no parameter with index 9 (4 parameters)"


def set_message(
    name: str, value: float, kind: ParamKind = ParamKind.REAL32
) -> mavlink.MAVLink_param_set_message:
    return mavlink.MAVLink_param_set_message(
        1, 1, name.encode(), encode_value(kind, value), kind.mav_param_type
    )


def test_set_accepted_answers_the_new_value_and_keeps_it() -> None:
    store = MemoryStore()
    s = service(store)
    reply = s.on_set(set_message("RATE", 1.25))
    assert values(reply.messages) == [("RATE", 1.25, 0)] and reply.text == ""
    assert reply.changed is SPECS[0] and store.values == {"RATE": 1.25}
    count = s.on_set(set_message("COUNT", 7, ParamKind.INT32))
    assert values(count.messages) == [("COUNT", 7.0, 1)] and store.values == {"RATE": 1.25, "COUNT": 7.0}
    # An INT32 parameter set as a REAL32 whole number is taken too.
    assert values(s.on_set(set_message("COUNT", 6.0)).messages) == [("COUNT", 6.0, 1)]
    later = s.on_set(set_message("GAIN", 2.0))
    assert (
        later.severity == mavlink.MAV_SEVERITY_NOTICE
        and later.text == "GAIN set to 2: flown at the next restart"
    )
    assert (s.sets_accepted, s.sets_refused) == (4, 0)


def test_set_refused_answers_the_current_value_and_why() -> None:
    store = MemoryStore()
    s = service(store)
    reply = s.on_set(set_message("RATE", 50.0))
    assert values(reply.messages) == [("RATE", 0.5, 0)]
    assert reply.text == "parameter refused: RATE: 50 is outside [0.1, 10] m/s"
    assert reply.severity == mavlink.MAV_SEVERITY_WARNING and reply.changed is None
    half = s.on_set(set_message("COUNT", 2.5))
    assert values(half.messages) == [("COUNT", 3.0, 1)] and "whole number" in half.text
    wide = s.on_set(mavlink.MAVLink_param_set_message(1, 1, b"RATE", 1.0, mavlink.MAV_PARAM_TYPE_INT64))
    assert values(wide.messages) == [("RATE", 0.5, 0)] and "INT64 is not supported" in wide.text
    unknown = s.on_set(set_message("NOPE", 1.0))
    assert unknown.messages == [] and unknown.text == "no parameter 'NOPE'"
    assert store.saves == 0 and s.sets_refused == 4


class ReadOnlyStore(MemoryStore):
    def save(self, values: object) -> None:
        raise StoreError("cannot write /etc/p.parm: Read-only file system")


def test_a_value_that_cannot_be_kept_is_still_flown_and_the_operator_told() -> None:
    s = ParameterService(table(), ReadOnlyStore())
    reply = s.on_set(set_message("RATE", 2.0))
    assert values(reply.messages) == [("RATE", 2.0, 0)] and reply.changed is SPECS[0]
    assert reply.text == "RATE set but not kept: cannot write /etc/p.parm: Read-only file system"
