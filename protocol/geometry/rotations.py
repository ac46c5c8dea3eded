"""Small rotation helpers for the 50-500 Hz loops, on 3x3 matrices and 3-vectors.

scipy's ``Rotation`` is the tool for conversions anywhere else; in the loops that run every step of
a lockstep flight its per-call cost (10-40 us for ``from_rotvec``, ``from_matrix``, composition, and
16 us for ``numpy.cross`` on two 3-vectors, numpy 2.x) would be most of the simulation time, so these
few operations are written out on floats. ``tests/test_rotations.py`` checks each against scipy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for two 3-vectors, (3,)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def exp_so3(rotvec: np.ndarray) -> np.ndarray:
    """The rotation matrix (3, 3) of a rotation vector [rad] (Rodrigues' formula, series near zero)."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    angle_sq = x * x + y * y + z * z
    if angle_sq > 1e-8:
        angle = math.sqrt(angle_sq)
        a = math.sin(angle) / angle
        b = (1.0 - math.cos(angle)) / angle_sq
    else:
        a = 1.0 - angle_sq / 6.0
        b = 0.5 - angle_sq / 24.0
    # exp([phi]x) = I + a [phi]x + b [phi]x^2, with [phi]x^2 = phi phi^T - |phi|^2 I.
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array(
        (
            (1.0 + b * (x * x - angle_sq), bxy - a * z, bxz + a * y),
            (bxy + a * z, 1.0 + b * (y * y - angle_sq), byz - a * x),
            (bxz - a * y, byz + a * x, 1.0 + b * (z * z - angle_sq)),
        )
    )


def euler_321_from_matrix(R_WB: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad], aerospace 3-2-1 convention, of a body-to-world rotation matrix."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R_WB[2, 0]))))
    roll = math.atan2(float(R_WB[2, 1]), float(R_WB[2, 2]))
    yaw = math.atan2(float(R_WB[1, 0]), float(R_WB[0, 0]))
    return roll, pitch, yaw


def matrix_from_euler_321(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body-to-world rotation matrix (3, 3) of aerospace 3-2-1 Euler angles [rad]:
    Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        (
            (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr),
        )
    )


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    return np.array(quat_wxyz_from_rows(np.asarray(R, dtype=float).ravel().tolist()))


def quat_wxyz_from_rows(R_rows: Sequence[float]) -> tuple[float, float, float, float]:
    """:func:`quat_wxyz_from_matrix` of a rotation matrix given as its 9 floats, row after row."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R_rows
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def orthonormalised(R: np.ndarray) -> np.ndarray:
    """The rotation matrix (3, 3) nearest to ``R`` in the Frobenius norm (the polar decomposition,
    through the SVD): removes the drift that rounding adds to a matrix integrated step by step."""
    u, _, vt = np.linalg.svd(R)
    nearest: np.ndarray = u @ vt  # numpy's stubs leave a matrix product of svd's factors untyped (Any)
    return nearest


def wrap_pi(angle_rad: float) -> float:
    """An angle wrapped to [-pi, pi) [rad]."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
