"""CPU cost and update rates of the GCS web panel, on the whole real-time system in hover.

Brings the four processes up as ``ofnav up`` does (:class:`tests.e2e_system.System`: its own ports and
key), takes off, and hovers through phases of ``--phase`` seconds each:

- ``no panel``: a second system whose ground runs without the panel (``ground.gcs_enabled = false``),
  the baseline (skipped with ``--no-baseline``);
- ``0 tabs``, ``1 tab``, ``2 tabs``: the panel served, with that many headless Chromium tabs open
  (Debian's /usr/bin/chromium through Playwright, as the browser tests drive it);
- ``2 tabs, circle``: the same while the vehicle flies the circle trajectory (in hover the 3D poses
  stay within their deadband and are not sent).

Per phase: the ground process's CPU (all threads, % of one core, from its status lines), the panel
thread's own CPU (its ``thread_time``), the browser's CPU (its processes, from /proc), the flow's rate
and frame-to-flow p99 at the ground; and per tab, what the browser really received over its
websocket, decoded (viser's wire format: zstd-compressed msgpack): updates per second of the camera
view, the status, each plot, the 3D poses and the trails, and the bytes per second.

Prints a table and writes JSON (``--json``, default out/bench/gcs.json).

Usage: ``python bench/gcs.py [--phase S] [--no-baseline]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import msgspec  # noqa: E402  (viser's own dependencies)
import zstandard  # noqa: E402

from protocol.runtime.json_dataclass import to_json  # noqa: E402
from protocol.runtime.operator_requests import Hover, NamedTrajectory  # noqa: E402
from tests.e2e_system import System  # noqa: E402
from tests.gcs_browser import chromium, chromium_available, free_tcp_port, mode_heading  # noqa: E402

#: Settling time after a change of phase (a tab loads the scene, the ground map, the plots) [s].
SETTLE_S = 4.0
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


# --- what a tab receives ---------------------------------------------------------------------------


def decode_window(payload: bytes) -> list[dict[str, Any]]:
    """The messages of one websocket frame from the viser server (see viser.infra._message_producer:
    [8 bytes] msgpack size, [8 bytes] compressed size, the zstd-compressed msgpack, binary buffers)."""
    size = int.from_bytes(payload[0:8], "little")
    compressed = int.from_bytes(payload[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(payload[16 : 16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def classify(message: dict[str, Any]) -> str | None:
    """Which of the panel's displays a message updates (None: something else)."""
    kind = message.get("type", "")
    if kind == "GuiUpdateMessage":
        updates = message.get("updates", {})
        if "_data" in updates:
            return "camera"
        if "<h3" in str(updates.get("content", "")):  # the status box (ground.gcs.status.status_html)
            return "status"
        if "data" in updates:
            return f"plot {message['uuid'][:8]}"
        return None
    name = str(message.get("name", ""))
    if name.startswith("/trails/"):
        return name if kind == "LineSegmentsMessage" else None
    if name == "/estimate" and kind in ("SetPositionMessage", "SetOrientationMessage"):
        return "poses" if kind == "SetPositionMessage" else None
    return None


