"""The simulated downward camera: geometry conventions, translation, anti-aliasing, noise, grounds."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import cv2
import numpy as np
import pytest

from protocol.camera import CameraModel
from protocol.conventions import rotation_from_euler_321
from sim.camera import ANTI_ALIASING, CameraRenderer, RenderParams
from sim.world import GROUND_NAMES, GroundTexture, centred_origin_ne_m, checkerboard, make_ground

CLEAN = RenderParams(noise_sigma_dn=0.0)
HOVER_HEIGHT_M = 1.5


def R_WB_from(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return rotation_from_euler_321(roll, pitch, yaw).as_matrix()


def dot_ground(
    point_ne_m: np.ndarray, sigma_m: float = 0.015, metres_per_texel: float = 0.005
) -> GroundTexture:
    """Dark ground (20 DN) with one Gaussian bright dot centred exactly on ``point_ne_m``."""
    n = 800
    origin = centred_origin_ne_m((n, n), metres_per_texel)
    rows, cols = np.mgrid[0:n, 0:n]
    north = origin[0] - rows * metres_per_texel
    east = origin[1] + cols * metres_per_texel
    r2 = (north - point_ne_m[0]) ** 2 + (east - point_ne_m[1]) ** 2
    image = 20.0 + 200.0 * np.exp(-r2 / (2 * sigma_m**2))
    return GroundTexture(np.rint(image).astype(np.uint8), metres_per_texel, origin)


def dot_centroid_px(image: np.ndarray, half_window: int = 14) -> np.ndarray:
    """Intensity centroid (column, row) of the dot above the 20 DN background, around its peak."""
    v0, u0 = np.unravel_index(np.argmax(image), image.shape)
    window = image[v0 - half_window : v0 + half_window + 1, u0 - half_window : u0 + half_window + 1]
    weight = np.clip(window.astype(float) - 20.0, 0.0, None)
    vv, uu = np.mgrid[-half_window : half_window + 1, -half_window : half_window + 1]
    return np.array([u0 + (weight * uu).sum() / weight.sum(), v0 + (weight * vv).sum() / weight.sum()])


def image_moments_px2(image: np.ndarray) -> np.ndarray:
    """(variance along columns, variance along rows) [px^2] of the dot's brightness above 20 DN."""
    weight = np.clip(image.astype(float) - 20.0, 0.0, None)
    vv, uu = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    total = weight.sum()
    mu, mv = (weight * uu).sum() / total, (weight * vv).sum() / total
    return np.array([(weight * (uu - mu) ** 2).sum() / total, (weight * (vv - mv) ** 2).sum() / total])


def expected_pixel(camera: CameraModel, R_WB: np.ndarray, p_W: np.ndarray, point_W: np.ndarray) -> np.ndarray:
    c_W = p_W + R_WB @ camera.t_B_m
    R_WC = R_WB @ camera.R_BC
    return camera.pixel_from_xy(camera.project((R_WC.T @ (point_W - c_W))[None, :]))[0]


@pytest.fixture(scope="module")
def grass() -> GroundTexture:
    return make_ground("grass", np.random.default_rng(11))


@pytest.fixture(scope="module")
def indoor() -> GroundTexture:
    return make_ground("indoor_floor", np.random.default_rng(12))


# --------------------------------------------------------------------------------------------------
# Geometry conventions


@pytest.mark.parametrize(
    ("point_ne", "p_W", "attitude"),
    [
        ((0.123, -0.234), (0.05, -0.10, -1.5), (0.06, -0.08, 0.7)),
        ((0.62, 0.41), (0.30, 0.75, -1.2), (-0.10, 0.05, -2.4)),
    ],
)
def test_dot_lands_where_the_camera_model_projects_it(
    point_ne: tuple[float, float], p_W: tuple[float, float, float], attitude: tuple[float, float, float]
) -> None:
    camera = CameraModel(t_B_m=np.array([0.03, -0.02, 0.05]))
    point_W = np.array([*point_ne, 0.0])
    renderer = CameraRenderer(camera, dot_ground(point_W[:2]), CLEAN)
    R_WB, position_W = R_WB_from(*attitude), np.array(p_W)
    expected = expected_pixel(camera, R_WB, position_W, point_W)
    assert 20 < expected[0] < 300 and 20 < expected[1] < 220  # well inside the image
    image = renderer.render(R_WB, position_W, np.random.default_rng(0))
    assert image.shape == (240, 320) and image.dtype == np.uint8
    np.testing.assert_allclose(dot_centroid_px(image), expected, atol=0.3)


