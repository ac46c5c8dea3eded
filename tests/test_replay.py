"""The replay of a recorded flight (``ofnav replay``): a lockstep flight's tlog and frames played into a
ground node give the panel's feed the snapshots and camera views the live ground station had; seeks
rebuild that state; the replay clock plays, pauses, changes speed and seeks as told; the player
drives it on a wall clock, and the panel follows it; a missing or damaged recording is said so, with
counts."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ground.gcs.feed import CameraView, PanelFeed, Snapshot
from ground.gcs.panel import GcsPanel, PanelConfig
from ofnav.cli import main
from ofnav.flight import Flight
from ofnav.replay import (
    EventKind,
    Replay,
    ReplayClock,
    ReplayError,
    ReplayPlayer,
    Stream,
    classify,
    load_recording,
)
from ofnav.scenarios.spec import load_scenario
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.tlog import packet_header
from protocol.runtime.realtime import Delivery, Inbox
from protocol.video_log import FRAMES_ALONE_PERIOD_US, FrameEncoding, VideoLogWriter
from tests.gcs_browser import free_tcp_port

DURATION_S = 12.0
STEP_US = 20_000
SNAPSHOT_US = 100_000
#: What a replay cannot have as the live ground station had it: the operator core's command log (the
#: replay shows what the radio carried, not who asked for it), the radio codec's own counts (the
#: replay decodes without the key), the frames received (the frames file holds the flow's frames
#: only, 10 of the 25 a second) and the ground map (a lockstep simulator sends none: the recorder
#: writes it for the replay).
NOT_REPLAYED = {"commands", "radio", "frames_received", "ground_map"}


@dataclass
class Watched:
    """What a panel would have taken from a feed, in order."""

    snapshots: list[Snapshot] = field(default_factory=list)
    views: list[CameraView] = field(default_factory=list)

    def drain(self, feed: PanelFeed) -> None:
        while feed.snapshots:
            self.snapshots.append(feed.snapshots.popleft())
        while feed.camera_views:
            self.views.append(feed.camera_views.popleft())

    def snapshot_at(self, time_us: int) -> Snapshot:
        return next(s for s in self.snapshots if s.time_us == time_us)


@dataclass
class LiveFlight:
    out: Path
    watched: Watched
    vehicle_packets: int


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> LiveFlight:
    """A 12 s take-off and hover in lockstep, with a panel's feed on its ground node (snapshots at
    10 Hz after everything due then, as the replay takes them); the radio without latency, so that
    what the recorder taps is what the ground receives when it does. Frames in PNG: exact."""
    scenario = load_scenario("hover").with_duration(DURATION_S)
    scenario = replace(scenario, links=replace(scenario.links, radio_latency_ms=0.0))
    out = tmp_path_factory.mktemp("live")
    flight = Flight(scenario, out, plots=False)
    assert flight.recorder.frames is not None
    flight.recorder.frames.encoding = FrameEncoding.PNG
    feed = PanelFeed(flight.ground, lambda function: None)
    watched = Watched()
    for t in range(0, round(DURATION_S * 1e6) + 1, STEP_US):
        flight.runner.run_until(t)
        if t % SNAPSHOT_US == 0:
            feed.capture(t)
        watched.drain(feed)
    flight.run()
    return LiveFlight(out, watched, flight.ground.radio.stats.received)


def same(a: Any, b: Any) -> bool:
    """Equal values, arrays and NaNs included, through dataclasses and tuples."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        )
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=np.asarray(a).dtype.kind == "f"))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def differences(live: Snapshot, replayed: Snapshot, ignore: set[str]) -> list[str]:
    return [
        f.name
        for f in dataclasses.fields(Snapshot)
        if f.name not in ignore and not same(getattr(live, f.name), getattr(replayed, f.name))
    ]


def replay_all(out: Path) -> tuple[Replay, Watched]:
    replay = Replay(load_recording(out / "flight.tlog"))
    replayed = Watched()
    for t in range(0, round(DURATION_S * 1e6) + 1, STEP_US):
        replay.advance_to(t)
        replayed.drain(replay.feed)
    return replay, replayed


