"""A 4-waypoint mission flown on the vision estimator, over several seeds: its tracking error against truth.

Each flight (lockstep, bench/mission_flight.py): a MAVLink client on the radio uploads a take-off to
1.5 m, the four corners of a 2 m square (each held 1 s) and a landing, in the local frame or in the
global frame (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, as MAVSDK sends them), arms through the ground and
starts it with MAV_CMD_MISSION_START, in a 0.5 m/s wind with turbulence over grass. Per flight it prints
the legs' cross-track error (the true horizontal distance from the straight leg), the height error,
the arrival error (the true distance from each waypoint when the vehicle reported it reached) and the
vision estimate's own error then (the odometer's drift, which the arrival error cannot be below), and
writes everything as JSON (``--json``, default out/bench/missions.json).

Usage: ``python -m bench.missions [--seeds 1 2 3] [--frames local global]`` (about 15 s a flight on a
quiet machine).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.mission_flight import MissionTracking, fly_mission, reached_times_us, tracking_of

FRAMES = ("local", "global")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--frames", nargs="+", choices=FRAMES, default=list(FRAMES))
    parser.add_argument("--json", type=Path, default=Path("out/bench/missions.json"))
    args = parser.parse_args(argv)
    rows: list[dict[str, object]] = []
    trackings: list[MissionTracking] = []
    header = (
        f"{'frame':<7}{'seed':>5}{'rms xtrack':>12}{'max xtrack':>12}{'rms height':>12}"
        f"{'max arrival':>13}{'max est err':>13}{'flown s':>9}"
    )
    print(header)
    print("-" * len(header))
    for frame in args.frames:
        for seed in args.seeds:
            mission = fly_mission(seed, global_frame=frame == "global")
            tracking = tracking_of(mission)
            reached = reached_times_us(mission.client)
            flown_s = (max(reached.values()) - min(reached.values())) / 1e6
            print(_row(frame, seed, tracking, flown_s), flush=True)
            rows.append({"frame": frame, "seed": seed, "flown_s": flown_s, **asdict(tracking)})
            trackings.append(tracking)
    summary = {
        "rms_cross_track_m": float(np.mean([t.rms_cross_track_m for t in trackings])),
        "max_cross_track_m": float(np.mean([t.max_cross_track_m for t in trackings])),
        "rms_height_error_m": float(np.mean([t.rms_height_error_m for t in trackings])),
        "max_arrival_error_m": float(np.mean([t.max_arrival_error_m for t in trackings])),
        "max_estimate_error_m": float(np.mean([t.max_estimate_error_m for t in trackings])),
    }
    print("mean:", ", ".join(f"{k} {v:.3f}" for k, v in summary.items()))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"flights": rows, "mean": summary}, indent=2) + "\n")
    return 0


def _row(frame: str, seed: int, t: MissionTracking, flown_s: float) -> str:
    return (
        f"{frame:<7}{seed:>5}{t.rms_cross_track_m:>12.3f}{t.max_cross_track_m:>12.3f}"
        f"{t.rms_height_error_m:>12.3f}{t.max_arrival_error_m:>13.3f}{t.max_estimate_error_m:>13.3f}"
        f"{flown_s:>9.1f}"
    )


if __name__ == "__main__":
    sys.exit(main())