class TabRecorder:
    """Counts, per display, the updates one tab receives (frames are decoded when they arrive, on
    Playwright's event dispatch: the recorder pumps it with ``page.wait_for_timeout``)."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.counts: Counter[str] = Counter()
        self.bytes = 0
        self.frames = 0
        self.recording = False
        page.on("websocket", lambda ws: ws.on("framereceived", self._frame))

    def _frame(self, payload: bytes | str) -> None:
        if not self.recording or isinstance(payload, str):
            return
        self.frames += 1
        self.bytes += len(payload)
        try:
            messages = decode_window(payload)
        except Exception:  # not a window of messages: counted in bytes only
            return
        for message in messages:
            what = classify(message)
            if what is not None:
                self.counts[what] += 1

    def start(self) -> None:
        self.counts.clear()
        self.bytes = self.frames = 0
        self.recording = True

    def rates(self, duration_s: float) -> dict[str, Any]:
        self.recording = False
        plots = sorted(k for k in self.counts if k.startswith("plot "))
        trails = [k for k in self.counts if k.startswith("/trails/")]
        return {
            "camera_hz": round(self.counts["camera"] / duration_s, 2),
            "status_hz": round(self.counts["status"] / duration_s, 2),
            "plots_hz": [round(self.counts[k] / duration_s, 2) for k in plots],
            "poses_hz": round(self.counts["poses"] / duration_s, 2),
            # Each trail (estimate, truth, GPS) is sent whole: the redraws of one, per second.
            "trails_hz": round(sum(self.counts[k] for k in trails) / max(len(trails), 1) / duration_s, 2),
            "websocket_kbps": round(8 * self.bytes / 1000 / duration_s, 1),
            "websocket_frames_hz": round(self.frames / duration_s, 2),
        }


# --- CPU -------------------------------------------------------------------------------------------


def _cpu_between(system: System, process: str, start_ns: int, end_ns: int) -> float | None:
    """% of one core used by ``process`` between two instants, from its status lines."""
    lines = [
        e for e in system.launcher.children[process].find("status") if start_ns <= e["mono_ns"] <= end_ns
    ]
    if len(lines) < 2:
        return None
    a, b = lines[0], lines[-1]
    return 100.0 * (b["cpu_s"] - a["cpu_s"]) / ((b["mono_ns"] - a["mono_ns"]) / 1e9)


def browser_cpu_s(profile_marker: str) -> float:
    """CPU time [s] of the Chromium processes of one profile (their command lines name it)."""
    total = 0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            if b"chromium" not in cmdline:
                continue
            if profile_marker.encode() not in cmdline and not _child_of_marked(pid, profile_marker):
                continue
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime
        except OSError:
            continue
    return total / CLOCK_TICKS


def _child_of_marked(pid: str, marker: str) -> bool:
    """Chromium's renderers do not carry the profile on their command line: their parents do."""
    try:
        ppid = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1]
        while ppid not in ("0", "1"):
            if marker.encode() in Path(f"/proc/{ppid}/cmdline").read_bytes():
                return True
            ppid = Path(f"/proc/{ppid}/stat").read_text().rsplit(")", 1)[1].split()[1]
    except OSError:
        return False
    return False


# --- phases ----------------------------------------------------------------------------------------


@contextmanager
def hovering(out_dir: Path, panel: bool) -> Iterator[System]:
    # On the simulator's truth (TEST ONLY), as the browser tests: the same hover whatever the estimator.
    env = {"OFNAV_GROUND_GCS_PORT": str(free_tcp_port()), "OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR": "true"}
    if not panel:
        env["OFNAV_GROUND_GCS_ENABLED"] = "false"
    with System(out_dir, env=env) as system:
        system.take_off(1.5)
        yield system
        system.land()


def measure(system: System, duration_s: float, tabs: list[TabRecorder], profile: str | None) -> dict:
    """One phase: the ground's and the browser's CPU, the flow at the ground, what each tab got."""
    pump = tabs[0].page if tabs else None
    for tab in tabs:
        tab.start()
    status0 = system.ctl.ground_status()
    start_ns, browser0 = time.monotonic_ns(), browser_cpu_s(profile) if profile else 0.0
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:  # the browser's events are dispatched while it waits
        if pump is not None:
            pump.wait_for_timeout(200)
        else:
            time.sleep(0.2)
    end_ns = time.monotonic_ns()
    elapsed_s = (end_ns - start_ns) / 1e9
    browser1 = browser_cpu_s(profile) if profile else 0.0
    time.sleep(1.2)  # the status line after the window's end
    status1 = system.ctl.ground_status()
    panel0, panel1 = status0.gcs or {}, status1.gcs or {}
    panel_cpu = None
    if "thread_cpu_s" in panel0 and "thread_cpu_s" in panel1:
        span = panel1["uptime_s"] - panel0["uptime_s"]
        panel_cpu = 100.0 * (panel1["thread_cpu_s"] - panel0["thread_cpu_s"]) / span if span > 0 else None
    ground_cpu = _cpu_between(system, "ground", start_ns, end_ns + 1_500_000_000)
    return {
        "duration_s": round(elapsed_s, 1),
        "ground_cpu_pct": None if ground_cpu is None else round(ground_cpu, 1),
        "panel_thread_cpu_pct": None if panel_cpu is None else round(panel_cpu, 1),
        "browser_cpu_pct": round(100.0 * (browser1 - browser0) / elapsed_s, 1) if profile else None,
        "clients": panel1.get("clients"),
        "flow": to_json(status1.flow),
        "tabs": [tab.rates(elapsed_s) for tab in tabs],
    }


