"""The load tests' CPU hog (bench.cpu_hog): each hog spins until its deadline, or until stopped, and
says how much CPU it got; leaving the block leaves no hog behind."""

from __future__ import annotations

import psutil
import pytest

from bench.cpu_hog import CpuHog


def test_a_hog_spins_until_its_deadline_then_ends_by_itself() -> None:
    hog = CpuHog(seconds=1.0, processes=1).start()
    (pid,) = hog.pids()
    psutil.Process(pid).wait(timeout=30)  # its own deadline ends it
    hog.stop()
    # Written by the hog as it ended (a hog that had to be terminated leaves 0).
    assert hog.cpu_s[0] > 0


def test_leaving_the_block_stops_every_hog() -> None:
    with CpuHog(seconds=120.0, processes=2) as hog:
        pids = hog.pids()
        assert len(pids) == 2 and all(psutil.pid_exists(p) for p in pids)
    assert not [
        p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE
    ]
    assert len(hog.cpu_s) == 2


def test_a_hog_without_time_is_refused() -> None:
    with pytest.raises(ValueError, match="seconds must be positive"):
        CpuHog(seconds=0.0)
