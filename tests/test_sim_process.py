"""The real-time simulator's set-up: the render mode and scheduler its configuration asks for."""

from __future__ import annotations

import io
import json
import os

import pytest

from protocol.runtime.clock import SimClock
from protocol.runtime.config import load_config
from protocol.runtime.eventlog import EventLog
from sim.process import ask_for_fifo_scheduling, sim_config_from


@pytest.mark.parametrize(
    ("mode", "thread", "child"),
    [("thread", True, False), ("process", False, True), ("physics", False, False)],
)
def test_the_render_mode_picks_the_renderer(mode: str, thread: bool, child: bool) -> None:
    config = sim_config_from(load_config(environ={"OFNAV_SIM_CAMERA_RENDER": mode}, use_file=False))
    assert (config.camera_in_thread, config.camera_in_child_process) == (thread, child)


def test_the_default_renders_on_a_thread() -> None:
    assert sim_config_from(load_config(environ={}, use_file=False)).camera_in_thread


def test_a_refused_fifo_scheduler_is_logged_and_the_sim_runs_on(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    stream = io.StringIO()
    log = EventLog("sim", SimClock(), stream)
    ask_for_fifo_scheduling(0, log)
    assert stream.getvalue() == ""  # 0: the scheduler is left alone
    ask_for_fifo_scheduling(10, log)
    event = json.loads(stream.getvalue())
    assert event["event"] == "scheduler" and event["policy"] == "normal" and event["asked"] == "SCHED_FIFO 10"
