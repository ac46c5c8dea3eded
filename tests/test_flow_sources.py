"""Frame sources (ground.sources) and ``ofnav flow`` (ofnav.cli.flow), on files made here (no network)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from ground.sources import (
    CaptureSource,
    ImageFolderSource,
    VideoTopicSource,
    open_source,
    to_camera_image,
)
from ofnav.cli import main
from protocol.conventions import rotation_from_euler_321
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.video import VideoFrame, encode_frame
from sim.camera import CameraRenderer, RenderParams
from tests.flow_scenes import CAMERA, grass


def test_images_are_converted_to_the_camera_format() -> None:
    colour = np.zeros((272, 640, 3), dtype=np.uint8)
    colour[:, 320:] = (0, 0, 255)  # red on the right half
    grey = to_camera_image(colour)
    assert grey.shape == (240, 320) and grey.dtype == np.uint8
    assert grey[:, :100].max() == 0 and grey[:, -100:].min() > 50  # centre crop kept both halves
    deep = (np.arange(240 * 320, dtype=np.uint16).reshape(240, 320) * 3) % 65535
    assert to_camera_image(deep).dtype == np.uint8
    with pytest.raises(ValueError):
        to_camera_image(np.zeros((0, 5), np.uint8))
    with pytest.raises(ValueError):
        to_camera_image(np.zeros((24, 32), np.float64))


def moving_frames(n: int, speed_mps: float = 0.3, rate_hz: float = 25.0) -> list[np.ndarray]:
    renderer = CameraRenderer(CAMERA, grass(), RenderParams(noise_sigma_dn=1.0))
    R = rotation_from_euler_321(0.0, 0.0, 0.3).as_matrix()
    rng = np.random.default_rng(0)
    return [renderer.render(R, np.array([k * speed_mps / rate_hz, 0.1, -1.5]), rng) for k in range(n)]


def test_a_folder_of_images_in_natural_order(tmp_path: Path) -> None:
    images = moving_frames(4)
    for k, image in enumerate(images):
        cv2.imwrite(str(tmp_path / f"frame{k * 5}.png"), image)  # frame0, frame5, frame10, frame15
    (tmp_path / "frame99.png").write_bytes(b"not an image")
    (tmp_path / "notes.txt").write_text("ignored")
    source = open_source(str(tmp_path), rate_hz=20.0)
    assert isinstance(source, ImageFolderSource)
    got = list(source)
    assert [f.time_us for f in got] == [0, 50_000, 100_000, 150_000]
    assert all(np.array_equal(f.pixels, images[k]) for k, f in enumerate(got))
    assert source.stats.bad == 1 and source.ended


def write_video(path: Path, images: list[np.ndarray], fps: float = 25.0) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (320, 240), isColor=True)
    assert writer.isOpened()
    for image in images:
        writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()


def test_a_video_file_with_its_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    write_video(path, moving_frames(10))
    source = open_source(str(path))
    assert isinstance(source, CaptureSource)
    got = list(source)
    assert len(got) == 10
    assert [f.time_us for f in got] == [40_000 * k for k in range(10)]
    assert got[0].pixels.shape == (240, 320)


def test_missing_sources_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        open_source(str(tmp_path / "nothing.mp4"))
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(OSError):
        open_source(str(bad))


def test_the_video_topic_source_queues_decoded_frames() -> None:
    clock = SimClock()
    bus = InMemoryBus(clock)
    source = VideoTopicSource(bus, "ofnav/1/video", max_queued=2)
    image = np.zeros((240, 320), dtype=np.uint8)
    for k in range(3):
        bus.publish("ofnav/1/video", encode_frame(VideoFrame(40_000 * k, k, image)))
    bus.publish("ofnav/1/video", b"OFVF garbage")
    bus.deliver_due(0)
    got = list(source)
    assert [f.seq for f in got] == [1, 2]  # the oldest was dropped for the newest
    assert source.overflowed == 1 and source.stats.bad == 1


def test_ofnav_flow_runs_on_a_video_and_writes_vectors_and_a_strip(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    video = tmp_path / "clip.avi"
    write_video(video, moving_frames(30))  # 0.3 m/s east at 1.5 m: 60 px/s in the image
    out = tmp_path / "out"
    assert main(["flow", str(video), "--out", str(out), "--format", "jsonl", "--strip", "4"]) == 0
    assert "flow fields" in capsys.readouterr().out
    lines = [json.loads(line) for line in (out / "vectors.jsonl").read_text().splitlines()]
    assert len(lines) == 11  # 1.16 s of frames at 10 Hz
    assert {line["time_us"] - line["time_prev_us"] for line in lines} == {80_000, 120_000}
    flows = np.array([[line["flow_x_pxps"], line["flow_y_pxps"]] for line in lines], dtype=float)
    speed = np.nanmedian(np.hypot(flows[:, 0], flows[:, 1]))
    assert speed == pytest.approx(60.0, rel=0.1)
    assert (out / "strip.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fields"] == 11 and summary["valid_fraction"] > 0.8


def test_ofnav_flow_writes_csv_and_uses_camera_rates(tmp_path: Path) -> None:
    video = tmp_path / "clip.avi"
    write_video(video, moving_frames(12))
    rates = tmp_path / "gyro.csv"
    rates.write_text("# time_s, wx, wy, wz\n0.0, 0.0, 0.0, 0.0\n1.0, 0.0, 0.0, 0.0\n")
    out = tmp_path / "out"
    assert main(["flow", str(video), "--out", str(out), "--gyro-csv", str(rates)]) == 0
    rows = (out / "vectors.csv").read_text().splitlines()
    assert rows[0].startswith("pair,time_us,time_prev_us,region")
    assert len(rows) == 1 + 9 * 4
    assert all(row.endswith(",ROTATION") for row in rows[1:])


def test_ofnav_flow_reports_a_bad_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["flow", str(tmp_path / "missing.avi"), "--out", str(tmp_path / "o")]) == 2
    assert "no such video file" in capsys.readouterr().err
