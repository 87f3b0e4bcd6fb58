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


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
