"""End to end: the simulator renders the camera off its physics step (a render thread, the default)
and its status says how late each task ran, so that a run's deadlines can be read off its log; the
frames still reach the ground. The figures themselves are bench/realtime_deadlines.py's: a loaded
test machine would make a threshold here flaky."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.e2e_system import System

pytestmark = pytest.mark.e2e


def test_the_sim_renders_on_a_thread_and_reports_its_lateness_per_task(tmp_path: Path) -> None:
    with System(tmp_path) as system:
        assert system.last_logged("sim", "ready")["camera_render"] == "thread"
        start = time.monotonic_ns()
        status = system.wait_status("sim", lambda e: e["runner"]["tasks"]["camera"]["runs"] > 50, 30.0, start)
        for name in ("physics", "imu", "baro", "camera"):
            task = status["runner"]["tasks"][name]
            assert task["p99_late_ms"] is not None and task["p999_late_ms"] >= task["p99_late_ms"]
            assert sum(task["late_hist_ms"].values()) == task["runs"]
        # Every frame rendered went out through the publisher thread, and the ground has them.
        assert status["video_sender"]["dropped"] == 0
        assert status["video_sender"]["queued"] >= status["frames_rendered"] - 2  # two within the latency
        flow_rate_hz = system.ctl.ground_status().flow.rate_hz
        assert flow_rate_hz is not None and flow_rate_hz > 0
