"""The conventions every ofnav process shares: units, time, frames.

Units
    SI everywhere (m, m/s, m/s^2, rad, rad/s, N, N m, Pa, s), except where a name says otherwise:
    optic flow is in px/s, image coordinates in px, magnetic field in gauss (as MAVLink's
    HIGHRES_IMU), pressure on the wire in hPa (as SCALED_PRESSURE). A quantity's unit is in its name
    (``height_m``, ``flow_x_pxps``, ``dt_us``).

Time
    Integer microseconds (``time_us``) since the start of the run (simulator) or of the process
    (real hardware). Every message carries its sender's time; a node never mixes a message's time
    with its own wall clock.

Frames (names carry them: ``R_WB`` turns body vectors into world vectors, ``p_W`` is a world vector)
    W  world: North-East-Down, origin on the ground below the take-off point, so the flat ground is
       the plane z = 0 and height above ground is -z.
    B  body: Forward-Right-Down, origin at the centre of mass.
    C  camera: X to the right of the image, Y down the image, Z along the optical axis; origin at
       the centre of projection. See :mod:`protocol.camera` for the mounting and the image model.

Rotations are :class:`scipy.spatial.transform.Rotation` objects or 3x3 matrices in the code. On the
wire a quaternion is (w, x, y, z), as in MAVLink's ATTITUDE_QUATERNION, turning body vectors into
world vectors.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

#: Standard gravity [m/s^2].
GRAVITY_MPS2 = 9.80665
#: Gravity as a world (NED) vector [m/s^2].
GRAVITY_W = np.array([0.0, 0.0, GRAVITY_MPS2])

US_PER_S = 1_000_000


def seconds_to_us(t_s: float) -> int:
    """Seconds (float) to integer microseconds, rounded to the nearest microsecond."""
    return round(t_s * US_PER_S)


def us_to_seconds(t_us: int) -> float:
    """Integer microseconds to seconds."""
    return t_us / US_PER_S


def period_us(rate_hz: float) -> int:
    """The period of a task running at ``rate_hz``, in whole microseconds."""
    if rate_hz <= 0:
        raise ValueError(f"rate must be positive, got {rate_hz} Hz")
    return seconds_to_us(1.0 / rate_hz)


def quat_wxyz_from_rotation(rotation: Rotation) -> np.ndarray:
    """(w, x, y, z) quaternion, shape (4,), of ``rotation``, with w >= 0."""
    x, y, z, w = rotation.as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def rotation_from_quat_wxyz(q_wxyz: Sequence[float] | np.ndarray) -> Rotation:
    """Rotation from a (w, x, y, z) quaternion (any non-zero norm)."""
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w])


def euler_321_from_rotation(rotation: Rotation) -> np.ndarray:
    """Aerospace (yaw-pitch-roll, 3-2-1) Euler angles of R_WB as (roll, pitch, yaw) [rad]."""
    yaw, pitch, roll = rotation.as_euler("ZYX")
    return np.array([roll, pitch, yaw])


def rotation_from_euler_321(roll: float, pitch: float, yaw: float) -> Rotation:
    """R_WB from aerospace (3-2-1) Euler angles [rad]."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll])