def test_a_lockstep_flight_replays_into_the_panel_feed_as_the_live_ground_station_had_it(
    live: LiveFlight,
) -> None:
    replay, replayed = replay_all(live.out)
    recorded = live.watched
    assert [s.time_us for s in replayed.snapshots] == [s.time_us for s in recorded.snapshots]
    for live_snapshot, replayed_snapshot in zip(recorded.snapshots, replayed.snapshots, strict=True):
        assert differences(live_snapshot, replayed_snapshot, NOT_REPLAYED) == [], live_snapshot.time_us
    # Not a still life: the vehicle took off and hovered, the flow ran, GPS and truth came.
    modes = [s.mode for s in replayed.snapshots]
    assert {"DISARMED", "IDLE", "TAKEOFF", "HOVER"} <= set(modes)
    last = replayed.snapshots[-1]
    assert last.truth_position_ned_m is not None and last.truth_position_ned_m[2] < -1.3
    assert last.flow_rate_hz == pytest.approx(10.0, abs=0.2) and last.gps_ned_m is not None
    # The radio as it was recorded: signed (the replay itself verifies nothing), every vehicle packet.
    assert last.signed and last.radio["received"] == live.vehicle_packets
    assert last.ground_map is not None and recorded.snapshots[-1].ground_map is None
    # The camera view: each flow field with the frame it was measured on and the vehicle's prediction.
    assert len(replayed.views) == len(recorded.views) > 100
    for live_view, replayed_view in zip(recorded.views, replayed.views, strict=True):
        if live_view.positions_px is not None:
            # The flow as OFNAV_FLOW_FIELD carried it: float32.
            assert live_view.flow_pxps is not None and replayed_view.flow_pxps is not None
            np.testing.assert_allclose(replayed_view.flow_pxps, live_view.flow_pxps, rtol=1e-6, atol=1e-6)
            assert same(replace(live_view, flow_pxps=None), replace(replayed_view, flow_pxps=None))
        else:
            # No flow yet: the live panel showed its latest frame, the replay the latest one kept (at
            # most one every 0.5 s while no flow field names one).
            assert replayed_view.positions_px is None and replayed_view.seq == live_view.seq
            assert 0 <= live_view.time_us - replayed_view.time_us <= FRAMES_ALONE_PERIOD_US
    shown = sum(v.positions_px is not None for v in replayed.views)
    assert shown == replay.session.counts.flow_fields > 100
    assert sum(v.prediction is not None for v in replayed.views) > 90


def test_a_seek_back_rebuilds_the_ground_node_and_a_seek_forward_plays_on(live: LiveFlight) -> None:
    recorded = live.watched
    replay = Replay(load_recording(live.out / "flight.tlog"))
    replay.advance_to(11_000_000)
    first_feed = replay.feed
    replay.seek(6_000_000)
    assert replay.generation == 1 and replay.feed is not first_feed and replay.position_us == 6_000_000
    back = replay.feed.snapshots[-1]
    assert back.time_us == 6_000_000
    assert differences(recorded.snapshot_at(6_000_000), back, NOT_REPLAYED) == []
    # The snapshots before it are there for the plots; the camera view is the one of just before.
    assert replay.feed.snapshots[0].time_us == 0 and len(replay.feed.snapshots) == 61
    view = replay.feed.camera_views[-1]
    assert 5_900_000 <= view.time_us <= 6_000_000
    assert same(view.pixels, next(v for v in recorded.views if v.time_us == view.time_us).pixels)
    replay.seek(9_000_000)
    assert replay.generation == 1 and replay.feed.snapshots[-1].time_us == 9_000_000
    assert differences(recorded.snapshot_at(9_000_000), replay.feed.snapshots[-1], NOT_REPLAYED) == []
    replay.seek(-5_000_000)
    assert replay.position_us == replay.recording.start_us and replay.generation == 2
    replay.seek(10**12)
    assert replay.position_us == replay.recording.end_us


def test_each_vehicle_message_played_goes_to_the_endpoint_in_order(live: LiveFlight) -> None:
    recording = load_recording(live.out / "flight.tlog")
    received: list[mavlink.MAVLink_message] = []

    class Endpoint:
        def from_vehicle(self, message: mavlink.MAVLink_message) -> None:
            received.append(message)

    replay = Replay(recording, sink=Endpoint())
    replay.advance_to(recording.end_us)
    assert len(received) == recording.summary.records_by_stream["VEHICLE"] == live.vehicle_packets
    assert {m.get_srcSystem() for m in received} == {1}
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "OFNAV_FLOW_PREDICTION"} <= {
        m.get_type() for m in received
    }
    # A seek does not flood the endpoint with the flight up to it: only its last second is played.
    received.clear()
    replay.seek(5_000_000)
    times = [m.time_boot_ms for m in received if isinstance(m, mavlink.MAVLink_attitude_message)]
    assert times and min(times) >= 3_990


