"""What `ofnav run` writes: metrics.json, a tlog pymavlink's mavlogdump reads, and the plots."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ofnav.cli import main
from protocol.mavlink.install import install


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "velocity_square", "--duration", "25", "--out", str(out)]) == 0
    return out


def test_run_writes_metrics_log_and_plots(run_dir: Path) -> None:
    names = {p.name for p in run_dir.iterdir()}
    assert {
        "metrics.json",
        "flight.tlog",
        "flight.frames",
        "trajectory.png",
        "height.png",
        "velocity.png",
        "attitude.png",
        "modes.png",
        "position.png",
        "integrated_flow.png",
        "flow.png",
    } <= names
    for png in run_dir.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["estimator"] == "vision"
    # The speed itself is bench/sim_speed.py's: here, that the figure is the duration over the wall time.
    assert metrics["wall_time_s"] > 0
    assert metrics["real_time_factor"] == pytest.approx(
        metrics["duration_s"] / metrics["wall_time_s"], rel=0.01
    )
    assert metrics["frames_rendered"] == 25 * 25 + 1  # at 0, 40 ms, ..., 25 s inclusive
    assert metrics["takeoff"]["overshoot_m"] is not None
    assert metrics["gps_vs_truth"]["horizontal_rmse_m"] < 2.5


def test_mavlogdump_reads_the_tlog(run_dir: Path) -> None:
    install()
    mavlogdump = Path(sys.executable).parent / "mavlogdump.py"
    env = dict(os.environ, MAVLINK20="1")
    out = subprocess.run(
        [
            sys.executable,
            str(mavlogdump),
            "--dialect",
            "ofnav",
            "--types",
            "OFNAV_SIM_TRUTH,HEARTBEAT,COMMAND_ACK",
            str(run_dir / "flight.tlog"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=True,
    ).stdout
    lines = out.splitlines()
    assert sum("OFNAV_SIM_TRUTH" in line for line in lines) == pytest.approx(50 * 25, abs=2)
    assert any("HEARTBEAT" in line and "custom_mode" in line for line in lines)
    assert sum("COMMAND_ACK" in line for line in lines) == 2  # arm and take-off


def test_run_list_names_the_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--list"]) == 0
    listing = capsys.readouterr().out
    assert "hover" in listing and "velocity_square" in listing


def test_bad_scenario_file_is_reported_not_raised(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_s = 5\n[[commands]]\nat_s = 1\ndo = "takeoff"\n')
    assert main(["run", str(bad)]) == 2
    assert "commands[0].height_m: missing" in capsys.readouterr().err
