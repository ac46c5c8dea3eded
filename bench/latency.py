"""Latency and CPU of the real-time system on loopback over Zenoh UDP.

Brings the four processes up (``ofnav.launch``), takes off, and for ``--duration`` seconds of hover at
nominal rates measures, from each process's own probes (publication time carried with every message,
``protocol.runtime.zenoh_bus``; handling time at the receiver, on the machine's monotonic clock):

- frame published by the simulator -> frame handled at the ground;
- flow sent by the ground -> flow handled at the onboard, and frame published -> flow at the onboard.
  The ground sends the benchmark's stand-in for its optic flow (``ground.synthetic_flow``: an invalid
  OFNAV_FLOW_FIELD from inside the handler of each frame closing a 100 ms interval), whose computation
  time is nil, so the figure is the path's own, beyond the flow's computation;
- command sent -> COMMAND_ACK back at the ground (a hover command every 0.5 s, answered "already
  hovering");
- CPU per process over the hover (its user + system time, all threads, in % of one core);
- video delivery: frames received whole, missing from the sequence, superseded before being handled.

The radio goes through the link emulator with no impairment. Targets: frame-to-flow at
the onboard p99 within 10 ms beyond the flow's computation time; sim + onboard + ground under 50 % of
one core. Prints a table and writes JSON (``--json``, default out/bench/latency.json).

Usage: ``python bench/latency.py [--duration S]`` (needs nothing running on the configured ports).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.hovering import bring_up_and_hover  # noqa: E402
from ofnav.launch import Controls, Launcher  # noqa: E402
from protocol.runtime.config import SIGNING_KEY_BYTES, load_config, write_signing_key  # noqa: E402
from protocol.runtime.operator_requests import Hover, Land  # noqa: E402

FLOW_TARGET_MS = 10.0
CPU_TARGET_PCT = 50.0
PATHS = {
    "frame: sim -> ground": ("ground", "ofnav/1/video"),
    "flow: ground -> onboard": ("onboard", "ofnav/1/video -> ofnav/1/radio/uplink (last hop)"),
    "frame -> flow at onboard": ("onboard", "ofnav/1/video -> ofnav/1/radio/uplink"),
    "sensors: sim -> onboard": ("onboard", "ofnav/1/wiring/sensors"),
    "actuators: onboard -> sim": ("sim", "ofnav/1/wiring/actuators"),
    "telemetry: onboard -> ground": ("ground", "ofnav/1/radio/downlink"),
}


def _cpu_between(launcher: Launcher, name: str, start_ns: int, end_ns: int) -> float | None:
    """% of one core used by process ``name`` between two instants, from its status lines."""
    statuses = [e for e in launcher.children[name].find("status") if start_ns <= e["mono_ns"] <= end_ns]
    if len(statuses) < 2:
        return None
    a, b = statuses[0], statuses[-1]
    return 100.0 * (b["cpu_s"] - a["cpu_s"]) / ((b["mono_ns"] - a["mono_ns"]) / 1e9)


def run(duration_s: float, out_dir: Path) -> dict:
    key = out_dir / "radio.key"
    write_signing_key(key, os.urandom(SIGNING_KEY_BYTES))
    env = {
        "OFNAV_RADIO_KEY_FILE": str(key),
        "OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR": "true",
        "OFNAV_GROUND_SYNTHETIC_FLOW": "true",
    }
    config = load_config(environ={**os.environ, **env})
    with Launcher(out_dir / "logs", env=env) as launcher, Controls(config) as controls:
        bring_up_and_hover(
            launcher, controls, [("ground", "radio"), ("onboard", "radio"), ("onboard", "truth_feed")]
        )
        window_start = time.monotonic_ns()
        acks_before = len(launcher.children["ground"].find("ack"))
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            controls.command(Hover())
            time.sleep(0.5)
        window_end = time.monotonic_ns()
        cpu = {name: _cpu_between(launcher, name, window_start, window_end) for name in launcher.children}
        ground_status = controls.ground_status()
        controls.command(Land())
        launcher.wait_for("onboard", "mode", lambda e: e["mode"] == "DISARMED", 30.0, window_end)
        launcher.stop()
        stopped = {name: child.require("stopped") for name, child in launcher.children.items()}
        acks = launcher.children["ground"].find("ack")[acks_before:]
    round_trips = np.array([a["round_trip_ms"] for a in acks])
    latency = {}
    for label, (process, key_name) in PATHS.items():
        latency[label] = stopped[process]["runner"]["latency"].get(key_name)
    latency["command -> COMMAND_ACK"] = {
        "count": len(round_trips),
        "p50_ms": round(float(np.percentile(round_trips, 50)), 3),
        "p99_ms": round(float(np.percentile(round_trips, 99)), 3),
        "max_ms": round(float(round_trips.max()), 3),
    }
    video = ground_status.video
    frames_total = video.frames_received + video.frames_missing
    return {
        "duration_s": duration_s,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "latency_ms": latency,
        "cpu_pct_of_one_core": {k: round(v, 1) if v is not None else None for k, v in cpu.items()},
        "video": {
            "frames_received": video.frames_received,
            "frames_missing": video.frames_missing,
            "frames_malformed": video.frames_malformed,
            "frames_superseded": stopped["ground"]["runner"]["superseded"].get("ofnav/1/video", 0),
            "delivery_rate": round(video.frames_received / frames_total, 5) if frames_total else None,
        },
        "missed_deadlines": {n: s["runner"]["missed_deadlines"] for n, s in stopped.items() if "runner" in s},
        "missed_by_task": {
            n: {t: r["missed"] for t, r in s["runner"]["tasks"].items() if r["missed"]}
            for n, s in stopped.items()
            if "runner" in s
        },
        "late_messages": {n: s["runner"]["late_messages"] for n, s in stopped.items() if "runner" in s},
    }


def report(result: dict) -> list[str]:
    lines = [f"{'path':34s} {'count':>7s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}"]
    for label, s in result["latency_ms"].items():
        if not s:
            lines.append(f"{label:34s}  (no samples)")
            continue
        lines.append(f"{label:34s} {s['count']:7d} {s['p50_ms']:8.3f} {s['p99_ms']:8.3f} {s['max_ms']:8.3f}")
    cpu = result["cpu_pct_of_one_core"]
    lines.append("CPU, % of one core over the hover: " + ", ".join(f"{k} {v}" for k, v in cpu.items()))
    three = sum(cpu[k] or 0.0 for k in ("sim", "onboard", "ground"))
    flow = result["latency_ms"]["frame -> flow at onboard"]
    v = result["video"]
    lines += [
        f"video: {v['frames_received']} frames received whole, {v['frames_missing']} missing, "
        f"{v['frames_malformed']} malformed, {v['frames_superseded']} superseded: "
        f"delivery {v['delivery_rate']}",
        f"missed deadlines: {result['missed_deadlines']} ({result['missed_by_task']}); "
        f"late messages: {result['late_messages']}",
        f"target frame-to-flow p99 <= {FLOW_TARGET_MS} ms (+ the flow's computation, nil here): "
        f"{'meets' if flow and flow['p99_ms'] <= FLOW_TARGET_MS else 'MISSES'} "
        f"({flow and flow['p99_ms']} ms)",
        f"target sim + onboard + ground < {CPU_TARGET_PCT} % of one core: "
        f"{'meets' if three < CPU_TARGET_PCT else 'MISSES'} ({three:.1f} %)",
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="seconds of hover measured")
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench" / "latency.json")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ofnav-bench-") as tmp:
        result = run(args.duration, Path(tmp))
    for line in report(result):
        print(line)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
