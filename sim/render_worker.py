"""The camera renderer in a child process, so that a second core draws the frames.

Rendering a frame is the single largest cost of a lockstep flight (about 1 ms, 25 times per simulated
second). In a child process it overlaps with the rest of the loop: the simulator submits the pose at
the frame's exposure time and collects the image when the frame leaves the video pipeline, 40 ms of
simulated time later. The child builds the same ground as an in-process renderer and draws each
frame's noise from the frame's own generator (:func:`sim.camera.frame_noise_rng`), so a flight's
frames are identical either way (``tests/test_render_worker.py``).

The child is a fresh interpreter (``python -m sim.render_worker``), not a fork (the parent may run
threads: OpenCV's pool, Zenoh) and not multiprocessing's spawn (which re-imports the caller's main
script). Images come back through shared memory (a memfd both map, a ring of slots); poses and replies
go through a socket.

:class:`RenderThread` is the same renderer on a thread of the simulator's own process, with the same
interface. In real time that keeps the render off the physics step without a second interpreter:
``cv2.warpPerspective``, ``cv2.resize``, ``cv2.add`` and numpy's noise draw and ``take`` release the
GIL while they work, and the Python between them is a few tens of microseconds a frame.
"""

from __future__ import annotations

import argparse
import contextlib
import mmap
import os
import queue
import socket
import subprocess
import sys
import threading
import traceback
import weakref
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from protocol.camera import CameraModel
from sim.camera import CameraRenderer, RenderParams, frame_noise_rng
from sim.world import make_ground

_ROOT = Path(__file__).resolve().parent.parent
#: A frame's sequence number, pose and motion (R_WB, p_W, v_W, omega_B).
_Pose = tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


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

    def build(self) -> CameraRenderer:
        """The renderer, as an in-process one would have it."""
        ground = make_ground(self.ground_name, np.random.default_rng(self.ground_seed))
        return CameraRenderer(self.camera, ground, self.render)

    def draw(self, renderer: CameraRenderer, pose: _Pose) -> np.ndarray:
        """Frame ``seq``'s image from its pose and motion, with its own noise
        (:func:`sim.camera.frame_noise_rng`), as an in-process renderer makes it."""
        seq, R_WB, p_W, v_W, omega_B = pose
        return renderer.render_moving(R_WB, p_W, v_W, omega_B, frame_noise_rng(self.camera_seed, int(seq)))


def _describe(error: Exception) -> str:
    """A failed render, for the caller that raises it: the error and where it happened."""
    return f"{type(error).__name__}: {error}\n{traceback.format_exc()}"


def _serve(conn: Connection, frames_fd: int) -> None:
    """The child's loop: render each pose into its slot, reply with the ticket (or the error)."""
    job: RenderJob = conn.recv()
    shared = mmap.mmap(frames_fd, int(np.prod(job.frames_shape)))
    os.close(frames_fd)
    try:
        frames = np.ndarray(job.frames_shape, dtype=np.uint8, buffer=shared)
        renderer = job.build()
        conn.send(("ready", None))
        while (request := conn.recv()) is not None:
            ticket, seq, R_WB, p_W, v_W, omega_B = request
            try:
                frames[ticket % job.slots] = job.draw(renderer, (seq, R_WB, p_W, v_W, omega_B))
                conn.send((ticket, None))
            except Exception as error:  # reported to the parent, which raises it
                conn.send((ticket, _describe(error)))
        del frames
    except EOFError:
        pass  # the parent went away
    finally:
        shared.close()


