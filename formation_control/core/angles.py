"""Angle and array helpers shared by the laws and the message conversions."""

from __future__ import annotations

import numpy as np


def wrap(angle: np.ndarray | float) -> np.ndarray:
    """Wrap an angle to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def yaw_to_quaternion(theta: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Planar yaw to the (z, w) components of a unit quaternion (x = y = 0)."""
    half = 0.5 * np.asarray(theta, dtype=float)
    return np.sin(half), np.cos(half)


def quaternion_to_yaw(z: np.ndarray | float, w: np.ndarray | float,
                      x: np.ndarray | float = 0.0, y: np.ndarray | float = 0.0) -> np.ndarray:
    """Yaw of a quaternion (the rotation about z), exact inverse of ``yaw_to_quaternion``."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def roundtrip_yaw(theta: np.ndarray | float) -> np.ndarray:
    """Yaw as it comes back from a message: through the quaternion and back.

    The in-process engine passes every communicated heading through this, so that it
    sees bit for bit what a node decodes from a nav_msgs/Odometry.
    """
    z, w = yaw_to_quaternion(theta)
    return quaternion_to_yaw(z, w)


def stack_last(*columns: np.ndarray | float) -> np.ndarray:
    """Stack same-shaped arrays along a new last axis, as ``np.stack(..., axis=-1)``.

    np.stack's generality costs microseconds per call, which adds up to a good part of a
    control step at small N; this returns a transposed view of one new array instead.
    """
    arr = np.array(columns, dtype=float)
    return arr.transpose(*range(1, arr.ndim), 0)
