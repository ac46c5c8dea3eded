"""The real-time simulator's deadlines under nominal load, per camera render mode.

For each render mode (``sim.camera_render``: ``physics``, the render and the frame's publication on the
physics thread as before; ``thread``, a render thread and a publisher thread; ``process``, a child
process and the publisher thread), brings the four processes up as ``ofnav up`` does
(:class:`tests.e2e_system.System`: its own loopback ports and key, the vision estimator), opens one
GCS tab in headless Chromium (as the browser tests drive it), and flies a take-off to 1.5 m, a hover
and a landing through the ground's operator commands, about ``--duration`` seconds in all.

Over that window (from the sim's status line before the arming to the one after the disarm), per sim
task: runs, missed deadlines, and how late the runs started: p99, p99.9 (upper bin edges of the
runner's lateness histogram, :mod:`protocol.runtime.lateness`) and the largest. Targets: physics
missed < 0.1 %, IMU lateness p99.9 <= 5 ms.

Prints a table and writes JSON (``--json``, default out/bench/realtime_deadlines.json). The machine's
load average before and after each mode is in both: on a shared machine the figures are pessimistic.

With ``--fifo-priority N`` the sim asks for the real-time scheduler (``sim.fifo_priority``): what is
left late then is the sim's own doing, not the machine's other work.

Usage: ``python bench/realtime_deadlines.py [--duration S] [--modes thread,process,physics]
[--fifo-priority N] [--no-tab]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from bench.side_by_side import write_json

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from protocol.runtime.config import CAMERA_RENDER_MODES  # noqa: E402
from protocol.runtime.lateness import BIN_KEYS, EDGES_MS, percentile_ms, window  # noqa: E402
from tests.e2e_system import Event, System  # noqa: E402
from tests.gcs_browser import chromium, chromium_available, free_tcp_port, mode_heading  # noqa: E402

#: After the tab is open, before the window starts: it loads the scene, the ground map, the plots [s].
SETTLE_S = 4.0
#: What the landing takes, from the command to the disarm (subtracted from the hover) [s].
LANDING_S = 12.0
TARGET_PHYSICS_MISSED_PCT = 0.1
TARGET_IMU_P999_MS = 5.0


def task_window(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """One task's figures between two of its status entries (``runner.tasks.<name>``)."""
    runs = after["runs"] - before["runs"]
    missed = after["missed"] - before["missed"]
    counts = window(before.get("late_hist_ms", {}), after.get("late_hist_ms", {}))
    # The largest lateness of the window: exact if it set a new maximum, else its bin's upper edge.
    highest = max((i for i, n in enumerate(counts) if n), default=None)
    if after["max_late_ms"] > before["max_late_ms"]:
        max_ms: float | None = after["max_late_ms"]
    elif highest is None:
        max_ms = None
    else:
        max_ms = EDGES_MS[highest] if highest < len(EDGES_MS) else before["max_late_ms"]
    return {
        "runs": runs,
        "missed": missed,
        "missed_pct": round(100.0 * missed / runs, 3) if runs else None,
        "p99_late_ms": percentile_ms(counts, 99.0, max_ms),
        "p999_late_ms": percentile_ms(counts, 99.9, max_ms),
        "max_late_ms": max_ms,
        "busy_ms_per_s": None,  # filled in by measure_window, which knows the window's length
        "late_hist_ms": {key: n for key, n in zip(BIN_KEYS, counts, strict=True) if n},
    }


def measure_window(before: Event, after: Event) -> dict[str, Any]:
    """The sim's figures between two of its status lines."""
    span_s = (after["mono_ns"] - before["mono_ns"]) / 1e9
    tasks = {}
    for name, end in after["runner"]["tasks"].items():
        start = before["runner"]["tasks"].get(name)
        if start is None:
            continue
        figures = task_window(start, end)
        figures["busy_ms_per_s"] = round(1000.0 * (end["busy_s"] - start["busy_s"]) / span_s, 2)
        tasks[name] = figures
    return {
        "window_s": round(span_s, 1),
        "sim_cpu_pct": round(100.0 * (after["cpu_s"] - before["cpu_s"]) / span_s, 1),
        "frames_rendered": after.get("frames_rendered", 0) - before.get("frames_rendered", 0),
        "video_sender": after.get("video_sender"),
        "tasks": tasks,
    }


