"""The camera renderer in a child process, so that a second core draws the frames.

Rendering a frame is the single largest cost of a lockstep flight (about 1 ms, 25 times per simulated
second). In a child process it overlaps with the rest of the loop: the simulator submits the pose at
the frame's exposure time and collects the image when the frame leaves the video pipeline, 40 ms of
simulated time later. The child builds the same ground and draws from the same seeded generator as an
in-process renderer, and renders in submission order, so a flight's frames are identical either way
(``tests/test_render_worker.py``).

The child is a fresh interpreter (``python -m sim.render_worker``), not a fork (the parent may run
threads: OpenCV's pool, Zenoh) and not multiprocessing's spawn (which re-imports the caller's main
script). Images come back through shared memory (a memfd both map, a ring of slots); poses and replies
go through a socket.
"""

from __future__ import annotations

import argparse
import contextlib
import mmap
import os
import socket
import subprocess
import sys
import traceback
import weakref
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from protocol.camera import CameraModel
from sim.camera import CameraRenderer, RenderParams
from sim.world import make_ground

_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class RenderJob:
    """What the child needs to build its renderer: the inputs an in-process one would get."""

    camera: CameraModel
    ground_name: str
    ground_seed: np.random.SeedSequence
    render: RenderParams
    camera_seed: np.random.SeedSequence
    slots: int

    @property
    def frames_shape(self) -> tuple[int, int, int]:
        """(slots, height, width) of the shared frame ring."""
        return (self.slots, self.camera.height_px, self.camera.width_px)


def _serve(conn: Connection, frames_fd: int) -> None:
    """The child's loop: render each pose into its slot, reply with the ticket (or the error)."""
    job: RenderJob = conn.recv()
    shared = mmap.mmap(frames_fd, int(np.prod(job.frames_shape)))
    os.close(frames_fd)
    try:
        frames = np.ndarray(job.frames_shape, dtype=np.uint8, buffer=shared)
        ground = make_ground(job.ground_name, np.random.default_rng(job.ground_seed))
        renderer = CameraRenderer(job.camera, ground, job.render)
        rng = np.random.default_rng(job.camera_seed)
        conn.send(("ready", None))
        while (request := conn.recv()) is not None:
            ticket, R_WB, p_W, v_W, omega_B = request
            try:
                frames[ticket % job.slots] = renderer.render_moving(R_WB, p_W, v_W, omega_B, rng)
                conn.send((ticket, None))
            except Exception as error:  # reported to the parent, which raises it
                conn.send((ticket, f"{type(error).__name__}: {error}\n{traceback.format_exc()}"))
        del frames
    except EOFError:
        pass  # the parent went away
    finally:
        shared.close()


class RenderWorker:
    """Renders camera frames in a child process, in the order they are submitted.

    Args:
        camera, ground_name, ground_seed, render, camera_seed: as for an in-process renderer
            (``CameraRenderer(camera, make_ground(ground_name, default_rng(ground_seed)), render)``
            drawing its noise from ``default_rng(camera_seed)``).
        slots: frames that may be in flight at once.
    """

    def __init__(
        self,
        camera: CameraModel,
        ground_name: str,
        ground_seed: np.random.SeedSequence,
        render: RenderParams,
        camera_seed: np.random.SeedSequence,
        slots: int = 4,
    ) -> None:
        self._slots = slots
        job = RenderJob(camera, ground_name, ground_seed, render, camera_seed, slots)
        size = int(np.prod(job.frames_shape))
        frames_fd = os.memfd_create("ofnav-camera-frames")
        os.ftruncate(frames_fd, size)
        self._shared = mmap.mmap(frames_fd, size)
        self._frames: np.ndarray | None = np.ndarray(job.frames_shape, dtype=np.uint8, buffer=self._shared)
        parent_sock, child_sock = socket.socketpair()
        command = [sys.executable, "-m", "sim.render_worker", "--fd", str(child_sock.fileno())]
        self._process = subprocess.Popen(
            [*command, "--frames-fd", str(frames_fd)],
            pass_fds=(child_sock.fileno(), frames_fd),
            cwd=_ROOT,
        )
        child_sock.close()
        os.close(frames_fd)  # each side keeps its mapping; the memory goes with the last one
        self._conn = Connection(parent_sock.detach())
        self._conn.send(job)
        self._next_ticket = 0
        self._next_result = 0
        self._ready = False
        # Whatever happens to the owner, the child is stopped and the mapping released.
        self._close = weakref.finalize(self, _shut_down, self._process, self._conn, self._shared)

    def submit(self, R_WB: np.ndarray, p_W: np.ndarray, v_W: np.ndarray, omega_B: np.ndarray) -> int:
        """Queue the frame of this pose and motion; returns its ticket for :meth:`result`."""
        if self._next_ticket - self._next_result >= self._slots:
            raise RuntimeError(f"more than {self._slots} frames in flight: collect results first")
        ticket = self._next_ticket
        self._conn.send((ticket, R_WB, p_W, v_W, omega_B))
        self._next_ticket += 1
        return ticket

    def result(self, ticket: int) -> np.ndarray:
        """The (H, W) uint8 image of ``ticket`` (a copy); results are taken in submission order."""
        if self._frames is None:
            raise RuntimeError("the camera worker is closed")
        if ticket != self._next_result:
            raise ValueError(f"results are taken in order: expected ticket {self._next_result}, got {ticket}")
        if not self._ready:
            self._receive("ready")
            self._ready = True
        self._receive(ticket)
        self._next_result += 1
        # Annotated: numpy's stubs type an indexed element as Any.
        frame: np.ndarray = self._frames[ticket % self._slots].copy()
        return frame

    def _receive(self, expected: object) -> None:
        try:
            got, error = self._conn.recv()
        except (EOFError, ConnectionResetError):
            raise RuntimeError(f"camera worker died (exit code {self._process.poll()})") from None
        if error is not None:
            raise RuntimeError(f"camera worker failed: {error}")
        if got != expected:
            raise RuntimeError(f"camera worker answered {got!r}, expected {expected!r}")

    def close(self) -> None:
        """Stop the child and release the shared memory (also done when the worker is collected)."""
        self._frames = None
        self._close()


def _shut_down(process: subprocess.Popen[bytes], conn: Connection, shared: mmap.mmap) -> None:
    if process.poll() is None:
        with contextlib.suppress(OSError):
            conn.send(None)
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    conn.close()
    with contextlib.suppress(BufferError):  # a caller still holding a view keeps it alive until freed
        shared.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="ofnav camera render worker (started by RenderWorker)")
    parser.add_argument("--fd", type=int, required=True, help="the socket to the parent")
    parser.add_argument("--frames-fd", type=int, required=True, help="the shared frame memory")
    args = parser.parse_args(argv)
    _serve(Connection(args.fd), args.frames_fd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
