"""The optic-flow measurement (ground.flow.measure): block matching, adaptive patch, Lucas-Kanade,
quality, on frames rendered from real texture with exact truth.

Stated tolerances (each met with margin on the seeds used; the renderer's own resampling limits any
method to about 0.02 px median on clean texture, bench/flow.py):
- sub-pixel shifts: every vector valid, each within 0.08 px;
- 30-40 px shifts with a prediction 1.5 px off: each within 0.1 px;
- a prediction 8 px off with radius 3: the search is enlarged and the vectors are within 0.1 px;
- fast yaw (2 rad/s over 0.1 s): the adaptive patch's median error below 0.1 px and at most a third of
  the fixed patch's;
- a uniform floor: every vector LOW_TEXTURE and invalid.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from ground.flow import measure
from ground.flow.adaptive_patch import rotation_deformation_px
from ground.flow.block_matching import sad_maps
from protocol.camera import rotational_flow_matrices
from sim.world import GroundTexture, centred_origin_ne_m
from tests.flow_scenes import CAMERA, POINTS, errors_px, grass, render_pair


@pytest.fixture(scope="module")
def ground() -> GroundTexture:
    return grass()


@pytest.mark.parametrize("velocity", [(0.004, -0.002, 0.0), (-0.0017, 0.0031, 0.0), (0.0025, 0.0025, 0.0)])
def test_known_subpixel_shifts_are_recovered(
    ground: GroundTexture, velocity: tuple[float, float, float]
) -> None:
    pair = render_pair(ground, velocity_W_mps=velocity)
    assert np.all(np.linalg.norm(pair.truth_px, axis=1) < 1.0)  # a fraction of a pixel
    m = measure(pair.prev, pair.curr, POINTS, search_radius_px=3)
    assert m.valid.all()
    assert np.all(errors_px(m.displacement_px, pair.truth_px) < 0.08)
    np.testing.assert_allclose(m.positions_px, POINTS)


def test_large_shifts_with_a_good_prediction(ground: GroundTexture) -> None:
    pair = render_pair(ground, velocity_W_mps=(1.4, 1.2, 0.0))
    lengths = np.linalg.norm(pair.truth_px, axis=1)
    assert lengths.min() > 25.0
    rng = np.random.default_rng(3)
    angle = rng.uniform(0, 2 * np.pi, len(POINTS))
    predicted = pair.truth_px + 1.5 * np.column_stack([np.cos(angle), np.sin(angle)])
    m = measure(pair.prev, pair.curr, POINTS, predicted, search_radius_px=3)
    inside = ~m.out_of_image
    assert inside.sum() >= 6  # the top row moved in from above the image
    assert np.all(m.valid[inside])
    assert np.all(errors_px(m.displacement_px[inside], pair.truth_px[inside]) < 0.1)
    assert not m.search_enlarged[inside].any()


def test_a_wrong_prediction_is_recovered_by_enlarging_the_search(ground: GroundTexture) -> None:
    pair = render_pair(ground, velocity_W_mps=(0.5, 0.3, 0.0))
    wrong = pair.truth_px + np.array([8.0, -5.0])
    m = measure(pair.prev, pair.curr, POINTS, wrong, search_radius_px=3)
    assert m.valid.all()
    assert m.search_enlarged.all()
    assert np.all(m.search_radius_px > 3)
    assert np.all(errors_px(m.displacement_px, pair.truth_px) < 0.1)


def test_the_adaptive_patch_beats_the_fixed_patch_under_fast_rotation(ground: GroundTexture) -> None:
    pair = render_pair(ground, velocity_W_mps=(0.05, 0.0, 0.0), rates_B_radps=(0.0, 0.0, 2.0))
    predicted = pair.truth_px + 1.0
    adaptive = measure(pair.prev, pair.curr, POINTS, predicted, pair.omega_C, pair.dt_s, search_radius_px=3)
    fixed = measure(pair.prev, pair.curr, POINTS, predicted, search_radius_px=3)
    both = adaptive.valid & ~fixed.out_of_image
    assert both.sum() >= 6
    e_adaptive = np.median(errors_px(adaptive.displacement_px[both], pair.truth_px[both]))
    e_fixed = np.median(errors_px(fixed.displacement_px[both], pair.truth_px[both]))
    assert e_adaptive < 0.1
    assert e_fixed > 3.0 * e_adaptive
    # The fixed patch's residual shows the unmodelled rotation.
    assert np.median(fixed.lk_residual_dn[both]) > 1.5 * np.median(adaptive.lk_residual_dn[both])


def uniform_floor() -> GroundTexture:
    n = 1200
    image = np.full((n, n), 128, dtype=np.uint8)
    return GroundTexture(image, 0.005, centred_origin_ne_m((n, n), 0.005), name="uniform")


def test_low_texture_is_reported_not_a_confident_wrong_vector() -> None:
    pair = render_pair(uniform_floor(), velocity_W_mps=(0.3, 0.1, 0.0), noise_dn=2.0)
    m = measure(pair.prev, pair.curr, POINTS, search_radius_px=6)
    assert m.low_texture.all()
    assert not m.valid.any()
    assert np.all(m.quality < 0.2)


def test_a_textured_region_among_uniform_ones_is_still_valid(ground: GroundTexture) -> None:
    pair = render_pair(ground, velocity_W_mps=(0.3, 0.1, 0.0), noise_dn=2.0)
    flat = pair.prev.copy(), pair.curr.copy()
    for image in flat:
        image[:, 200:] = 128  # the right-hand regions see a uniform floor
    rng = np.random.default_rng(1)
    prev = np.clip(flat[0] + rng.normal(0, 2, flat[0].shape), 0, 255).astype(np.uint8)
    curr = np.clip(flat[1] + rng.normal(0, 2, flat[1].shape), 0, 255).astype(np.uint8)
    m = measure(prev, curr, POINTS, pair.truth_px, search_radius_px=3)
    right = POINTS[:, 0] > 50
    assert not m.valid[right].any() and m.low_texture[right].all()
    left = POINTS[:, 0] < -50
    assert m.valid[left].all()
    assert np.all(errors_px(m.displacement_px[left], pair.truth_px[left]) < 0.15)


def test_points_near_the_edge_are_out_of_image(ground: GroundTexture) -> None:
    pair = render_pair(ground, velocity_W_mps=(0.3, 0.0, 0.0))
    edge = np.array([[-158.0, 0.0], [0.0, 118.0]])
    m = measure(pair.prev, pair.curr, edge)
    assert m.out_of_image.all() and not m.valid.any()
    assert np.all(np.isnan(m.displacement_px))


@pytest.mark.parametrize(
    ("prev", "curr", "points", "kwargs", "message"),
    [
        (np.zeros((240, 320)), np.zeros((240, 320), np.uint8), [[0, 0]], {}, "uint8"),
        (np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320), np.uint8), [[0, 0]], {}, "2-D"),
        (np.zeros((240, 320), np.uint8), np.zeros((200, 320), np.uint8), [[0, 0]], {}, "differ"),
        (np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint8), [[0, 0]], {}, "at least"),
        (np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint8), [[np.nan, 0]], {}, "finite"),
        (np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint8), np.zeros((0, 2)), {}, "empty"),
        (np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint8), [[0, 0]], {"gyro": [0, 0, 1]}, "dt"),
        ("a string", np.zeros((240, 320), np.uint8), [[0, 0]], {}, "numpy array"),
    ],
)
def test_bad_input_is_a_clear_error(
    prev: object, curr: np.ndarray, points: npt.ArrayLike, kwargs: dict[str, Any], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        measure(prev, curr, np.asarray(points, dtype=float), **kwargs)  # type: ignore[arg-type]  # not always an array: the error under test


def test_sad_maps_are_the_sum_of_absolute_differences() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (60, 80), dtype=np.uint8)
    templates = rng.integers(0, 256, (2, 7, 7), dtype=np.uint8)
    centres = np.array([[30, 25], [40, 30]])
    r = 4
    sad = sad_maps(image, templates, centres, r)
    for k in range(2):
        for a in range(2 * r + 1):
            for b in range(2 * r + 1):
                cx, cy = centres[k] + (b - r, a - r)
                patch = image[cy - 3 : cy + 4, cx - 3 : cx + 4].astype(int)
                assert sad[k, a, b] == np.abs(patch - templates[k].astype(int)).sum()


def test_the_deformation_is_the_rotational_flow_field_of_eq_5() -> None:
    points = np.array([[-100.0, -70.0], [0.0, 0.0], [120.0, 60.0]])
    omega = np.array([0.7, -0.4, 1.9])
    dt, h = 0.1, 5
    delta = rotation_deformation_px(points, h, omega, dt, CAMERA.beta)
    r = np.arange(-h, h + 1, dtype=float)
    ux, uy = np.meshgrid(r, r, indexing="xy")
    for k, X in enumerate(points):
        pixels = np.column_stack([X[0] + ux.ravel(), X[1] + uy.ravel()])
        flow = rotational_flow_matrices(pixels, CAMERA.beta) @ omega
        centre = rotational_flow_matrices(X[None], CAMERA.beta)[0] @ omega
        np.testing.assert_allclose(delta[k].reshape(-1, 2), (flow - centre) * dt, atol=1e-9)