def test_the_streams_are_told_apart_by_source_and_message(live: LiveFlight) -> None:
    recording = load_recording(live.out / "flight.tlog")
    tlog = recording.tlog
    kinds: dict[tuple[int, int, str], set[Stream]] = {}
    for i in range(len(tlog)):
        packet = tlog.packet(i)
        header = packet_header(packet)
        assert header is not None
        name = mavlink.mavlink_map[header.message_id].msgname
        kinds.setdefault((header.system, header.component, name), set()).add(classify(packet, 1))
    assert kinds[(1, 200, "OFNAV_SIM_TRUTH")] == kinds[(1, 200, "GPS_RAW_INT")] == {Stream.TRUTH}
    assert kinds[(1, 200, "HIGHRES_IMU")] == kinds[(1, 1, "OFNAV_ACTUATOR_WRENCH")] == {Stream.WIRING}
    assert kinds[(1, 1, "HEARTBEAT")] == kinds[(1, 1, "OFNAV_FLOW_PREDICTION")] == {Stream.VEHICLE}
    assert kinds[(255, 190, "OFNAV_FLOW_FIELD")] == kinds[(255, 190, "COMMAND_LONG")] == {Stream.UPLINK}
    # A MAVLink client the ground relays is the uplink too; the vehicle's system is read from the log.
    client = MavlinkCodec(245, 190).encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    assert classify(client, 1) is Stream.UPLINK and classify(b"\x00", 1) is Stream.UNREADABLE
    assert recording.vehicle_system_id == 1
    assert set(recording.kinds.tolist()) == {int(k) for k in EventKind}


# --- the clock and the player --------------------------------------------------------------------------


def test_the_replay_clock_plays_pauses_changes_speed_and_seeks_as_told() -> None:
    clock = ReplayClock(1_000_000, 11_000_000, wall_s=100.0)
    assert clock.position_us(100.0) == 1_000_000
    assert clock.position_us(102.5) == 3_500_000
    clock.pause(103.0)
    assert clock.position_us(110.0) == 4_000_000 and not clock.playing
    clock.set_speed(4.0, 110.0)
    assert clock.position_us(111.0) == 4_000_000  # still paused
    clock.play(111.0)
    assert clock.position_us(112.0) == 8_000_000  # 1 s at 4x
    assert clock.position_us(200.0) == 11_000_000  # stays at the end
    clock.play(201.0)  # at the end: from the start
    assert clock.position_us(201.0) == 1_000_000 and clock.position_us(201.5) == 3_000_000
    clock.set_speed(0.5, 202.0)
    assert clock.position_us(204.0) == 5_000_000 + 1_000_000
    clock.seek(-5_000_000, 210.0)
    assert clock.position_us(210.0) == 1_000_000 and clock.position_us(212.0) == 2_000_000
    clock.seek(99_000_000, 213.0)
    assert clock.position_us(300.0) == 11_000_000
    for speed in (0.0, -1.0, math.nan, 1000.0):
        with pytest.raises(ValueError, match="speed must be between"):
            clock.set_speed(speed, 300.0)
    with pytest.raises(ValueError, match="before it starts"):
        ReplayClock(5, 1)
    assert ReplayClock(0, 10, playing=False, wall_s=0.0).position_us(5.0) == 0


@pytest.fixture
def wall() -> Iterator[list[float]]:
    yield [1000.0]


def test_the_player_plays_the_replay_on_the_wall_clock_and_takes_the_panel_s_controls(
    live: LiveFlight, wall: list[float]
) -> None:
    replay = Replay(load_recording(live.out / "flight.tlog"))
    start = replay.recording.start_us
    player = ReplayPlayer(replay, wall=lambda: wall[0])
    wall[0] += 2.0
    player.step()
    assert replay.position_us == start + 2_000_000 and player.state().position_s == pytest.approx(2.0)
    player.set_speed(4.0)
    wall[0] += 1.0
    player.step()
    assert replay.position_us == start + 6_000_000
    player.pause()
    wall[0] += 5.0
    player.step()
    assert replay.position_us == start + 6_000_000 and not player.state().playing
    player.seek(1.0)
    assert player.state().seeking and player.state().position_s == pytest.approx(1.0)
    wall[0] += 3.0  # the seek takes time: the replay does not count it as played
    player.step()
    state = player.state()
    assert not state.seeking and state.generation == 1 and replay.position_us == start + 1_000_000
    assert player.feed is replay.feed and player.feed.snapshots[-1].time_us == start + 1_000_000
    player.play()
    wall[0] += 1.0
    player.step()
    assert replay.position_us == start + 5_000_000
    wall[0] += 60.0
    player.step()
    assert player.state().at_end and replay.position_us == replay.recording.end_us
    with pytest.raises(ValueError, match="speed"):
        player.set_speed(0.0)
    with pytest.raises(ValueError, match="position"):
        player.seek(math.nan)


def test_the_player_carries_out_its_inbox_s_deliveries_on_its_own_thread(
    live: LiveFlight, wall: list[float]
) -> None:
    inbox = Inbox()
    player = ReplayPlayer(Replay(load_recording(live.out / "flight.tlog")), wall=lambda: wall[0], inbox=inbox)
    taken: list[tuple[str, int]] = []

    def take(n: int) -> None:
        taken.append((threading.current_thread().name, n))

    for n in range(3):  # as a MAVLink endpoint asks the runner to take its clients' messages
        inbox.put(Delivery("mavlink clients", take, n, 0))
    player.start()
    try:
        deadline = time.monotonic() + 10.0
        while len(taken) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        player.stop()
    assert taken == [("replay", 0), ("replay", 1), ("replay", 2)]


