"""Shutdown never hangs: closes have a deadline, a process's shutdown has a bound after which it ends
itself (exit status 3, with the event that says why), and the launcher kills and reports a process that
outlives its stop timeout (tests/conftest.py fails any test in which it had to)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from ofnav import launch
from ofnav.launch import STOP_TIMEOUT_S, Child, Launcher
from protocol.runtime.shutdown import (
    EXIT_SHUTDOWN_TIMEOUT,
    SHUTDOWN_BOUND_S,
    ShutdownWatchdog,
    close_within,
)
from tests.e2e_system import System
from tests.shutdown_stub import MODE_VARIABLE

# --- the pieces ------------------------------------------------------------------------------------


def test_closes_run_together_and_a_hanging_one_is_named() -> None:
    release = threading.Event()
    closed: list[str] = []

    def fails() -> None:
        raise OSError("already closed")

    try:
        hung = close_within(
            {"radio": lambda: closed.append("radio"), "stuck": release.wait, "broken": fails}, 0.2
        )
        assert hung == ["stuck"]
        assert closed == ["radio"]
    finally:
        release.set()


def test_the_watchdog_reports_then_ends_the_process_once_the_bound_has_passed() -> None:
    reports: list[tuple[float, str]] = []
    ended: list[int] = []
    done = threading.Event()

    def end(status: int) -> None:
        ended.append(status)
        done.set()

    watchdog = ShutdownWatchdog(0.05, lambda elapsed, where: reports.append((elapsed, where)), end)
    watchdog.arm()
    watchdog.arm()  # the bound runs from the first
    assert done.wait(10.0), "the watchdog did not fire"
    assert ended == [EXIT_SHUTDOWN_TIMEOUT]
    [(elapsed_s, where)] = reports
    assert elapsed_s >= 0.05
    assert "test_shutdown_bound.py" in where  # the main thread was here, waiting on the event


def test_a_disarmed_watchdog_does_nothing() -> None:
    ended: list[int] = []
    watchdog = ShutdownWatchdog(0.05, lambda elapsed, where: None, ended.append)
    watchdog.arm()
    watchdog.disarm()
    assert watchdog._thread is not None
    watchdog._thread.join(10.0)
    assert not watchdog._thread.is_alive() and ended == []


def test_a_bound_must_be_positive() -> None:
    with pytest.raises(ValueError, match="bound_s"):
        ShutdownWatchdog(0.0, lambda elapsed, where: None)


# --- processes that go wrong, through the launcher -------------------------------------------------


def stub(tmp_path: Path, mode: str, monkeypatch: pytest.MonkeyPatch) -> Launcher:
    """A launcher of the one stub process (tests.shutdown_stub) in ``mode``, started and ready."""
    monkeypatch.setitem(launch.MODULES, "stub", "tests.shutdown_stub")
    launcher = Launcher(tmp_path, env={MODE_VARIABLE: mode})
    launcher.start_one("stub")
    launcher.wait_ready(60.0)
    return launcher


def test_a_clean_stop_exits_with_0(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    launcher = stub(tmp_path, "clean", monkeypatch)
    assert launcher.stop_one("stub") == 0
    child = launcher.children["stub"]
    assert child.find("stopped") and not child.find("close_timeout") and not child.find("shutdown_timeout")
    [record] = launcher.stops
    assert not record.killed and record.returncode == 0


def stop_unclean(launcher: Launcher, event: str) -> tuple[dict[str, Any], Child]:
    """Stop the stub, which must end by itself with status 3 after one ``event``; (that event, the child)."""
    assert launcher.stop_one("stub") == EXIT_SHUTDOWN_TIMEOUT
    [record] = launcher.stops
    assert not record.killed and record.waited_s < STOP_TIMEOUT_S
    child = launcher.children["stub"]
    [found] = child.find(event)
    assert child.find("stopped")
    return found, child


def test_a_session_close_that_hangs_is_left_behind_and_the_process_exits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    timeout, child = stop_unclean(stub(tmp_path, "hang_close", monkeypatch), "close_timeout")
    assert timeout["session"] == "stuck" and timeout["timeout_s"] == 2.0
    # It ended by itself, at the close's deadline, not at the watchdog's (nothing else held it).
    assert not child.find("shutdown_timeout")
    assert child.require("closed")["sessions"] == ["real"]


def test_a_process_held_at_its_exit_is_ended_by_its_watchdog(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    timeout, child = stop_unclean(stub(tmp_path, "hang_exit", monkeypatch), "shutdown_timeout")
    assert timeout["bound_s"] == SHUTDOWN_BOUND_S and timeout["elapsed_s"] >= SHUTDOWN_BOUND_S
    assert timeout["exit_status"] == EXIT_SHUTDOWN_TIMEOUT
    # Python's exit was waiting for the thread that never ends.
    assert "threading.py" in timeout["main_thread"]
    assert not child.find("close_timeout")


def test_a_process_that_ignores_sigterm_is_killed_and_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kills_expected: Callable[[Launcher], None]
) -> None:
    launcher = stub(tmp_path, "ignore_term", monkeypatch)
    kills_expected(launcher)
    seen: list[tuple[str, str]] = []
    launcher.on_event = lambda name, event: seen.append((name, event["event"]))
    assert launcher.stop_one("stub", timeout_s=0.5) == -9
    [record] = launcher.killed
    assert (record.name, record.signal, record.killed, record.returncode) == ("stub", "SIGTERM", True, -9)
    assert record.waited_s >= 0.5
    [event] = launcher.children["stub"].find("killed")
    assert event["by"] == "launcher" and event["waited_s"] == record.waited_s
    assert ("stub", "killed") in seen


# --- the real system ---------------------------------------------------------------------------------


@pytest.mark.e2e
def test_every_process_of_the_system_ends_by_itself_within_the_bound(tmp_path: Path) -> None:
    with System(tmp_path, truth_estimator=True) as system:
        statuses = system.stop()  # (leaving the block stops nothing more: all ended)
    assert statuses == {"ground": 0, "onboard": 0, "linkemu": 0, "sim": 0}
    launcher = system.launcher
    assert [r.name for r in launcher.stops] == ["ground", "onboard", "linkemu", "sim"]
    for record in launcher.stops:
        assert not record.killed and record.returncode == 0, record
        # The process's own bound, not the launcher's timeout, is what it ended within.
        assert record.waited_s < SHUTDOWN_BOUND_S, record
        child = launcher.children[record.name]
        assert child.find("stopped") and child.find("closed"), record.name
        assert not child.find("close_timeout") and not child.find("shutdown_timeout"), record.name
