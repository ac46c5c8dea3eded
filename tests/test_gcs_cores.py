"""The GCS panel's pure parts: the ground map's wire format and its place in the scene, the camera
overlay, the trajectories, the downlink's loss, the commands' fate, the status and controls, the
plots' windows."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from ground.gcs.feed import GpsHome, Snapshot
from ground.gcs.overlay import (
    INVALID_RGB,
    MEASURED_RGB,
    PREDICTED_RGB,
    OverlayStyle,
    draw_camera_view,
    predicted_flow_pxps,
)
from ground.gcs.plots import plottable
from ground.gcs.scene import POSITION_DEADBAND_M, gps_display_position, map_local_to_world, moved
from ground.gcs.series import SlidingWindow, trail_segments
from ground.gcs.status import (
    STATUS_BOX_EM,
    LinkEmulatorView,
    enabled_controls,
    failsafe_line,
    last_text,
    status_html,
    status_markdown,
    vision_line,
)
from ground.link_quality import SequenceLoss
from ground.operator.command_log import SETPOINT, UNANSWERED, WAITING, CommandLog
from ground.operator.trajectories import Anchor, circle, make_trajectory, square, velocity_profile
from protocol.camera import CameraModel
from protocol.ground_map import GroundMap, GroundMapError, decode_ground_map, encode_ground_map
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.messages import FlowPredictionMessage, VisionHealth, VisionStateMessage
from protocol.runtime.ground_status import TrajectoryStatus
from sim.node import ground_map_of
from sim.world import GroundTexture

CAMERA = CameraModel()


# --- the ground map ---------------------------------------------------------------------------------


def test_ground_map_round_trip_and_bad_payloads_are_refused_with_a_reason() -> None:
    pixels = np.random.default_rng(1).integers(0, 256, (30, 40), dtype=np.uint8)
    original = GroundMap(pixels, 0.25, (3.5, -4.75), seq=7)
    back = decode_ground_map(encode_ground_map(original))
    assert np.array_equal(back.pixels, pixels)
    assert (back.metres_per_texel, back.origin_ne_m, back.seq) == (0.25, (3.5, -4.75), 7)
    payload = encode_ground_map(original)
    for bad, why in (
        (payload[:10], "shorter"),
        (b"XXXX" + payload[4:], "magic"),
        (payload[:-1], "needs"),
    ):
        with pytest.raises(GroundMapError, match=why):
            decode_ground_map(bad)
    with pytest.raises(GroundMapError, match="metres_per_texel"):
        GroundMap(pixels, -1.0, (0.0, 0.0))


def test_the_simulator_sends_the_pyramid_level_that_fits_with_the_texture_s_origin() -> None:
    image = np.random.default_rng(2).integers(0, 256, (400, 600), dtype=np.uint8)
    texture = GroundTexture(image, 0.01, np.array([2.0, -3.0]))
    ground_map = ground_map_of(texture, 160)
    assert ground_map.pixels.shape == (100, 150)  # two halvings
    assert ground_map.metres_per_texel == pytest.approx(0.04)
    assert ground_map.origin_ne_m == (2.0, -3.0)


def test_the_scene_lays_the_map_north_up_east_right() -> None:
    ground_map = GroundMap(np.zeros((20, 40), np.uint8), 0.5, (5.0, -10.0))
    # viser's image plane: columns along +x, rows along +y, the centre at the node's origin.
    w, h = ground_map.width * 0.5, ground_map.height * 0.5
    first_texel = np.array([-w / 2 + 0.25, -h / 2 + 0.25])  # centre of (row 0, col 0)
    last_col = np.array([w / 2 - 0.25, -h / 2 + 0.25])  # centre of (row 0, col W-1)
    last_row = np.array([-w / 2 + 0.25, h / 2 - 0.25])  # centre of (row H-1, col 0)
    ne = map_local_to_world(ground_map, np.array([first_texel, last_col, last_row]))
    np.testing.assert_allclose(ne[0], [5.0, -10.0], atol=1e-9)
    np.testing.assert_allclose(ne[1], [5.0, -10.0 + 39 * 0.5], atol=1e-9)  # east along the row
    np.testing.assert_allclose(ne[2], [5.0 - 19 * 0.5, -10.0], atol=1e-9)  # south down the column


# --- the camera overlay -------------------------------------------------------------------------------


def _pixels_near(view: np.ndarray, uv: np.ndarray, rgb: tuple[int, int, int], radius: int = 3) -> int:
    u, v = np.round(uv).astype(int)
    patch = view[max(v - radius, 0) : v + radius + 1, max(u - radius, 0) : u + radius + 1].astype(int)
    return int(np.sum(np.all(np.abs(patch - np.array(rgb)) < 60, axis=-1)))


def test_overlay_draws_measured_and_predicted_arrows_and_marks_invalid_vectors() -> None:
    frame = np.full((240, 320), 128, np.uint8)
    points = CAMERA.region_centres_xy()
    flow = np.tile([40.0, 0.0], (9, 1))  # 40 px/s right: a 20 px arrow at 0.5 s
    valid = np.ones(9, bool)
    valid[0] = False
    flow[0] = np.nan
    quality = np.full(9, 200, np.uint8)
    predicted = np.tile([0.0, 40.0], (9, 1))  # down the image
    style = OverlayStyle(scale=2)
    view = draw_camera_view(frame, CAMERA, points, flow, valid, quality, predicted, style)
    assert view.shape == (480, 640, 3)
    cx, cy = CAMERA.principal_point_px
    for i in range(1, 9):
        base = (points[i] + [cx, cy]) * 2 + 0.5
        assert _pixels_near(view, base + np.array([30.0, 0.0]), MEASURED_RGB) > 0  # along the measured arrow
        assert _pixels_near(view, base + np.array([0.0, 30.0]), PREDICTED_RGB) > 0  # along the predicted one
        assert _pixels_near(view, base + np.array([0.0, -30.0]), MEASURED_RGB) == 0  # nothing the other way
    base0 = (points[0] + [cx, cy]) * 2 + 0.5
    assert _pixels_near(view, base0 + np.array([5.0, 5.0]), INVALID_RGB) > 0
    assert _pixels_near(view, base0 + np.array([30.0, 0.0]), MEASURED_RGB) == 0
    # The frame alone: grey.
    plain = draw_camera_view(frame, CAMERA, None, None, None, None, None, style)
    assert np.all(plain == 128)


def test_a_fast_flow_s_arrow_is_capped_and_keeps_its_tip_inside_the_frame() -> None:
    frame = np.full((240, 320), 128, np.uint8)
    points = CAMERA.region_centres_xy()
    flow = np.tile([0.0, 1000.0], (9, 1))  # 500 px at 0.5 s: far past the frame's bottom
    style = OverlayStyle(scale=2, max_arrow_px=20.0)
    view = draw_camera_view(frame, CAMERA, points, flow, np.ones(9, bool), np.full(9, 200), None, style)
    cx, cy = CAMERA.principal_point_px
    base = (points[7] + [cx, cy]) * 2 + 0.5  # the bottom row's middle point
    assert _pixels_near(view, base + np.array([0.0, 30.0]), MEASURED_RGB) > 0  # the capped arrow: 40 px
    assert _pixels_near(view, base + np.array([0.0, 55.0]), MEASURED_RGB) == 0  # and no further
    with pytest.raises(ValueError, match="max_arrow_px"):
        OverlayStyle(max_arrow_px=0.0)


def test_predicted_flow_is_eq_14_of_the_vehicle_s_prediction() -> None:
    points = CAMERA.region_centres_xy()
    descending = FlowPredictionMessage(0, np.zeros(3), np.array([0.0, 0.0, 0.5]), np.full(9, 2.0), True)
    flow = predicted_flow_pxps(CAMERA, points, descending)
    # Descending towards a flat ground: the flow points out of the centre, zero at the centre.
    np.testing.assert_allclose(flow[4], [0.0, 0.0], atol=1e-9)
    outward = np.sum(flow * points, axis=1)
    assert np.all(outward[np.arange(9) != 4] > 0)
    rates_only = dataclasses.replace(descending, valid=False)
    np.testing.assert_allclose(predicted_flow_pxps(CAMERA, points, rates_only), 0.0, atol=1e-12)


# --- trajectories -------------------------------------------------------------------------------------


ANCHOR = Anchor((1.0, 2.0), 1.5, math.pi / 2)  # heading east: forward = east, right = south


def test_square_goes_forward_right_back_left_and_ends_where_it_started() -> None:
    traj = square(ANCHOR, side_m=2.0, speed_mps=0.5)
    leg = 4.0
    corners = [traj.reference(k * leg).position_ne_m for k in range(5)]
    np.testing.assert_allclose(corners, [(1, 2), (1, 4), (-1, 4), (-1, 2), (1, 2)], atol=1e-9)
    assert traj.reference(2.0).position_ne_m == pytest.approx((1.0, 3.0))
    assert all(traj.reference(t).height_m == 1.5 for t in (0.0, 7.0, 100.0))
    assert traj.finished(16.0) and not traj.finished(15.9)


def test_circle_starts_forward_keeps_its_radius_and_closes() -> None:
    traj = circle(ANCHOR, radius_m=1.0, speed_mps=0.5)
    start = np.array(traj.reference(0.0).position_ne_m)
    np.testing.assert_allclose(start, [1.0, 2.0], atol=1e-9)
    early = np.array(traj.reference(0.2).position_ne_m)
    assert early[1] - start[1] > 0.09  # forward is east
    centre = np.array([0.0, 2.0])  # one radius to the right (south)
    for t in np.linspace(0.0, traj.duration_s, 17):
        assert np.linalg.norm(np.array(traj.reference(t).position_ne_m) - centre) == pytest.approx(1.0)
    np.testing.assert_allclose(traj.reference(traj.duration_s).position_ne_m, start, atol=1e-9)


def test_velocity_profile_is_forward_backward_right_left_with_pauses() -> None:
    traj = velocity_profile(ANCHOR, speed_mps=0.5, leg_s=6.0, pause_s=4.0)
    expected = {1.0: (0, 0.5), 7.0: (0, 0), 11.0: (0, -0.5), 21.0: (-0.5, 0), 31.0: (0.5, 0), 39.0: (0, 0)}
    for t, v in expected.items():
        ref = traj.reference(t)
        assert ref.kind == "velocity"
        np.testing.assert_allclose(ref.velocity_ne_mps, v, atol=1e-9)
    assert traj.duration_s == 40.0
    with pytest.raises(ValueError, match="unknown trajectory"):
        make_trajectory("figure_eight", ANCHOR)
    with pytest.raises(ValueError, match="starts in the air"):
        Anchor((0.0, 0.0), 0.0, 0.0)


# --- link quality and commands --------------------------------------------------------------------


def test_sequence_loss_counts_gaps_across_the_wrap_and_ignores_reordering() -> None:
    loss = SequenceLoss(window=100)
    for seq in [250, 251, 253, 254, 255, 0, 3, 2, 4]:  # 252, 1 and 2 lost, 2 arrives late
        loss.on_packet(seq)
    assert loss.lost == 3 and loss.out_of_order == 1
    assert loss.recent_loss_pct() == pytest.approx(100 * 3 / (3 + 9))


def test_command_log_reports_acks_refusals_with_the_vehicle_s_reason_and_silence() -> None:
    log = CommandLog()
    takeoff = log.sent("take-off", 1_000_000, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.state == WAITING
    log.acknowledged(mavlink.MAV_CMD_NAV_TAKEOFF, "MAV_RESULT_DENIED", 1_010_000)
    log.status_text("take-off refused: disarmed, arm first", 1_012_000)
    assert takeoff.refused and takeoff.describe() == "take-off: DENIED: take-off refused: disarmed, arm first"
    arm = log.sent("arm", 2_000_000, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    log.acknowledged(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "MAV_RESULT_ACCEPTED", 2_012_000)
    log.status_text("IDLE: armed", 2_013_000)
    assert not arm.refused and arm.reason == "" and arm.describe() == "arm: accepted (12 ms)"
    land = log.sent("land", 3_000_000, mavlink.MAV_CMD_NAV_LAND)
    log.resent(mavlink.MAV_CMD_NAV_LAND)
    log.unanswered(mavlink.MAV_CMD_NAV_LAND, 5_000_000)
    assert land.state == UNANSWERED and land.describe() == "land: no answer after 2 tries"
    setpoint = log.sent("position (SET_POSITION_TARGET_LOCAL_NED)", 6_000_000, None)
    assert setpoint.state == SETPOINT
    log.status_text("position command refused: the estimate has no horizontal position", 6_020_000)
    assert setpoint.refused and "no horizontal position" in setpoint.describe()


def test_repeated_setpoints_are_one_record_and_keep_the_history() -> None:
    log = CommandLog(capacity=3)
    log.sent("take-off", 1_000_000, mavlink.MAV_CMD_NAV_TAKEOFF)
    for k in range(25):  # a jog held for 5 s
        jog = log.sent("velocity (SET_POSITION_TARGET_LOCAL_NED)", 2_000_000 + k * 200_000, None)
    assert len(log.records) == 2 and log.records[0].label == "take-off"
    assert jog.repeats == 25 and jog.sent_us == 2_000_000 and jog.last_sent_us == 6_800_000
    assert jog.describe() == "velocity (SET_POSITION_TARGET_LOCAL_NED): sent (25 times)"
    log.status_text("velocity command refused: not flying", 7_000_000)  # within 1 s of the last one
    assert jog.refused
    again = log.sent("velocity (SET_POSITION_TARGET_LOCAL_NED)", 8_000_000, None)
    assert again is not jog and again.repeats == 1  # after a refusal: a new record


# --- status and controls ----------------------------------------------------------------------------


def _snapshot(**changes: object) -> Snapshot:
    fields: dict[str, Any] = {f.name: None for f in dataclasses.fields(Snapshot)}
    fields.update(
        time_us=10_000_000,
        mode="HOVER",
        armed=True,
        landed_state=mavlink.MAV_LANDED_STATE_IN_AIR,
        system_status=mavlink.MAV_STATE_ACTIVE,
        heartbeat_age_s=0.3,
        downlink_age_s=0.05,
        gps_satellites=0,
        radio={"bad_signature": 0, "unsigned": 0},
        signed=True,
        texts=(),
        commands=(),
        frames_received=0,
    )
    fields.update(changes)
    return Snapshot(**fields)


def test_controls_fit_the_mode() -> None:
    on_ground = enabled_controls("DISARMED")
    assert on_ground["arm"] and on_ground["takeoff"] and not on_ground["land"] and not on_ground["kill"]
    hover = enabled_controls("HOVER")
    assert hover["land"] and hover["jog"] and hover["trajectory"] and hover["kill"]
    assert not hover["arm"] and not hover["takeoff"] and not hover["manual_sticks"]
    manual = enabled_controls("MANUAL")
    assert manual["manual_sticks"] and manual["back_to_autonomous"] and not manual["jog"]
    assert enabled_controls("HOVER", trajectory_running=True)["stop_trajectory"]
    assert not any(enabled_controls(None).values())


def test_failsafe_countdown_while_the_uplink_is_silent_then_the_emergency_landing() -> None:
    cut = LinkEmulatorView(uplink_cut_since_us=8_000_000)
    assert "failsafe in 3.0 s" in failsafe_line(_snapshot(), cut)
    assert "failsafe in" not in failsafe_line(_snapshot(), LinkEmulatorView())
    # Both ways down: the downlink's silence is the uplink's, as far as the ground can tell.
    assert "failsafe in 1.0 s" in failsafe_line(_snapshot(downlink_age_s=4.0), LinkEmulatorView())
    assert "due" in failsafe_line(_snapshot(downlink_age_s=6.0), LinkEmulatorView())
    assert "EMERGENCY_LAND" in failsafe_line(_snapshot(mode="EMERGENCY_LAND"), cut)
    assert failsafe_line(_snapshot(mode="DISARMED"), cut) == ""


def test_status_shows_the_mode_and_a_refusal_in_words() -> None:
    log = CommandLog()
    log.sent("take-off", 1_000_000, mavlink.MAV_CMD_NAV_TAKEOFF)
    log.acknowledged(mavlink.MAV_CMD_NAV_TAKEOFF, "MAV_RESULT_DENIED", 1_010_000)
    log.status_text("take-off refused: disarmed, arm first", 1_011_000)
    from ground.gcs.feed import CommandView

    commands = tuple(
        CommandView(r.number, r.label, r.describe(), r.refused, False, r.sent_us) for r in log.records
    )
    text = status_markdown(_snapshot(mode="DISARMED", armed=False, commands=commands), LinkEmulatorView(), {})
    assert text.startswith("### DISARMED")
    assert "REFUSED take-off: DENIED: take-off refused: disarmed, arm first" in text


def test_status_shows_the_trajectory_being_flown() -> None:
    flying = _snapshot(trajectory=TrajectoryStatus("square", 4.2, 20.0))
    assert "**trajectory** square: 4 of 20 s" in status_markdown(flying, LinkEmulatorView(), {})
    assert "trajectory" not in status_markdown(_snapshot(), LinkEmulatorView(), {})


def test_status_html_is_a_fixed_box_with_the_heading_and_escaped_texts() -> None:
    html = status_html("### HOVER\n\n**armed** yes &nbsp; x\n\n**vehicle says** a <b> & c")
    assert html.startswith(f"<div style='height:{STATUS_BOX_EM}em;overflow-y:auto")
    assert "<h3 style='margin:0 0 0.3em 0;font-size:1.5em'>HOVER</h3>" in html
    assert "<p style='margin:0 0 0.35em 0'><b>armed</b> yes &nbsp; x</p>" in html
    assert "a &lt;b&gt; &amp; c" in html  # the vehicle's text is text


def test_chunked_status_texts_are_joined_again() -> None:
    first = "TEST ONLY: flying on simulator truth (onboard.test"
    assert len(first) == 50
    texts = ((1_000_000, 4, first), (1_000_200, 4, "_truth_estimator), not on vision"))
    assert last_text(texts) == "(WARNING) " + first + "_truth_estimator), not on vision"


# --- plots, trails and the GPS home -----------------------------------------------------------------


def test_sliding_window_keeps_the_last_window_and_plots_stay_drawable() -> None:
    window = SlidingWindow(2, window_s=1.0)
    for k in range(30):
        window.append(k * 100_000, (k, None))
    t, values = window.arrays(origin_us=2_000_000)
    assert len(t) == 11 and t[0] == pytest.approx(-0.1) and t[-1] == pytest.approx(0.9)
    assert np.all(np.isnan(values[:, 1]))
    safe = plottable(t, values)
    assert safe is not None and len(safe[0]) == 11  # a series without data: one point, no trimming
    assert np.isfinite(safe[1][0, 1]) and np.all(np.isnan(safe[1][1:, 1]))
    # The plot starts at the latest first sample of the series with data: no flat line drawn
    # from the window's start to a series' first sample.
    t4 = np.arange(4.0)
    starts_late = plottable(t4, np.array([[np.nan, 1.0], [np.nan, 2.0], [5.0, 3.0], [np.nan, 4.0]]))
    assert starts_late is not None
    np.testing.assert_array_equal(starts_late[0], [2.0, 3.0])
    np.testing.assert_array_equal(starts_late[1], [[5.0, 3.0], [np.nan, 4.0]])
    last_only = plottable(t4, np.array([[np.nan, np.nan], [np.nan, np.nan], [np.nan, np.nan], [7.0, np.nan]]))
    assert last_only is not None and len(last_only[0]) == 2
    np.testing.assert_array_equal(last_only[1][0], [7.0, 7.0])  # the empty series' point under the other's
    assert plottable(t4, np.full((4, 2), np.nan)) is None
    assert plottable(t4[:1], np.ones((1, 2))) is None
    with pytest.raises(ValueError, match="values"):
        window.append(5_000_000, (1.0,))


def test_trails_join_steps_larger_than_the_threshold() -> None:
    points = np.array([[0, 0, 0], [0.001, 0, 0], [1, 0, 0], [np.nan, 0, 0], [1, 1, 0]], dtype=float)
    segments = trail_segments(points, min_step_m=0.02)
    np.testing.assert_allclose(segments, [[[0, 0, 0], [1, 0, 0]], [[1, 0, 0], [1, 1, 0]]])
    assert trail_segments(points[:1]).shape == (0, 2, 3)


def test_the_gps_is_shown_at_the_estimate_s_height() -> None:
    fix = _snapshot(gps_ned_m=(1.0, 2.0, -7.0), position_ned_m=(0.9, 2.1, -1.5))
    assert gps_display_position(fix) == (1.0, 2.0, -1.5)
    no_height = _snapshot(gps_ned_m=(1.0, 2.0, 4.0), position_ned_m=(0.0, 0.0, math.nan))
    assert gps_display_position(no_height) == (1.0, 2.0, 0.0)
    assert gps_display_position(_snapshot()) is None


def test_poses_within_the_deadband_are_not_sent_again() -> None:
    here = np.array([1.0, 2.0, -1.5])
    assert not moved(here, (1.0 + 0.8 * POSITION_DEADBAND_M, 2.0, -1.5), POSITION_DEADBAND_M)
    assert moved(here, (1.0, 2.0, -1.5 - 1.5 * POSITION_DEADBAND_M), POSITION_DEADBAND_M)


def test_gps_home_follows_the_fixes_on_the_ground_and_freezes_when_armed() -> None:
    home = GpsHome()
    home.update(35.0, 140.0, 40.0, armed=False)
    assert home.origin is not None and home.origin.lat_deg == 35.0
    home.update(35.001, 140.0, 40.0, armed=False)
    moved = home.origin.lat_deg
    assert 35.0 < moved < 35.001
    home.update(36.0, 141.0, 90.0, armed=True)
    assert home.origin.lat_deg == moved


def test_the_vision_line_reads_the_vehicle_s_vision_state() -> None:
    assert "no OFNAV_VISION_STATE" in vision_line(_snapshot())
    state = VisionStateMessage(
        time_us=9_000_000,
        velocity_frd_mps=np.zeros(3),
        velocity_std_mps=np.full(3, 0.02),
        height_m=1.5,
        height_std_m=0.03,
        depth_m=np.full(9, 1.5),
        odometer_ne_m=np.zeros(2),
        nis=math.nan,
        vectors_used=7,
        health=VisionHealth.INITIALISED | VisionHealth.COASTING,
    )
    line = vision_line(_snapshot(vision=state))
    assert "initialised, COASTING;" in line and "7 vectors used" in line and "NIS -," in line
    assert "height 1.50 +- 0.03 m" in line