# --- what cannot be replayed, and what of it can ------------------------------------------------------


def test_replay_of_a_missing_or_unreadable_tlog_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(tmp_path / "missing.tlog")]) == 2
    assert "missing.tlog: no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8)))
    assert main(["replay", str(junk)]) == 2
    assert "not a tlog with MAVLink records: none of its 4000 bytes" in capsys.readouterr().err
    (tmp_path / "empty.tlog").write_bytes(b"")
    with pytest.raises(ReplayError, match="it is empty"):
        load_recording(tmp_path / "empty.tlog")


def test_a_damaged_recording_replays_what_it_can_and_counts_the_rest(
    live: LiveFlight, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = (live.out / "flight.tlog").read_bytes()
    third = len(data) // 3
    damaged = tmp_path / "flight.tlog"
    damaged.write_bytes(data[:third] + b"\xfd" * 77 + data[third + 500 : -3])
    assert main(["replay", str(damaged), "--summary"]) == 0
    out = capsys.readouterr().out
    assert "not readable:" in out and "the last record cut short" in out
    assert "no frames file" in out and "decoded" in out
    recording = load_recording(damaged)
    assert recording.summary.skips >= 1 and recording.summary.truncated
    replay = Replay(recording)
    replay.advance_to(recording.end_us)
    assert replay.feed.snapshots[-1].mode == "HOVER"
    # Without frames, the flow is shown on grey.
    assert np.all(replay.feed.camera_views[-1].pixels == 128)
    for args, why in (
        (["--speed", "0"], "speed must be between"),
        (["--start", "99"], "outside the recording"),
    ):
        assert main(["replay", str(damaged), *args]) == 2
        assert why in capsys.readouterr().err


def test_a_frames_file_of_another_flight_is_not_used(live: LiveFlight, tmp_path: Path) -> None:
    other = tmp_path / "other.frames"
    writer = VideoLogWriter(other, epoch_us=0)  # another time base: a year 1970 flight
    writer.write_ground_map(0, b"")
    writer.close()
    recording = load_recording(live.out / "flight.tlog", other)
    assert recording.video is None and "another flight" in recording.summary.frames_problem
    missing = load_recording(live.out / "flight.tlog", tmp_path / "missing.frames")
    assert missing.video is None and missing.summary.frames_problem == "no such file"
    # The flight's own, found beside its tlog: the frames and the ground map.
    own = load_recording(live.out / "flight.tlog")
    assert own.video is not None and own.summary.frames == len(own.video.frames) > 100
    assert own.summary.ground_maps == 1


def test_the_panel_follows_the_replay_and_a_new_feed_after_a_seek_back(
    live: LiveFlight, wall: list[float]
) -> None:
    """The panel itself (a viser server on a free local port, no browser): its loop takes the replay's
    snapshots, shows where the replay is, and after a seek back follows the new feed, its plots and
    trails started again; no display error is logged."""
    player = ReplayPlayer(Replay(load_recording(live.out / "flight.tlog")), wall=lambda: wall[0])
    events: list[tuple[str, dict[str, Any]]] = []
    panel = GcsPanel(
        PanelConfig(port=free_tcp_port()),
        player.feed,
        player.replay.camera,
        on_event=lambda event, **fields: events.append((event, fields)),
        replay=player,
    )
    panel.start()
    try:
        wall[0] += 10.0
        player.step()
        deadline = time.monotonic() + 10.0
        while (panel.snapshot is None or panel.snapshot.time_us < 10_000_000) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert panel.snapshot is not None and panel.snapshot.time_us == 10_000_000
        assert len(panel.plots.height) == 101  # every snapshot sampled
        wait = time.monotonic() + 5.0
        while "10.0 of" not in panel.replay_tab.markdown.content and time.monotonic() < wait:
            time.sleep(0.05)
        assert "flight.tlog: 10.0 of 12.0 s, playing at 1x" in panel.replay_tab.markdown.content
        old_feed = player.feed
        player.seek(3.0)
        player.step()
        assert player.feed is not old_feed
        deadline = time.monotonic() + 10.0
        while panel.feed is not player.feed and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        assert panel.feed is player.feed and panel.snapshot is not None
        assert panel.snapshot.time_us == 3_000_000
        assert len(panel.plots.height) == 31  # started again from the new feed's snapshots
    finally:
        panel.stop()
    assert [e for e, _ in events if e == "gcs_error"] == [], events
