"""The camera's two anti-aliasing methods side by side: time per frame and how much the images differ.

``"supersample"`` renders 2x larger and area-averages; ``"mip"`` warps once at the camera's resolution
from a prefiltered pyramid level (:mod:`sim.camera`). For each ground and height the bench renders the
same poses (a few attitudes and yaws) both ways, without noise, and compares: mean absolute difference,
RMS difference and PSNR [DN of 255], against the read noise (sigma, and sqrt(2) sigma: the RMS
difference of two exposures of the same view). Then it times whole frames (noise included) both ways,
with and without motion blur. Prints a table and writes JSON (``--json``, default
out/bench/camera_render.json).

Usage: ``python -m bench.camera_render [--poses N] [--frames N]``
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.side_by_side import write_json
from protocol.camera import CameraModel
from protocol.conventions import rotation_from_euler_321
from sim.camera import CameraRenderer, RenderParams
from sim.world import GROUND_NAMES, make_ground

HEIGHTS_M = (0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 20.0)
#: The flights' heights (take-off to the highest hover of the shipped scenarios).
FLIGHT_HEIGHTS_M = (0.3, 2.0)


def poses(height_m: float, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` poses at ``height_m``: small tilts, spread yaws and positions (R_WB, p_W)."""
    out = []
    for k in range(n):
        R_WB = rotation_from_euler_321(0.05 * np.sin(k), 0.04 * np.cos(k), 0.7 * k).as_matrix()
        out.append((R_WB, np.array([0.3 * k, -0.2 * k, -height_m])))
    return out


def compare_images(ground_name: str, n_poses: int) -> list[dict]:
    """Per height: the difference of the noise-free images of both methods over ``n_poses`` poses."""
    ground = make_ground(ground_name, np.random.default_rng(3))
    camera = CameraModel()
    clean = RenderParams(noise_sigma_dn=0.0)
    old = CameraRenderer(camera, ground, replace(clean, anti_aliasing="supersample"))
    new = CameraRenderer(camera, ground, replace(clean, anti_aliasing="mip"))
    rows = []
    rng = np.random.default_rng(0)
    for height_m in HEIGHTS_M:
        diffs, stds = [], []
        for R_WB, p_W in poses(height_m, n_poses):
            a = old.render(R_WB, p_W, rng).astype(np.float64)
            b = new.render(R_WB, p_W, rng).astype(np.float64)
            diffs.append(a - b)
            stds.append(a.std())
        d = np.stack(diffs)
        rms = float(np.sqrt(np.mean(d**2)))
        rows.append(
            {
                "ground": ground_name,
                "height_m": height_m,
                "mean_abs_diff_dn": float(np.mean(np.abs(d))),
                "rms_diff_dn": rms,
                "psnr_db": float(20 * np.log10(255.0 / rms)) if rms > 0 else float("inf"),
                "image_std_dn": float(np.mean(stds)),
            }
        )
    return rows


def time_frames(anti_aliasing: str, blur_samples: int, frames: int) -> dict:
    """Whole frames (noise included) along a slow spiral at hover height [ms per frame]."""
    ground = make_ground("grass", np.random.default_rng(3))
    params = RenderParams(anti_aliasing=anti_aliasing, blur_samples=blur_samples)
    renderer = CameraRenderer(CameraModel(), ground, params)
    rng = np.random.default_rng(0)
    v_W, omega_B = np.array([0.5, 0.2, 0.0]), np.array([0.0, 0.0, 0.3])
    times = []
    for i in range(frames + 10):
        angle = 0.02 * i
        R_WB = rotation_from_euler_321(0.0, 0.0, angle).as_matrix()
        p_W = np.array([0.01 * i, 0.005 * i, -1.5 - 0.001 * i])
        start = time.perf_counter()
        renderer.render_moving(R_WB, p_W, v_W, omega_B, rng)
        times.append(time.perf_counter() - start)
    ms = np.array(times[10:]) * 1e3  # the first frames make the blurred level
    return {
        "anti_aliasing": anti_aliasing,
        "blur_samples": blur_samples,
        "frames": len(ms),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=6, help="poses compared per ground and height")
    parser.add_argument("--frames", type=int, default=200, help="frames timed per method")
    parser.add_argument("--json", type=Path, default=Path("out/bench/camera_render.json"))
    args = parser.parse_args(argv)

    sigma = RenderParams().noise_sigma_dn
    rows = [row for name in GROUND_NAMES for row in compare_images(name, args.poses)]
    print(f"supersample (2x) vs mip, noise-free images; read noise sigma {sigma:.1f} DN")
    print(f"{'ground':20s} {'height m':>8s} {'MAD DN':>7s} {'RMS DN':>7s} {'PSNR dB':>8s} {'image std':>9s}")
    for r in rows:
        print(
            f"{r['ground']:20s} {r['height_m']:8.1f} {r['mean_abs_diff_dn']:7.2f} {r['rms_diff_dn']:7.2f} "
            f"{r['psnr_db']:8.1f} {r['image_std_dn']:9.1f}"
        )
    low, high = FLIGHT_HEIGHTS_M
    in_flight = [r for r in rows if low <= r["height_m"] <= high]
    worst_flight = max(r["rms_diff_dn"] for r in in_flight)
    worst = max(r["rms_diff_dn"] for r in rows)
    print(
        f"worst RMS difference: {worst_flight:.2f} DN at the flights' heights ({low}-{high} m), "
        f"{worst:.2f} DN at any; read noise {sigma:.1f} DN, two exposures differ by "
        f"{np.sqrt(2) * sigma:.2f} DN RMS"
    )
    timings = [time_frames(method, blur, args.frames) for blur in (1, 4) for method in ("supersample", "mip")]
    header = f"{'method':12s} {'blur samples':>12s} {'median ms':>10s} {'p95 ms':>8s}"
    print(f"\n{header}  (whole frames, 320x240)")
    for t in timings:
        print(f"{t['anti_aliasing']:12s} {t['blur_samples']:12d} {t['median_ms']:10.3f} {t['p95_ms']:8.3f}")
    result = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform()},
        "noise_sigma_dn": sigma,
        "flight_heights_m": list(FLIGHT_HEIGHTS_M),
        "worst_rms_diff_dn_flight_heights": worst_flight,
        "worst_rms_diff_dn": worst,
        "images": rows,
        "timings": timings,
    }
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