class _OrderedRenderer:
    """What both renderers share: their inputs, and the tickets of frames rendered in submission
    order (at most ``slots`` in flight, results taken in the order they were submitted).

    Args:
        camera, ground_name, ground_seed, render, camera_seed: as for an in-process renderer
            (``CameraRenderer(camera, make_ground(ground_name, default_rng(ground_seed)), render)``
            drawing frame ``seq``'s noise from ``frame_noise_rng(camera_seed, seq)``).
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
        if slots < 1:
            raise ValueError(f"slots must be >= 1, got {slots}")
        self._slots = slots
        self._next_ticket = 0
        self._next_result = 0
        self._start(RenderJob(camera, ground_name, ground_seed, render, camera_seed, slots))

    def _start(self, job: RenderJob) -> None:
        """Build the renderer (or have it built) for ``job``."""
        raise NotImplementedError

    def _take_ticket(self) -> int:
        if self._next_ticket - self._next_result >= self._slots:
            raise RuntimeError(f"more than {self._slots} frames in flight: collect results first")
        ticket = self._next_ticket
        self._next_ticket += 1
        return ticket

    def _check_turn(self, ticket: int) -> None:
        if ticket != self._next_result:
            raise ValueError(f"results are taken in order: expected ticket {self._next_result}, got {ticket}")


class RenderWorker(_OrderedRenderer):
    """Renders camera frames in a child process, in the order they are submitted.

    Args: see :class:`_OrderedRenderer` (``camera, ground_name, ground_seed, render, camera_seed,
    slots=4``).
    """

    def _start(self, job: RenderJob) -> None:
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
        self._ready = False
        # Whatever happens to the owner, the child is stopped and the mapping released.
        self._close = weakref.finalize(self, _shut_down, self._process, self._conn, self._shared)

    def submit(
        self, seq: int, R_WB: np.ndarray, p_W: np.ndarray, v_W: np.ndarray, omega_B: np.ndarray
    ) -> int:
        """Queue frame ``seq`` of this pose and motion; returns its ticket for :meth:`result`."""
        ticket = self._take_ticket()
        self._conn.send((ticket, seq, R_WB, p_W, v_W, omega_B))
        return ticket

    def result(self, ticket: int) -> np.ndarray:
        """The (H, W) uint8 image of ``ticket`` (a copy); results are taken in submission order."""
        if self._frames is None:
            raise RuntimeError("the camera worker is closed")
        self._check_turn(ticket)
        self.wait_ready()
        self._receive(ticket)
        self._next_result += 1
        # Annotated: numpy's stubs type an indexed element as Any.
        frame: np.ndarray = self._frames[ticket % self._slots].copy()
        return frame

    def wait_ready(self) -> None:
        """Wait until the child has built its renderer (a second or two after the start; the first
        :meth:`result` waits for it anyway): in real time, before the clock starts."""
        if not self._ready:
            self._receive("ready")
            self._ready = True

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


#: What the render thread is asked: a frame's ticket, sequence number, pose and motion, or None to stop.
_Request = tuple[int, _Pose] | None


class RenderThread(_OrderedRenderer):
    """Renders camera frames on a thread of this process, in the order they are submitted.

    The same interface and the same frames as :class:`RenderWorker` (the renderer is built from the
    same inputs and draws each frame's noise from the same seeded generator), without a
    second interpreter; it overlaps with the caller while OpenCV and numpy hold no GIL.

    Args: as :class:`RenderWorker`.
    """

    def _start(self, job: RenderJob) -> None:
        renderer = job.build()
        self._requests: queue.SimpleQueue[_Request] = queue.SimpleQueue()
        self._done = threading.Condition()
        # Rendered frames (or the error text of a failed render) by ticket, until taken.
        self._results: dict[int, np.ndarray | str] = {}
        self._closed = False
        self._thread = threading.Thread(
            target=_render_loop,
            args=(job, renderer, self._requests, self._done, self._results),
            name="camera-render",
            daemon=True,  # never keeps the process alive; close() stops it in order
        )
        self._thread.start()
        # The loop holds no reference to this object: when it is collected, the thread is told to stop.
        self._close = weakref.finalize(self, _stop_thread, self._requests, self._thread)

    def wait_ready(self) -> None:
        """Ready from the start (the constructor builds the renderer); as :meth:`RenderWorker.wait_ready`."""

    def submit(
        self, seq: int, R_WB: np.ndarray, p_W: np.ndarray, v_W: np.ndarray, omega_B: np.ndarray
    ) -> int:
        """Queue frame ``seq`` of this pose and motion; returns its ticket for :meth:`result`."""
        if self._closed:
            raise RuntimeError("the camera render thread is closed")
        ticket = self._take_ticket()
        self._requests.put((ticket, (seq, R_WB, p_W, v_W, omega_B)))
        return ticket

    def result(self, ticket: int) -> np.ndarray:
        """The (H, W) uint8 image of ``ticket`` (waiting for it); results are taken in submission order."""
        if self._closed:
            raise RuntimeError("the camera render thread is closed")
        self._check_turn(ticket)
        with self._done:
            while ticket not in self._results:
                if not self._thread.is_alive():
                    raise RuntimeError("the camera render thread died")
                self._done.wait(0.5)
            outcome = self._results.pop(ticket)
        self._next_result += 1
        if isinstance(outcome, str):
            raise RuntimeError(f"camera render failed: {outcome}")
        return outcome

    def close(self) -> None:
        """Stop the thread (also done when the object is collected); frames in flight are dropped."""
        self._closed = True
        self._close()


def _render_loop(
    job: RenderJob,
    renderer: CameraRenderer,
    requests: queue.SimpleQueue[_Request],
    done: threading.Condition,
    results: dict[int, np.ndarray | str],
) -> None:
    """The render thread: each request's frame (a new array each time) or its error, by ticket."""
    while (request := requests.get()) is not None:
        ticket, pose = request
        outcome: np.ndarray | str
        try:
            outcome = job.draw(renderer, pose)
        except Exception as error:  # reported to the caller of result(), which raises it
            outcome = _describe(error)
        with done:
            results[ticket] = outcome
            done.notify_all()


def _stop_thread(requests: queue.SimpleQueue[_Request], thread: threading.Thread) -> None:
    requests.put(None)
    if thread is not threading.current_thread():
        thread.join(timeout=5.0)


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
