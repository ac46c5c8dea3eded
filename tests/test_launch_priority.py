"""The launcher's priority: a child started with the launcher's set-up runs at the niceness asked for,
it and its session's autogroup, when the privilege allows it; without the privilege at the launcher's
own, and it still starts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ofnav.launch import _child_setup

_REPORT = (
    "import os, pathlib; p = pathlib.Path('/proc/self/autogroup'); "
    "print(os.getpriority(os.PRIO_PROCESS, 0), p.read_text().split()[-1] if p.exists() else 'none')"
)


def _run(nice: int | None) -> tuple[int, str]:
    done = subprocess.run(
        [sys.executable, "-c", _REPORT],
        capture_output=True,
        text=True,
        check=True,
        start_new_session=True,
        preexec_fn=_child_setup(nice),
        timeout=30,
    )
    niceness, autogroup = done.stdout.split()
    return int(niceness), autogroup


def test_a_child_runs_at_the_niceness_asked_for_with_its_session_s_autogroup() -> None:
    niceness, autogroup = _run(-5)
    if niceness != -5:
        # Not granted: the child started anyway, at the launcher's niceness.
        assert niceness == os.getpriority(os.PRIO_PROCESS, 0)
        pytest.skip("lowering a niceness needs CAP_SYS_NICE")
    if Path("/proc/self/autogroup").exists():
        assert autogroup == "-5"


def test_no_niceness_asked_leaves_the_launcher_s() -> None:
    niceness, autogroup = _run(None)
    assert niceness == os.getpriority(os.PRIO_PROCESS, 0)
    if Path("/proc/self/autogroup").exists():
        assert autogroup == "0"


def test_a_niceness_above_the_launcher_s_is_granted_without_privilege() -> None:
    # Raising a niceness needs no privilege: the set-up's calls themselves work.
    own = os.getpriority(os.PRIO_PROCESS, 0)
    niceness, _ = _run(min(19, own + 3))
    assert niceness == min(19, own + 3)
