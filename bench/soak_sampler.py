"""The soak's per-process samples: every ``period_s``, for each process the launcher runs, its resident
memory, CPU time, open files and threads (its whole process tree, :mod:`psutil`: the sim's render
child with it), the size of what it has written to the run's folder (event log, stderr, the ground's
tlog and frames), and from its last status line its Zenoh sessions and its runner's missed deadlines.

A process restarted by the launcher is a new *run* (its index in :attr:`ofnav.launch.Launcher.history`):
each sample says which run it is of, so growth is measured within a run."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import psutil

from ofnav.launch import Child, Launcher


@dataclass(frozen=True)
class Sample:
    """One process at one time.

    Attributes:
        t_s: seconds since the soak's start.
        process, run, pid: which process, which of its runs (0 the first), its pid.
        rss_mb: resident memory of its process tree [MB, 1e6 bytes].
        cpu_s: CPU time of its process tree so far in this run (user + system) [s].
        open_files: file descriptors open (its tree).
        threads: threads (its tree).
        log_mb: what it has written to the run's folder, every run so far [MB].
        sessions: Zenoh sessions open (the links of its last status line; None before one).
        sessions_opened: sessions this run opened (``link_open`` events).
        missed_deadlines: its runner's missed deadlines this run (last status line; None before one, and
            for the link emulator, which has no runner).
    """

    t_s: float
    process: str
    run: int
    pid: int
    rss_mb: float
    cpu_s: float
    open_files: int
    threads: int
    log_mb: float
    sessions: int | None
    sessions_opened: int
    missed_deadlines: int | None


def _tree(pid: int) -> list[psutil.Process]:
    root = psutil.Process(pid)
    return [root, *root.children(recursive=True)]


def log_bytes(out_dir: Path, process: str) -> int:
    """Bytes of the files ``process`` writes in ``out_dir``: ``<process>.*`` (every run's event log and
    stderr, the ground's ``ground.tlog`` and ``ground.frames``)."""
    return sum(p.stat().st_size for p in out_dir.glob(f"{process}.*") if p.is_file())


def sample_child(child: Child, run: int, t_s: float, out_dir: Path) -> Sample | None:
    """A sample of ``child`` (None when it is gone)."""
    try:
        tree = _tree(child.pid)
        rss = cpu = 0.0
        files = threads = 0
        for proc in tree:
            with proc.oneshot():
                rss += proc.memory_info().rss
                times = proc.cpu_times()
                cpu += times.user + times.system
                files += proc.num_fds()
                threads += proc.num_threads()
    except psutil.NoSuchProcess:
        return None
    status = child.last("status")
    return Sample(
        t_s=round(t_s, 2),
        process=child.name,
        run=run,
        pid=child.pid,
        rss_mb=round(rss / 1e6, 3),
        cpu_s=round(cpu, 2),
        open_files=files,
        threads=threads,
        log_mb=round(log_bytes(out_dir, child.name) / 1e6, 3),
        sessions=len(status["links"]) if status is not None else None,
        sessions_opened=len(child.find("link_open")),
        # The link emulator has no runner (its relay is its sockets' threads).
        missed_deadlines=status["runner"]["missed_deadlines"] if status and "runner" in status else None,
    )


class Sampler:
    """Samples every process of ``launcher`` every ``period_s`` on its own thread, from :meth:`start`
    to :meth:`stop`; :attr:`samples` in time order."""

    def __init__(self, launcher: Launcher, out_dir: Path, period_s: float, start_mono_s: float) -> None:
        if period_s <= 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.launcher = launcher
        self.out_dir = out_dir
        self.period_s = period_s
        self.start_mono_s = start_mono_s
        self.samples: list[Sample] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="soak-sampler", daemon=True)

    def sample_now(self) -> None:
        t_s = time.monotonic() - self.start_mono_s
        for runs in list(self.launcher.history.values()):
            child = runs[-1]
            if not child.alive():
                continue
            sample = sample_child(child, len(runs) - 1, t_s, self.out_dir)
            if sample is not None:
                with self._lock:
                    self.samples.append(sample)

    def snapshot(self) -> list[Sample]:
        with self._lock:
            return list(self.samples)

    def _loop(self) -> None:
        next_due = time.monotonic()
        while not self._stop.is_set():
            self.sample_now()
            next_due += self.period_s
            self._stop.wait(max(0.0, next_due - time.monotonic()))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30.0)
        self.sample_now()  # the last one, at the end
