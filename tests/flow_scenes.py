"""Rendered frame pairs with exact true flow, shared by the optic-flow tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.camera import CameraModel
from protocol.conventions import rotation_from_euler_321
from protocol.geometry.rotations import exp_so3
from sim.camera import CameraRenderer, RenderParams
from sim.truth_flow import true_displacement_px
from sim.world import GroundTexture, make_ground

CAMERA = CameraModel()
PRINCIPAL = np.array(CAMERA.principal_point_px)
#: The 9 region centres snapped to pixel centres (where the flow reports them).
POINTS = np.rint(CAMERA.region_centres_xy() + PRINCIPAL) - PRINCIPAL


@dataclass
class Pair:
    prev: np.ndarray
    curr: np.ndarray
    dt_s: float
    truth_px: np.ndarray  # (9, 2) true displacement at POINTS
    omega_C: np.ndarray  # (3,) mean camera rate over the pair [rad/s]


def grass(seed: int = 5) -> GroundTexture:
    return make_ground("grass", np.random.default_rng(seed))


def render_pair(
    ground: GroundTexture,
    velocity_W_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rates_B_radps: tuple[float, float, float] = (0.0, 0.0, 0.0),
    dt_s: float = 0.1,
    height_m: float = 1.5,
    noise_dn: float = 0.0,
    seed: int = 0,
    attitude: tuple[float, float, float] = (0.03, -0.02, 0.4),
) -> Pair:
    """Two frames ``dt_s`` apart along a constant velocity and body rate."""
    rng = np.random.default_rng(seed)
    renderer = CameraRenderer(CAMERA, ground, RenderParams(noise_sigma_dn=noise_dn))
    R0 = rotation_from_euler_321(*attitude).as_matrix()
    p0 = np.array([0.2, -0.1, -height_m])
    omega = np.asarray(rates_B_radps, dtype=float)
    R1 = R0 @ exp_so3(omega * dt_s)
    p1 = p0 + np.asarray(velocity_W_mps, dtype=float) * dt_s
    prev = renderer.render(R0, p0, rng)
    curr = renderer.render(R1, p1, rng)
    truth = true_displacement_px(CAMERA, R0, p0, R1, p1, POINTS)
    return Pair(prev, curr, dt_s, truth, CAMERA.R_BC.T @ omega)


def errors_px(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(estimate) - truth, axis=1)