def run(phase_s: float, baseline: bool, out_dir: Path) -> dict:
    result: dict[str, Any] = {
        "phase_s": phase_s,
        "machine": {
            "cpus": os.cpu_count(),
            "load_average": os.getloadavg(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "phases": {},
    }
    if baseline:
        with hovering(out_dir / "no_panel", panel=False) as system:
            time.sleep(SETTLE_S)
            result["phases"]["no panel"] = measure(system, phase_s, [], None)
    profile = f"ofnav-bench-gcs-{os.getpid()}-"  # this browser's processes name their profile with it
    from playwright.sync_api import BrowserContext, Locator  # only once the browser is known to be there

    with hovering(out_dir / "panel", panel=True) as system, chromium(profile) as context:
        assert isinstance(context, BrowserContext), "chromium() yields a Playwright BrowserContext"
        address = system.launcher.children["ground"].require("ready")["gcs_panel"]
        time.sleep(SETTLE_S)
        result["phases"]["0 tabs"] = measure(system, phase_s, [], profile)
        tabs: list[TabRecorder] = []
        for n in (1, 2):
            page = context.new_page()
            tabs.append(TabRecorder(page))
            page.goto(address)
            heading = mode_heading(page, "HOVER")
            assert isinstance(heading, Locator), "mode_heading() finds a Playwright Locator"
            heading.wait_for(timeout=60_000)
            page.wait_for_timeout(SETTLE_S * 1000)
            result["phases"][f"{n} tab{'s' if n > 1 else ''}"] = measure(system, phase_s, tabs, profile)
        # In motion (the circle, 21 s): every pose goes out, the trails grow, the flow is not zero.
        system.ctl.command(NamedTrajectory("circle"))
        tabs[0].page.wait_for_timeout(2000)
        result["phases"]["2 tabs, circle"] = measure(system, min(phase_s, 17.0), tabs, profile)
        system.ctl.command(Hover())
    result["machine"]["load_average_after"] = os.getloadavg()
    return result


def report(result: dict) -> list[str]:
    lines = [
        f"{'phase':14s} {'ground %':>8s} {'panel %':>8s} {'browser %':>9s} {'flow Hz':>7s} {'f2f p99':>8s}"
        f"   per tab: camera, status, plots, poses, trails [Hz]; websocket [kbit/s]"
    ]
    for name, p in result["phases"].items():

        def num(value: float | None, width: int) -> str:
            return f"{value:{width}.1f}" if value is not None else f"{'-':>{width}s}"

        tabs = "; ".join(
            f"{t['camera_hz']:.1f}, {t['status_hz']:.1f}, "
            f"{'/'.join(f'{x:.1f}' for x in t['plots_hz']) or '-'}, {t['poses_hz']:.1f}, "
            f"{t['trails_hz']:.1f}; {t['websocket_kbps']:.0f}"
            for t in p["tabs"]
        )
        lines.append(
            f"{name:14s} {num(p['ground_cpu_pct'], 8)} {num(p['panel_thread_cpu_pct'], 8)} "
            f"{num(p['browser_cpu_pct'], 9)} {num(p['flow']['rate_hz'], 7)} "
            f"{num(p['flow']['frame_to_flow_p99_ms'], 8)}   {tabs or '-'}"
        )
    m = result["machine"]
    lines.append(
        f"{m['cpus']} CPUs, load average {m['load_average'][0]:.1f} before, "
        f"{m['load_average_after'][0]:.1f} after; CPU in % of one core; f2f: frame-to-flow at the ground [ms]"
    )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--phase", type=float, default=20.0, help="seconds measured per phase")
    parser.add_argument("--no-baseline", action="store_true", help="skip the system without the panel")
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench" / "gcs.json")
    args = parser.parse_args(argv)
    if not chromium_available():
        raise SystemExit("bench: needs /usr/bin/chromium and playwright (apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="ofnav-bench-gcs-") as tmp:
        result = run(args.phase, not args.no_baseline, Path(tmp))
    for line in report(result):
        print(line)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