def fly_one_mode(
    mode: str, duration_s: float, out_dir: Path, tab: bool, fifo_priority: int
) -> dict[str, Any]:
    """Bring the system up with ``mode``, open the tab, fly, and return the window's figures."""
    env = {
        "OFNAV_SIM_CAMERA_RENDER": mode,
        "OFNAV_SIM_FIFO_PRIORITY": str(fifo_priority),
        "OFNAV_GROUND_GCS_PORT": str(free_tcp_port()),
    }
    load_before = os.getloadavg()
    browser = chromium(f"ofnav-bench-deadlines-{mode}-") if tab else nullcontext()
    with System(out_dir / mode, env=env) as system, browser as context:
        if context is not None:
            page = context.new_page()
            page.goto(system.launcher.children["ground"].require("ready")["gcs_panel"])
            mode_heading(page, "DISARMED").wait_for(timeout=60_000)
            page.wait_for_timeout(SETTLE_S * 1000)
        marked = time.monotonic_ns()
        before = system.wait_status("sim", lambda e: True, 5.0, marked)
        start = time.monotonic()
        system.take_off(1.5)
        hovered = time.monotonic() - start
        time.sleep(max(0.0, duration_s - hovered - LANDING_S))
        landed = system.land()
        after = system.wait_status("sim", lambda e: True, 5.0, landed["mono_ns"])
        flight_s = time.monotonic() - start
        scheduler = system.last_event("sim", "scheduler")
    result = measure_window(before, after)
    result.update(
        flight_s=round(flight_s, 1),
        tab_open=tab,
        scheduler=scheduler or {"policy": "normal"},
        load_average_before=load_before,
        load_average_after=os.getloadavg(),
    )
    return result


def verdict(result: dict[str, Any]) -> dict[str, bool | None]:
    """Whether the window met the targets (None: the task did not run)."""
    physics, imu = result["tasks"].get("physics"), result["tasks"].get("imu")
    return {
        "physics_missed_below_0.1_pct": None
        if physics is None
        else physics["missed_pct"] < TARGET_PHYSICS_MISSED_PCT,
        "imu_p999_at_most_5_ms": None if imu is None else imu["p999_late_ms"] <= TARGET_IMU_P999_MS,
    }


def report(results: dict[str, dict[str, Any]]) -> list[str]:
    """The table: per task, a row per mode."""

    def ms(value: float | None) -> str:
        return f"{value:9.2f}" if value is not None else f"{'-':>9s}"

    lines = [
        f"{'task':10s} {'mode':8s} {'runs':>7s} {'missed':>7s} {'missed %':>8s} "
        f"{'p99 ms':>9s} {'p99.9 ms':>9s} {'max ms':>9s} {'busy ms/s':>9s}"
    ]
    names = list(dict.fromkeys(n for r in results.values() for n in r["tasks"]))
    for name in names:
        for mode, result in results.items():
            t = result["tasks"].get(name)
            if t is None:
                continue
            pct = f"{t['missed_pct']:8.3f}" if t["missed_pct"] is not None else f"{'-':>8s}"
            lines.append(
                f"{name:10s} {mode:8s} {t['runs']:7d} {t['missed']:7d} {pct} "
                f"{ms(t['p99_late_ms'])} {ms(t['p999_late_ms'])} {ms(t['max_late_ms'])} "
                f"{t['busy_ms_per_s']:9.2f}"
            )
    lines.append("")
    for mode, r in results.items():
        checks = ", ".join(f"{k}: {v}" for k, v in r["verdict"].items())
        lines.append(
            f"{mode:8s} window {r['window_s']:.0f} s, sim CPU {r['sim_cpu_pct']:.0f} % of a core, "
            f"{r['frames_rendered']} frames; load average {r['load_average_before'][0]:.1f} before, "
            f"{r['load_average_after'][0]:.1f} after; scheduler {r['scheduler']['policy']}; {checks}"
        )
    lines.append("lateness: how long after it was due a run started; p99 and p99.9 are upper bin edges")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=90.0, help="seconds of flight per mode")
    parser.add_argument(
        "--modes",
        default="physics,thread,process",
        help=f"comma-separated, of {', '.join(CAMERA_RENDER_MODES)}",
    )
    parser.add_argument("--no-tab", action="store_true", help="no GCS tab open")
    parser.add_argument(
        "--fifo-priority", type=int, default=0, help="the sim's sim.fifo_priority (0: the normal scheduler)"
    )
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench" / "realtime_deadlines.json")
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in CAMERA_RENDER_MODES]
    if unknown or not modes:
        raise SystemExit(f"bench: --modes: {unknown or modes} not of {', '.join(CAMERA_RENDER_MODES)}")
    if not chromium_available():
        raise SystemExit("bench: needs /usr/bin/chromium and playwright (apt-get install chromium)")
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="ofnav-bench-deadlines-") as tmp:
        for mode in modes:
            print(f"bench: {mode} ...", flush=True)
            results[mode] = fly_one_mode(mode, args.duration, Path(tmp), not args.no_tab, args.fifo_priority)
            results[mode]["verdict"] = verdict(results[mode])
    for line in report(results):
        print(line)
    document = {
        "duration_s": args.duration,
        "targets": {
            "physics_missed_pct_below": TARGET_PHYSICS_MISSED_PCT,
            "imu_p999_ms_at_most": TARGET_IMU_P999_MS,
        },
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "modes": results,
    }
    write_json(args.json, document)
    return 0


if __name__ == "__main__":
    sys.exit(main())
