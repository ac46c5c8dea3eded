"""End to end: ``ofnav up`` brings the four processes up and says where things are; ``ofnav link``
cuts, impairs and restores the radio; Ctrl-C stops everything, and a process that dies is named
and takes the others down: no process left, no port left bound."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ofnav.cli.up import ports_in_use
from ofnav.launch import ROOT
from protocol.runtime.config import SIGNING_KEY_BYTES, load_config, write_signing_key
from tests.e2e_system import LINK_COUNT, local_endpoints, mavlink_endpoints
from tests.udp_ports import free_udp_ports

pytestmark = pytest.mark.e2e

READY_LINE = "Ctrl-C stops everything"


class Up:
    """``ofnav up`` in a subprocess, its output read line by line."""

    def __init__(self, tmp_path: Path) -> None:
        key = tmp_path / "radio.key"
        write_signing_key(key, os.urandom(SIGNING_KEY_BYTES))
        self.env = {
            **os.environ,
            **local_endpoints(free_udp_ports(LINK_COUNT)),
            **mavlink_endpoints(free_udp_ports(3)),
            "OFNAV_RADIO_KEY_FILE": str(key),
            "PYTHONPATH": str(ROOT),
        }
        self.config = load_config(environ=self.env)
        self.popen = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "ofnav",
                "up",
                "--out",
                str(tmp_path / "logs"),
            ],
            cwd=ROOT,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self._queue.put(line.rstrip("\n"))

    def wait_line(self, pattern: str, timeout_s: float = 90.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=0.2)
            except queue.Empty:
                assert self.popen.poll() is None or not self._queue.empty(), "\n".join(self.lines)
                continue
            self.lines.append(line)
            if re.search(pattern, line):
                return line
        raise AssertionError(f"no line matching {pattern!r} in:\n" + "\n".join(self.lines))

    def pids(self) -> dict[str, int]:
        found = {}
        for line in self.lines:
            match = re.match(r"^(sim|linkemu|onboard|ground)\s+pid (\d+)\s+ready", line)
            if match:
                found[match[1]] = int(match[2])
        return found

    def link(self, *args: str) -> str:
        result = subprocess.run(
            [sys.executable, "-m", "ofnav", "link", *args],
            cwd=ROOT,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert result.returncode == 0, result.stderr
        return result.stdout

    def finish(self, timeout_s: float = 30.0) -> int:
        code = self.popen.wait(timeout_s)
        while not self._queue.empty():
            self.lines.append(self._queue.get())
        return code


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie is gone for our purpose only once reaped; ofnav up reaps its children.
    return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


def test_up_brings_the_system_up_and_ctrl_c_stops_it(tmp_path: Path) -> None:
    up = Up(tmp_path)
    try:
        up.wait_line(READY_LINE)
        text = "\n".join(up.lines)
        assert re.search(r"radio .* ground up, onboard up", text)
        for link in ("wiring", "video", "truth"):
            assert re.search(rf"^  {link} .*: up$", text, re.MULTILINE), text
        assert re.search(r"^GCS web panel: http://127\.0\.0\.1:\d+ ", text, re.MULTILINE), text
        listen = up.config.mavlink.listen.removeprefix("udp/")
        assert re.search(rf"^MAVLink endpoint: {re.escape(listen)} ", text, re.MULTILINE), text
        assert "vehicle flies on: vision" in text and "TEST ONLY" not in text
        pids = up.pids()
        assert set(pids) == {"sim", "linkemu", "onboard", "ground"}

        assert "CUT" in up.link("cut")
        status = up.link("status")
        assert status.count("CUT") == 2
        restored = up.link("restore")
        assert "CUT" not in restored
        lossy = up.link("loss", "10", "--direction", "uplink")
        assert re.search(r"uplink\s+open\s+loss 10 %", lossy) and re.search(
            r"downlink\s+open\s+loss 0 %", lossy
        )
        delayed = up.link("delay", "20", "--jitter", "5")
        assert "delay 20 ms (jitter 5 ms)" in delayed
        up.link("loss", "0")
        up.link("delay", "0", "--jitter", "0")
        up.wait_line(r"radio cut")  # the emulator's changes are reported as they happen

        up.popen.send_signal(signal.SIGINT)
        assert up.finish() == 0
    finally:
        if up.popen.poll() is None:
            up.popen.kill()
    final = up.lines[-1]
    assert "ground 0, onboard 0, linkemu 0, sim 0" in final and "ports released" in final
    assert all(gone(pid) for pid in pids.values())
    assert ports_in_use(up.config) == []


def test_up_names_a_process_that_died_and_stops_the_others(tmp_path: Path) -> None:
    up = Up(tmp_path)
    try:
        up.wait_line(READY_LINE)
        pids = up.pids()
        os.kill(pids["onboard"], signal.SIGKILL)
        line = up.wait_line(r"onboard \(pid \d+\) killed by SIGKILL; stopping the others", 30.0)
        assert str(pids["onboard"]) in line
        assert up.finish() == 1
    finally:
        if up.popen.poll() is None:
            up.popen.kill()
    assert all(gone(pid) for pid in pids.values())
    assert ports_in_use(up.config) == []
