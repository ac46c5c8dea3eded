"""``ofnav flow``: the ground's optic flow alone on a video, a camera or a folder of images.

ofnav flow VIDEO_OR_DEVICE [--out DIR] [--format csv|jsonl] [--max-frames N] [--gyro-csv FILE]

No vehicle is involved: the search centres come from the vector Kalman filter's own track (NONE
prediction), or from camera rates read from a CSV file (ROTATION prediction: columns time_s, wx, wy,
wz in rad/s, camera axes x right, y down, z along the optical axis). Frames are converted to 320x240
grey and paired at 10 Hz by their timestamps, exactly as in the ground node (:mod:`ground.flow_stage`).

Writes into the output folder: the vectors (``vectors.csv``, one row per vector per frame pair, or
``vectors.jsonl``, one flow field per line), ``strip.png`` (frame pairs side by side with the flow
drawn as arrows, green valid, red not), optionally ``annotated.mp4``, and ``summary.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from ground.flow import FlowField
from ground.flow_stage import FlowStage, FlowStageConfig
from ground.sources import open_source
from protocol.camera import N_REGIONS, CameraModel
from protocol.mavlink.messages import FlowPredictionMessage

CSV_COLUMNS = (
    "pair",
    "time_us",
    "time_prev_us",
    "region",
    "x_px",
    "y_px",
    "flow_x_pxps",
    "flow_y_pxps",
    "dx_px",
    "dy_px",
    "quality",
    "flags",
    "valid",
    "search_radius_px",
    "prediction_mode",
)


def read_gyro_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times [us] (M,), camera rates [rad/s] (M, 3)) from a CSV with columns time_s, wx, wy, wz."""
    rows = np.atleast_2d(np.loadtxt(path, delimiter=",", comments="#", ndmin=2, usecols=(0, 1, 2, 3)))
    if rows.shape[0] < 1 or not np.all(np.isfinite(rows)):
        raise ValueError(f"{path}: need finite rows of time_s, wx, wy, wz")
    order = np.argsort(rows[:, 0])
    return np.rint(rows[order, 0] * 1e6).astype(np.int64), rows[order, 1:4]


def draw_field(frame: np.ndarray, field: FlowField, arrow_scale: float) -> np.ndarray:
    """The newer frame in colour, each valid vector drawn from where the point was (scaled) in green,
    each point without a valid vector as a red cross."""
    camera_centre = np.array([(frame.shape[1] - 1) / 2.0, (frame.shape[0] - 1) / 2.0])
    image = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    d = field.measurement.displacement_px
    for k in range(len(field.valid)):
        tip = field.positions_px[k] + camera_centre
        if not field.valid[k]:
            cv2.drawMarker(image, tuple(np.rint(tip).astype(int)), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 7, 1)
            continue
        colour = (0, 220, 0)
        if np.all(np.isfinite(d[k])):
            tail = tip - arrow_scale * d[k]
            cv2.arrowedLine(
                image,
                tuple(np.rint(tail).astype(int)),
                tuple(np.rint(tip).astype(int)),
                colour,
                1,
                cv2.LINE_AA,
                tipLength=0.25,
            )
        cv2.circle(image, tuple(np.rint(tip).astype(int)), 2, colour, -1, cv2.LINE_AA)
    label = f"{field.time_us / 1e6:.2f} s  {field.prediction_mode.name}  x{arrow_scale:g}"
    cv2.putText(image, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1, cv2.LINE_AA)
    return image


def _rows(pair: int, field: FlowField) -> list[list]:
    d = field.measurement.displacement_px
    return [
        [
            pair,
            field.time_us,
            field.time_prev_us,
            k,
            round(float(field.positions_px[k, 0]), 3),
            round(float(field.positions_px[k, 1]), 3),
            float(field.flow_pxps[k, 0]),
            float(field.flow_pxps[k, 1]),
            float(d[k, 0]),
            float(d[k, 1]),
            int(field.quality[k]),
            int(field.flags[k]),
            int(field.valid[k]),
            int(field.search_radius_px[k]),
            field.prediction_mode.name,
        ]
        for k in range(len(field.valid))
    ]


def _json_line(pair: int, field: FlowField) -> str:
    def clean(a: np.ndarray) -> list:
        return [None if not np.isfinite(v) else round(float(v), 4) for v in a]

    return json.dumps(
        {
            "pair": pair,
            "time_us": field.time_us,
            "time_prev_us": field.time_prev_us,
            "x_px": clean(field.positions_px[:, 0]),
            "y_px": clean(field.positions_px[:, 1]),
            "flow_x_pxps": clean(field.flow_pxps[:, 0]),
            "flow_y_pxps": clean(field.flow_pxps[:, 1]),
            "quality": field.quality.tolist(),
            "flags": field.flags.tolist(),
            "search_radius_px": field.search_radius_px.tolist(),
            "prediction_mode": field.prediction_mode.name,
        }
    )