def test_forward_motion_moves_content_down_and_rightward_motion_moves_it_left() -> None:
    camera = CameraModel()
    point_W = np.zeros(3)
    renderer = CameraRenderer(camera, dot_ground(point_W[:2]), CLEAN)
    rng = np.random.default_rng(0)
    R_WB = R_WB_from(yaw=0.0)
    step_m = 0.1
    shift_px = step_m * camera.focal_px / HOVER_HEIGHT_M  # 20 px
    centre = np.array(camera.principal_point_px)
    here = dot_centroid_px(renderer.render(R_WB, np.array([0.0, 0.0, -HOVER_HEIGHT_M]), rng))
    north = dot_centroid_px(renderer.render(R_WB, np.array([step_m, 0.0, -HOVER_HEIGHT_M]), rng))
    east = dot_centroid_px(renderer.render(R_WB, np.array([0.0, step_m, -HOVER_HEIGHT_M]), rng))
    np.testing.assert_allclose(here, centre, atol=0.3)
    np.testing.assert_allclose(north - here, [0.0, +shift_px], atol=0.3)  # flows towards the bottom
    np.testing.assert_allclose(east - here, [-shift_px, 0.0], atol=0.3)  # flows to the left


# --------------------------------------------------------------------------------------------------
# Translation


def phase_shift_px(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(dx, dy) [px] by which the interior of ``before`` moved to reach ``after``."""
    a, b = (img[20:-20, 20:-20].astype(np.float64) for img in (before, after))
    window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_64F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, window)
    return np.array([dx, dy])


@pytest.mark.parametrize(
    ("height_m", "yaw", "step_ne_px", "expected_shift_px"),
    [
        (1.5, 0.0, (10, 0), (0, 10)),  # forward: content moves down
        (1.5, 0.0, (0, 10), (-10, 0)),  # right: content moves left
        (1.5, np.pi / 2, (0, 10), (0, 10)),  # facing east, moving east is forward
        (2.0, 0.0, (10, 0), (0, 10)),  # 10 px is not a whole number of texels here
    ],
)
def test_translation_by_ten_pixels_of_ground_shifts_the_image_by_ten_pixels(
    grass: GroundTexture,
    height_m: float,
    yaw: float,
    step_ne_px: tuple[int, int],
    expected_shift_px: tuple[int, int],
) -> None:
    camera = CameraModel()
    renderer = CameraRenderer(camera, grass, CLEAN)
    rng = np.random.default_rng(0)
    R_WB = R_WB_from(yaw=yaw)
    p0 = np.array([1.3, -2.1, -height_m])
    metres_per_px = height_m / camera.focal_px
    p1 = p0 + np.array([*step_ne_px, 0.0]) * metres_per_px
    shift = phase_shift_px(renderer.render(R_WB, p0, rng), renderer.render(R_WB, p1, rng))
    np.testing.assert_allclose(shift, expected_shift_px, atol=0.05)


# --------------------------------------------------------------------------------------------------
# Anti-aliasing


@pytest.mark.parametrize("anti_aliasing", ANTI_ALIASING)
def test_fine_checkerboard_from_high_up_renders_uniform_grey_where_point_sampling_aliases(
    anti_aliasing: str,
) -> None:
    board = checkerboard(square_m=0.015, size_m=5.0, metres_per_texel=0.005)
    camera = CameraModel()
    renderer = CameraRenderer(camera, board, replace(CLEAN, anti_aliasing=anti_aliasing))
    # From 31 m a pixel spans 0.1 m of ground: about 7 squares across.
    R_WB, p_W = R_WB_from(0.03, -0.02, 0.3), np.array([0.4, 0.7, -31.3])
    image = renderer.render(R_WB, p_W, np.random.default_rng(0))
    assert image.std() < 5.0
    assert abs(image.mean() - 127.5) < 3.0
    H = renderer.texel_to_pixel_homography(R_WB, p_W, level=0, supersample=1)
    naive = cv2.warpPerspective(
        board.image, H, (320, 240), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REFLECT
    )
    assert naive.std() > 50.0


@pytest.mark.parametrize("anti_aliasing", ANTI_ALIASING)
def test_checkerboard_the_camera_resolves_keeps_its_contrast_from_high_up(anti_aliasing: str) -> None:
    board = checkerboard(square_m=0.5, size_m=40.0, metres_per_texel=0.02)
    renderer = CameraRenderer(CameraModel(), board, replace(CLEAN, anti_aliasing=anti_aliasing))
    image = renderer.render(
        R_WB_from(0.03, -0.02, 0.3), np.array([0.4, 0.7, -31.3]), np.random.default_rng(0)
    )
    assert image.std() > 100.0  # squares 5 px across: mostly clean black and white


@pytest.mark.parametrize(("height_m", "max_rms_dn"), [(0.5, 1.0), (1.5, 2.0), (2.0, 2.3), (5.0, 2.0)])
def test_mip_images_match_the_supersampled_ones_within_the_read_noise(
    grass: GroundTexture, height_m: float, max_rms_dn: float
) -> None:
    """One warp from a blurred pyramid level draws what rendering 2x larger and averaging draws, to
    about the 2 DN read noise (two exposures of one view differ by 2.8 DN RMS); bench/camera_render.py
    has the whole table."""
    mip = CameraRenderer(CameraModel(), grass, replace(CLEAN, anti_aliasing="mip"))
    supersampled = CameraRenderer(CameraModel(), grass, replace(CLEAN, anti_aliasing="supersample"))
    rng = np.random.default_rng(0)
    squares = []
    for k in range(3):
        R_WB, p_W = (
            R_WB_from(0.05 * np.sin(k), 0.04 * np.cos(k), 0.7 * k),
            np.array([0.3 * k, -0.2 * k, -height_m]),
        )
        difference = mip.render(R_WB, p_W, rng).astype(float) - supersampled.render(R_WB, p_W, rng)
        squares.append(np.mean(difference**2))
    assert np.sqrt(np.mean(squares)) < max_rms_dn


# --------------------------------------------------------------------------------------------------
# Noise


@pytest.mark.parametrize("sigma_dn", [2.0, 5.0])
def test_read_noise_on_uniform_ground_has_the_configured_sigma(sigma_dn: float) -> None:
    flat = GroundTexture(np.full((64, 64), 100, np.uint8), 0.05, np.zeros(2))
    renderer = CameraRenderer(CameraModel(), flat, RenderParams(noise_sigma_dn=sigma_dn))
    image = renderer.render(R_WB_from(0.02, 0.01, 0.5), np.array([0.3, 0.2, -1.5]), np.random.default_rng(5))
    assert abs(image.std() - sigma_dn) < 0.1 * sigma_dn
    assert abs(image.mean() - 100.0) < 0.1


def test_noise_is_drawn_from_the_given_generator() -> None:
    renderer = CameraRenderer(CameraModel(), checkerboard(0.05), RenderParams())
    pose = (R_WB_from(), np.array([0.0, 0.0, -1.5]))
    a = renderer.render(*pose, np.random.default_rng(3))
    b = renderer.render(*pose, np.random.default_rng(3))
    c = renderer.render(*pose, np.random.default_rng(4))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("anti_aliasing", ANTI_ALIASING)
def test_motion_blur_smears_along_the_motion(anti_aliasing: str) -> None:
    camera = CameraModel()
    params = RenderParams(noise_sigma_dn=0.0, blur_samples=8, exposure_s=0.008, anti_aliasing=anti_aliasing)
    renderer = CameraRenderer(camera, dot_ground(np.zeros(2)), params)
    rng = np.random.default_rng(0)
    p_W, v_W = np.array([0.0, 0.0, -HOVER_HEIGHT_M]), np.array([5.0, 0.0, 0.0])  # 5 m/s north
    still = renderer.render(R_WB_from(), p_W, rng)
    blurred = renderer.render_moving(R_WB_from(), p_W, v_W, np.zeros(3), rng)
    # 5 m/s for 8 ms at 1.5 m sweeps the dot 8 px down the image (forward), in 8 evenly spaced
    # steps: a row variance larger by L^2 (n^2 - 1) / (12 n^2), and none across.
    smear_px = 5.0 * 0.008 * camera.focal_px / HOVER_HEIGHT_M
    expected_px2 = smear_px**2 * (8**2 - 1) / (12 * 8**2)
    added = image_moments_px2(blurred) - image_moments_px2(still)
    assert abs(added[1] - expected_px2) < 0.15 * expected_px2
    assert abs(added[0]) < 0.1
    np.testing.assert_allclose(dot_centroid_px(blurred), camera.principal_point_px, atol=0.3)


# --------------------------------------------------------------------------------------------------
# Grounds


def gradient_magnitude(image: np.ndarray) -> np.ndarray:
    gy, gx = np.gradient(image.astype(float))
    return np.hypot(gx, gy)


def ground_points_ne(camera: CameraModel, R_WB: np.ndarray, p_W: np.ndarray) -> np.ndarray:
    """(240*320, 2) north, east [m] of the ground seen by every pixel, row by row."""
    u, v = np.meshgrid(np.arange(camera.width_px), np.arange(camera.height_px))
    rays_W = (
        R_WB @ camera.R_BC @ camera.ray_C(camera.xy_from_pixel(np.column_stack([u.ravel(), v.ravel()]))).T
    ).T
    c_W = p_W + R_WB @ camera.t_B_m
    t = -c_W[2] / rays_W[:, 2]
    return c_W[:2] + t[:, None] * rays_W[:, :2]


def test_indoor_floor_is_nearly_uniform_except_on_its_objects(indoor: GroundTexture) -> None:
    camera = CameraModel()
    renderer = CameraRenderer(camera, indoor, CLEAN)
    rng = np.random.default_rng(0)
    assert len(indoor.objects) >= 4
    for obj in indoor.objects:
        assert np.hypot(*obj.centre_ne_m) + obj.radius_m <= 3.0
        assert 0.3 - 1e-9 <= max(obj.length_m, obj.width_m) <= 0.8 + 1e-9
    assert np.hypot(*indoor.objects[0].centre_ne_m) < 0.3  # texture under the take-off point

    R_WB = R_WB_from(0.02, -0.03, 0.4)
    bare_p = np.array([5.0, -4.0, -HOVER_HEIGHT_M])
    seen = ground_points_ne(camera, R_WB, bare_p)
    assert not any(obj.contains(seen).any() for obj in indoor.objects)
    bare = renderer.render(R_WB, bare_p, rng)
    assert np.mean(gradient_magnitude(bare) < 2.0) > 0.8

    for obj in indoor.objects:
        p_W = np.array([*obj.centre_ne_m, -1.0])
        image = renderer.render(R_WB, p_W, rng)
        seen = ground_points_ne(camera, R_WB, p_W)
        on_object = obj.contains(seen).reshape(image.shape)
        on_any = np.any([other.contains(seen) for other in indoor.objects], axis=0).reshape(image.shape)
        near_any = cv2.dilate(on_any.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        assert on_object.mean() > 0.05
        assert image[on_object].std() > 10.0, obj.source
        assert np.mean(gradient_magnitude(image)[~near_any] < 2.0) > 0.95


def test_low_texture_field_has_a_fraction_of_the_grass_contrast(grass: GroundTexture) -> None:
    low = make_ground("outdoor_low_texture", np.random.default_rng(11))
    camera = CameraModel()
    pose = (R_WB_from(), np.array([0.5, 0.5, -HOVER_HEIGHT_M]))
    g = CameraRenderer(camera, grass, CLEAN).render(*pose, np.random.default_rng(0))
    lo = CameraRenderer(camera, low, CLEAN).render(*pose, np.random.default_rng(0))
    ratio = gradient_magnitude(lo).mean() / gradient_magnitude(g).mean()
    assert 0.05 < ratio < 0.3
    assert gradient_magnitude(lo).mean() > 0.5  # still some texture to measure flow on


def test_grounds_are_deterministic_per_seed_and_names_are_checked(indoor: GroundTexture) -> None:
    again = make_ground("indoor_floor", np.random.default_rng(12))
    other = make_ground("indoor_floor", np.random.default_rng(13))
    assert np.array_equal(again.image, indoor.image)
    assert not np.array_equal(other.image, indoor.image)
    with pytest.raises(ValueError, match="grass"):
        make_ground("moon", np.random.default_rng(0))
    assert set(GROUND_NAMES) == {"grass", "outdoor_low_texture", "indoor_floor"}


def test_texture_beyond_its_edge_is_mirrored(grass: GroundTexture) -> None:
    renderer = CameraRenderer(CameraModel(), grass, CLEAN)
    edge_n = grass.extent_ne_m[0][1]  # the northern edge
    R_WB = R_WB_from()
    inside = renderer.render(R_WB, np.array([edge_n - 0.6, 1.0, -HOVER_HEIGHT_M]), np.random.default_rng(0))
    mirrored = renderer.render(R_WB, np.array([edge_n + 0.6, 1.0, -HOVER_HEIGHT_M]), np.random.default_rng(0))
    # Mirroring about an east-west line flips the image top to bottom; allow the bilinear sampling's
    # one-texel difference at the mirror line.
    diff = np.abs(inside.astype(int) - mirrored[::-1].astype(int))
    assert np.mean(diff <= 1) > 0.95


# --------------------------------------------------------------------------------------------------
# Degenerate views


def test_horizon_and_sky_views_do_not_crash(grass: GroundTexture) -> None:
    renderer = CameraRenderer(CameraModel(), grass, CLEAN)
    rng = np.random.default_rng(0)
    p_W = np.array([0.0, 0.0, -HOVER_HEIGHT_M])
    nose_up = renderer.render(R_WB_from(pitch=np.radians(80)), p_W, rng)  # the top of the image looks up
    assert np.all(nose_up[0] == 200)
    assert np.mean(nose_up[-1] == 200) < 0.1
    for pitch in (np.pi / 2, np.radians(100)):
        image = renderer.render(R_WB_from(pitch=pitch), p_W, rng)
        assert image.shape == (240, 320)
    upside_down = renderer.render(R_WB_from(roll=np.pi), p_W, rng)
    assert np.all(upside_down == 200)


@pytest.mark.parametrize("down_m", [0.1, 0.0])
def test_camera_at_or_below_the_ground_raises(down_m: float) -> None:
    renderer = CameraRenderer(CameraModel(), checkerboard(0.05), CLEAN)
    with pytest.raises(ValueError, match="above the ground"):
        renderer.render(R_WB_from(), np.array([0.0, 0.0, down_m]), np.random.default_rng(0))
    mounted_low = CameraRenderer(CameraModel(t_B_m=np.array([0.0, 0.0, 0.05])), checkerboard(0.05), CLEAN)
    with pytest.raises(ValueError, match="above the ground"):
        mounted_low.render(R_WB_from(), np.array([0.0, 0.0, -0.02]), np.random.default_rng(0))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"supersample": 0},
        {"noise_sigma_dn": -1.0},
        {"blur_samples": 0},
        {"vignetting": 1.0},
        {"anti_aliasing": "trilinear"},
    ],
)
def test_bad_render_params_raise(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        RenderParams(**kwargs)


def test_vignetting_darkens_the_corners_by_the_configured_fraction() -> None:
    flat = GroundTexture(np.full((64, 64), 100, np.uint8), 0.05, np.zeros(2))
    renderer = CameraRenderer(CameraModel(), flat, RenderParams(noise_sigma_dn=0.0, vignetting=0.3))
    image = renderer.render(R_WB_from(), np.array([0.0, 0.0, -1.5]), np.random.default_rng(0)).astype(float)
    assert abs(image[119:121, 159:161].mean() - 100.0) <= 1.0
    assert abs(image[[0, 0, -1, -1], [0, -1, 0, -1]].mean() - 70.0) <= 1.0
