"""Rotation conversions, on :class:`scipy.spatial.transform.Rotation`.

One place for the conversions the odometry and its service use. Quaternions
are (x, y, z, w), scalar last (scipy's default order and ROS's), Hamilton's
convention, and are given with ``w >= 0``; matrices are 3x3 rotation matrices
(orthonormal, determinant +1).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return -q if q[3] < 0 else q


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of a quaternion (x, y, z, w); scipy normalises it,
    so only its direction counts (checking that it is a unit quaternion is the
    caller's part)."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_matrix()


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees (0..180)."""
    return float(np.degrees(Rotation.from_matrix(np.asarray(R, dtype=np.float64)).magnitude()))