def run_flow(
    spec: str,
    out_dir: Path,
    fmt: str = "csv",
    max_frames: int | None = None,
    gyro_csv: Path | None = None,
    fps: float = 25.0,
    max_interval_s: float | None = None,
    strip_pairs: int = 8,
    arrow_scale: float = 3.0,
    video: bool = False,
) -> dict:
    """Run the optic flow over a source and write the outputs (see the module docstring).

    Returns the summary written to ``summary.json``.
    """
    camera = CameraModel()
    source = open_source(spec, rate_hz=fps)
    source_fps = getattr(source, "fps", fps)
    interval = max_interval_s if max_interval_s is not None else max(0.3, 2.5 / source_fps)
    stage = FlowStage(FlowStageConfig(max_pair_interval_s=interval), camera)
    gyro = read_gyro_csv(gyro_csv) if gyro_csv is not None else None
    out_dir.mkdir(parents=True, exist_ok=True)
    vectors_path = out_dir / ("vectors.csv" if fmt == "csv" else "vectors.jsonl")
    writer_file = vectors_path.open("w", newline="")
    csv_writer = csv.writer(writer_file) if fmt == "csv" else None
    if csv_writer is not None:
        csv_writer.writerow(CSV_COLUMNS)
    video_writer = None
    panels: list[tuple[np.ndarray, FlowField]] = []
    fields = 0
    wall = []
    try:
        with source:
            for frame in source:
                if max_frames is not None and source.stats.frames > max_frames:
                    break
                if gyro is not None:
                    t, rates = gyro
                    omega_C = np.array([np.interp(frame.time_us, t, rates[:, i]) for i in range(3)])
                    stage.on_vehicle_prediction(
                        FlowPredictionMessage(
                            time_us=frame.time_us,
                            gyro_frd_radps=camera.R_BC @ omega_C,
                            velocity_frd_mps=np.zeros(3),
                            depth_m=np.full(N_REGIONS, np.nan),
                            valid=False,
                        )
                    )
                start = time.perf_counter()
                field = stage.on_frame(frame)
                if field is None:
                    continue
                wall.append(time.perf_counter() - start)
                if csv_writer is not None:
                    csv_writer.writerows(_rows(fields, field))
                else:
                    writer_file.write(_json_line(fields, field) + "\n")
                annotated = draw_field(frame.pixels, field, arrow_scale)
                panels.append((annotated, field))
                if video:
                    if video_writer is None:
                        h, w = annotated.shape[:2]
                        fourcc = cv2.VideoWriter.fourcc(*"mp4v")
                        video_writer = cv2.VideoWriter(str(out_dir / "annotated.mp4"), fourcc, 10.0, (w, h))
                    video_writer.write(annotated)
                fields += 1
    finally:
        writer_file.close()
        if video_writer is not None:
            video_writer.release()
    files = [vectors_path.name]
    if panels:
        chosen = np.linspace(0, len(panels) - 1, min(strip_pairs, len(panels))).round().astype(int)
        tiles = [panels[i][0] for i in chosen]
        columns = 4
        while len(tiles) % columns:
            tiles.append(np.zeros_like(tiles[0]))
        rows = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
        cv2.imwrite(str(out_dir / "strip.png"), np.vstack(rows))
        files.append("strip.png")
    if video and video_writer is not None:
        files.append("annotated.mp4")
    valid = np.array([p[1].valid for p in panels]) if panels else np.zeros((0, N_REGIONS), dtype=bool)
    summary = {
        "source": spec,
        "source_stats": vars(source.stats),
        "stage": stage.stats.as_dict(),
        "fields": fields,
        "valid_fraction": float(valid.mean()) if valid.size else None,
        "ms_per_pair": {
            "median": float(np.median(wall) * 1e3) if wall else None,
            "p95": float(np.percentile(wall, 95) * 1e3) if wall else None,
        },
        "files": [*files, "summary.json"],
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav flow`` to the ``ofnav`` command."""
    flow = subparsers.add_parser(
        "flow", help="run the ground's optic flow on a video file, camera or image folder and draw it"
    )
    flow.add_argument("source", help="a video file, a stream URL, a camera index (0) or a folder of images")
    flow.add_argument("--out", type=Path, help="output folder (default out/flow-<source name>)")
    flow.add_argument("--format", choices=("csv", "jsonl"), default="csv", help="vector file format")
    flow.add_argument("--max-frames", type=int, help="stop after this many frames")
    flow.add_argument("--gyro-csv", type=Path, help="camera rates: CSV of time_s, wx, wy, wz [rad/s]")
    flow.add_argument("--fps", type=float, default=25.0, help="frame rate of a folder of images [Hz]")
    flow.add_argument("--max-interval", type=float, help="longest frame pair measured [s]")
    flow.add_argument("--strip", type=int, default=8, help="frame pairs in strip.png")
    flow.add_argument("--arrow-scale", type=float, default=3.0, help="arrow length per pixel of motion")
    flow.add_argument("--video", action="store_true", help="also write annotated.mp4")
    flow.set_defaults(func=_flow_command)


def _flow_command(args: argparse.Namespace) -> int:
    name = Path(str(args.source).rstrip("/")).stem or "source"
    out = args.out or Path("out") / f"flow-{name}"
    try:
        summary = run_flow(
            args.source,
            out,
            fmt=args.format,
            max_frames=args.max_frames,
            gyro_csv=args.gyro_csv,
            fps=args.fps,
            max_interval_s=args.max_interval,
            strip_pairs=args.strip,
            arrow_scale=args.arrow_scale,
            video=args.video,
        )
    except (OSError, ValueError) as error:
        print(f"ofnav flow: {error}", file=sys.stderr)
        return 2
    stage = summary["stage"]
    print(
        f"{summary['source_stats']['frames']} frames, {summary['fields']} flow fields "
        f"({stage['frames_late']} late, {stage['frames_dropped']} dropped, "
        f"{stage['frames_bad']} bad frames); "
        f"valid vectors {summary['valid_fraction']}; {summary['ms_per_pair']['median']} ms per pair (median)"
    )
    print(f"results in {out}/: " + ", ".join(summary["files"]))
    return 0
