"""The camera render worker (a child process) and render thread draw exactly what an in-process renderer
draws, and fail loudly."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.camera import CameraModel
from sim.camera import CameraRenderer, RenderParams, frame_noise_rng
from sim.render_worker import RenderThread, RenderWorker
from sim.world import make_ground

SEEDS = np.random.SeedSequence(42).spawn(2)
RENDERERS = pytest.mark.parametrize("renderer", [RenderWorker, RenderThread], ids=["child", "thread"])


def poses(n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    out = []
    for i in range(n):
        c, s = np.cos(0.1 * i), np.sin(0.1 * i)
        R_WB = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out.append(
            (R_WB, np.array([0.05 * i, 0.0, -1.5]), np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, 0.1]))
        )
    return out


@RENDERERS
def test_worker_frames_equal_in_process_frames(renderer: type[RenderWorker | RenderThread]) -> None:
    camera, params = CameraModel(), RenderParams(blur_samples=2)
    local = CameraRenderer(camera, make_ground("grass", np.random.default_rng(SEEDS[0])), params)
    worker = renderer(camera, "grass", SEEDS[0], params, SEEDS[1], slots=2)
    try:
        tickets, expected = [], []
        # Frames 3, 4, 7, ... : each frame's noise is its own, whichever frames come before it.
        for seq, pose in zip((3, 4, 7, 8, 9, 12), poses(6), strict=True):
            tickets.append(worker.submit(seq, *pose))
            expected.append(local.render_moving(*pose, frame_noise_rng(SEEDS[1], seq)))
            if len(tickets) == 2:  # two in flight, as in a flight with a one-frame video latency
                np.testing.assert_array_equal(worker.result(tickets.pop(0)), expected.pop(0))
        for ticket, image in zip(tickets, expected, strict=True):
            np.testing.assert_array_equal(worker.result(ticket), image)
    finally:
        worker.close()


@RENDERERS
def test_worker_reports_a_failed_render_and_keeps_order(renderer: type[RenderWorker | RenderThread]) -> None:
    worker = renderer(CameraModel(), "grass", SEEDS[0], RenderParams(), SEEDS[1])
    try:
        below_ground = (np.eye(3), np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))
        ticket = worker.submit(0, *below_ground)
        with pytest.raises(RuntimeError, match=r"camera (worker|render) failed: ValueError"):
            worker.result(ticket)
        with pytest.raises(ValueError, match="in order"):
            worker.result(ticket + 5)
        with pytest.raises(RuntimeError, match="in flight"):
            for seq, pose in enumerate(poses(5), start=1):
                worker.submit(seq, *pose)
    finally:
        worker.close()
    if isinstance(worker, RenderWorker):
        assert worker._process.poll() is not None  # the child is gone
    else:
        assert not worker._thread.is_alive()  # the thread is gone
        with pytest.raises(RuntimeError, match="closed"):
            worker.submit(9, *poses(1)[0])
