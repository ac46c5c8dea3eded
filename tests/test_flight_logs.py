"""What a flight leaves for its replay: the frames file (its round trip, which frames it keeps, what
of a damaged one is still read), the tlog read back record by record (and past damage), and the
ground process's recording of what its node sends and handles."""

from __future__ import annotations

import itertools
import struct
from pathlib import Path

import numpy as np
import pytest

from ground.flight_log import FRAMES_NAME, TLOG_NAME, GroundFlightLog, RecordingBus
from ground.node import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from protocol.ground_map import GroundMap, encode_ground_map
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import FlowFieldMessage, PredictionMode
from protocol.mavlink.tlog import SIM_EPOCH_UNIX_US, TlogWriter, packet_header, read_tlog
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.topics import Topics
from protocol.video import VideoFrame, encode_frame
from protocol.video_log import (
    FRAMES_ALONE_PERIOD_US,
    FrameEncoding,
    FramesRecorder,
    VideoLogError,
    VideoLogWriter,
    read_video_log,
)

EPOCH_US = SIM_EPOCH_UNIX_US


def textured(seed: int, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    """A grey image with structure at several scales (what JPEG meets in flight)."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (shape[0] // 8, shape[1] // 8)).astype(float)
    image = np.kron(coarse, np.ones((8, 8))) * 0.7 + rng.normal(0, 12, shape) + 40
    return np.clip(image, 0, 255).astype(np.uint8)


def frame(seq: int, time_us: int | None = None) -> VideoFrame:
    return VideoFrame(time_us=seq * 40_000 if time_us is None else time_us, seq=seq, pixels=textured(seq))


# --- the frames file -------------------------------------------------------------------------------------


def test_frames_and_ground_maps_round_trip_png_exactly_and_jpeg_within_its_quality(tmp_path: Path) -> None:
    path = tmp_path / "flight.frames"
    ground_map = GroundMap(textured(9, (48, 64)), 0.04, (10.0, -12.0), seq=3)
    writer = VideoLogWriter(path, EPOCH_US)
    writer.write_frame(1_000, frame(1), FrameEncoding.PNG)
    writer.write_ground_map(1_500, encode_ground_map(ground_map))
    writer.write_frame(2_000, frame(2), FrameEncoding.JPEG, 90)
    writer.write_frame(3_000, frame(3), FrameEncoding.JPEG, 40)
    writer.close()
    log = read_video_log(path)
    assert log.epoch_us == EPOCH_US and not log.truncated and log.problem == ""
    assert [(f.arrival_us, f.time_us, f.seq) for f in log.frames] == [
        (1_000, 40_000, 1),
        (2_000, 80_000, 2),
        (3_000, 120_000, 3),
    ]
    assert [(f.encoding, f.quality) for f in log.frames] == [
        (FrameEncoding.PNG, 0),
        (FrameEncoding.JPEG, 90),
        (FrameEncoding.JPEG, 40),
    ]
    assert np.array_equal(log.frames[0].decode().pixels, frame(1).pixels)
    error_90 = np.abs(log.frames[1].decode().pixels.astype(int) - frame(2).pixels).mean()
    error_40 = np.abs(log.frames[2].decode().pixels.astype(int) - frame(3).pixels).mean()
    assert 0 < error_90 < 4.0 < error_40 < 12.0  # lossy, the more so at the lower quality
    assert len(log.frames[2].data) < len(log.frames[1].data) < len(log.frames[0].data)
    assert [g.arrival_us for g in log.ground_maps] == [1_500]
    assert log.ground_maps[0].payload == encode_ground_map(ground_map)
    assert writer.bytes_written == path.stat().st_size


def test_the_recorder_keeps_the_frame_each_flow_field_names_and_the_frames_alone_twice_a_second(
    tmp_path: Path,
) -> None:
    path = tmp_path / "flight.frames"
    recorder = FramesRecorder(VideoLogWriter(path, EPOCH_US), FrameEncoding.PNG)
    # 25 Hz video; the flow names frames 3, 5 and 8 (pairs 0-3, 3-5, 5-8), then stops for 2 s.
    named = {3, 5, 8}
    for seq in range(0, 60):
        recorder.on_frame(seq * 40_000 + 100, frame(seq))
        if seq in named:
            recorder.on_flow_field(seq * 40_000)
    recorder.on_flow_field(999_999_999)  # a field whose frame never came
    map_payload = encode_ground_map(GroundMap(textured(1, (16, 16)), 0.1, (0.0, 0.0), seq=1))
    recorder.on_ground_map(5, map_payload)
    recorder.on_ground_map(6, map_payload)  # the simulator repeats it: kept once
    recorder.on_ground_map(7, b"not a map")
    recorder.close()
    log = read_video_log(path)
    kept = [f.seq for f in log.frames]
    # Frame 0 went before any field named one (a frame alone); then the named frames; then, the flow
    # gone, the first frame at least 0.5 s after the last kept (13 frames at 25 Hz) as the frames fall
    # out of the recorder's hold (the last 8 are still held at the end: not kept).
    assert kept == [0, 3, 5, 8, 21, 34, 47]
    alone = np.diff([f.time_us for f in log.frames[3:]])
    assert np.all((alone >= FRAMES_ALONE_PERIOD_US) & (alone < FRAMES_ALONE_PERIOD_US + 40_000))
    assert [f.arrival_us for f in log.frames] == sorted(f.arrival_us for f in log.frames)
    assert log.frames[1].arrival_us == 3 * 40_000 + 100  # when the ground had it, not when named
    assert recorder.fields_without_frame == 1
    assert [g.arrival_us for g in log.ground_maps] == [5]


def test_a_damaged_frames_file_keeps_what_comes_before_the_damage_and_says_why(tmp_path: Path) -> None:
    path = tmp_path / "flight.frames"
    writer = VideoLogWriter(path, EPOCH_US)
    for seq in range(3):
        writer.write_frame(seq, frame(seq), FrameEncoding.PNG)
    writer.close()
    data = path.read_bytes()
    # An unknown record kind in the middle is skipped; the end cut inside the last frame.
    unknown = struct.pack("<BIq", 99, 4, 0) + b"abcd"
    first_end = 20 + 13 + 14 + len(read_video_log(path).frames[0].data)
    damaged = tmp_path / "damaged.frames"
    damaged.write_bytes(data[:first_end] + unknown + data[first_end:-100])
    log = read_video_log(damaged)
    assert [f.seq for f in log.frames] == [0, 1]
    assert log.unknown_records == 1 and log.truncated
    assert "unknown kind 99" in log.problem
    # An image that does not decode says so when it is decoded.
    garbled = tmp_path / "garbled.frames"
    garbled.write_bytes(data[: 20 + 13 + 14] + b"\x00" * 200 + data[20 + 13 + 14 + 200 :])
    with pytest.raises(VideoLogError, match="not a PNG image"):
        read_video_log(garbled).frames[0].decode()
    for bad, why in ((b"", "shorter"), (b"NOTFRAMES" + bytes(20), "not a frames file")):
        (tmp_path / "bad.frames").write_bytes(bad)
        with pytest.raises(VideoLogError, match=why):
            read_video_log(tmp_path / "bad.frames")
    with pytest.raises(VideoLogError, match="cannot read"):
        read_video_log(tmp_path / "missing.frames")


# --- the tlog, read back ---------------------------------------------------------------------------------


def packets(n: int, signed: bool = False) -> list[bytes]:
    key = bytes(range(32)) if signed else None
    codec = MavlinkCodec(1, 1, signing_key=key, signing_timestamp=lambda: 1)
    return [
        codec.encode(mavlink.MAVLink_attitude_message(i + 1, 0.1 * (i + 1), 0.2, 0.3, 0.4, 0.5, 0.6))
        for i in range(n)
    ]


def test_a_tlog_reads_back_record_by_record_signed_or_not(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    written = packets(5) + packets(5, signed=True)
    with TlogWriter(path) as tlog:
        for i, packet in enumerate(written):
            tlog.write(i * 1000, packet)
    read = read_tlog(path)
    assert len(read) == 10 and read.skips == 0 and not read.truncated and read.problem == ""
    assert [read.packet(i) for i in range(10)] == written
    assert read.stamps_us.tolist() == [EPOCH_US + i * 1000 for i in range(10)]
    assert packet_header(read.packet(0)) == (1, 1, mavlink.MAVLINK_MSG_ID_ATTITUDE)


def test_damage_in_a_tlog_is_skipped_and_counted_and_the_records_after_it_are_read(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    written = packets(6)
    with TlogWriter(path) as tlog:
        for i, packet in enumerate(written):
            tlog.write(i * 1000, packet)
    data = path.read_bytes()
    starts = [int(offset) - 8 for offset in read_tlog(path).offsets] + [len(data)]
    record = [data[a:b] for a, b in itertools.pairwise(starts)]
    junk = bytes(np.random.default_rng(3).integers(0, 256, 300, dtype=np.uint8))
    broken = record[3][:8] + b"\x00" + record[3][9:]  # not a MAVLink start marker after the stamp
    damaged = b"".join([record[0], record[1], junk, record[2], broken, record[4], record[5][:-5]])
    (tmp_path / "damaged.tlog").write_bytes(damaged)
    read = read_tlog(tmp_path / "damaged.tlog")
    assert [read.packet(i) for i in range(len(read))] == [written[i] for i in (0, 1, 2, 4)]
    assert read.skips == 2 and read.skipped_bytes == 300 + len(record[3]) + len(record[5]) - 5
    assert read.truncated and "not tlog records" in read.problem
    (tmp_path / "junk.tlog").write_bytes(junk)
    nothing = read_tlog(tmp_path / "junk.tlog")
    assert len(nothing) == 0 and nothing.skipped_bytes == 300


# --- the ground process's recording ------------------------------------------------------------------


def test_the_ground_records_what_it_sends_and_handles_once_with_the_frames_its_flow_names(
    tmp_path: Path,
) -> None:
    clock = SimClock()
    topics = Topics()
    log = GroundFlightLog(tmp_path, clock, topics)
    bus = InMemoryBus(clock)
    recorded = RecordingBus(bus, log.record)
    received: list[bytes] = []
    recorded.subscribe(topics.downlink, received.append)
    recorded.subscribe(topics.downlink, received.append)  # a second subscriber: recorded once
    recorded.subscribe(topics.video, lambda payload: None)
    vehicle = packets(3)
    ground = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    for i in (1, 2, 3):
        clock.advance_to(100_000 * i)
        frame_time_us = 100_000 * i - 40_000
        bus.publish(topics.downlink, vehicle[i - 1])  # from the vehicle, through the link
        bus.publish(topics.video, encode_frame(frame(i, frame_time_us)))
        bus.deliver_due(clock.now_us())
        named_us = frame_time_us + 1 if i == 1 else frame_time_us  # the first names no frame
        field = FlowFieldMessage(
            named_us,
            named_us - 40_000,
            i,
            np.zeros((9, 2)),
            np.full((9, 2), np.nan),
            np.zeros(9, np.uint8),
            np.zeros(9, np.uint8),
            np.zeros(9, np.uint8),
            PredictionMode.NONE,
        )
        recorded.publish(topics.uplink, ground.encode(field.to_message()))
    log.close()
    assert received == [p for p in vehicle for _ in range(2)]
    tlog = read_tlog(tmp_path / TLOG_NAME)
    headers = [packet_header(tlog.packet(i)) for i in range(len(tlog))]
    assert [h.system for h in headers if h is not None] == [1, GCS_SYSTEM_ID] * 3
    video = read_video_log(tmp_path / FRAMES_NAME)
    # Frame 1, which no field named, was the first frame: kept as a frame alone; 2 and 3 as named.
    assert [f.seq for f in video.frames] == [1, 2, 3]
    assert log.frames.fields_without_frame == 1
    # One time base: the tlog's stamps are the frames file's epoch plus the ground's clock.
    clock_us = [100_000, 100_000, 200_000, 200_000, 300_000, 300_000]
    assert (tlog.stamps_us - video.epoch_us).tolist() == clock_us
    assert [f.arrival_us for f in video.frames] == [100_000, 200_000, 300_000]
    log.record(topics.downlink, vehicle[0])  # after close: nothing, no error
