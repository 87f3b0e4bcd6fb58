"""Pose geometry shared by the simulator, the ROS nodes and the replay (numpy only, no PyBullet, no ROS)."""

from __future__ import annotations

import math

import numpy as np

WALL_THICKNESS_M = 0.05
"""Thickness of the arena walls [m], outside the arena square."""
WALL_HEIGHT_M = 0.2
"""Height of the arena walls [m]."""


def yaw_from_quaternions(quaternions: np.ndarray) -> np.ndarray:
    """Yaw [rad] of (x, y, z, w) quaternions, shape (..., 4) -> (...)."""
    x, y, z, w = np.moveaxis(quaternions, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def planar_poses(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position + quaternion rows (..., 7) as (x, y, z, qx, qy, qz, qw) -> (poses (..., 3) x [m], y [m],
    yaw [rad]; quaternion norms (...); heights z [m] (...)). The norms and heights let a pose guard
    reject what is not a robot on the floor. Non-finite or huge values give non-finite results, not warnings."""
    rows = np.asarray(rows, dtype=np.float64)
    with np.errstate(over='ignore', invalid='ignore'):
        yaw = yaw_from_quaternions(rows[..., 3:7])
        norms = np.linalg.norm(rows[..., 3:7], axis=-1)
    return np.concatenate([rows[..., :2], yaw[..., None]], axis=-1), norms, rows[..., 2].copy()


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
