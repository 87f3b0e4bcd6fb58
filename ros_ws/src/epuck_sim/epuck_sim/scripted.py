"""A scripted reference controller: drive toward the centroid of the neighbours one sees.

It reads only the robot's own observation (the layout of :mod:`epuck_sim.task`), so it runs
wherever a policy runs, the ROS nodes included. It shows the task is solvable and serves as
the reference in evaluations.
"""

from __future__ import annotations

import numpy as np

from epuck_sim.task import NEIGHBOUR_FEATURES, TaskConfig


def centroid_actions(
    obs: np.ndarray, config: TaskConfig, heading_gain: float = 1.5, speed_gain: float = 6.0, stop_radius_m: float = 0.06
) -> np.ndarray:
    """Actions (..., 2) in [-1, 1] that turn toward and approach the visible neighbours' centroid.

    The robot turns in proportion to the bearing of the centroid, drives forward in
    proportion to its distance (only while roughly facing it) and stops within
    ``stop_radius_m`` of it.
    """
    num_neighbours = config.num_robots - 1
    rows = obs[..., : num_neighbours * NEIGHBOUR_FEATURES].reshape(*obs.shape[:-1], num_neighbours, NEIGHBOUR_FEATURES)
    distance = rows[..., 0] * config.arena_diagonal_m
    valid = rows[..., 5]
    count = np.maximum(valid.sum(axis=-1), 1.0)
    cx = (distance * rows[..., 1] * valid).sum(axis=-1) / count  # centroid in the body frame [m]
    cy = (distance * rows[..., 2] * valid).sum(axis=-1) / count
    range_m = np.hypot(cx, cy)
    bearing = np.arctan2(cy, cx)
    far = (range_m > stop_radius_m) & (valid.sum(axis=-1) > 0)
    linear = np.clip(speed_gain * range_m, 0.0, 1.0) * np.clip(np.cos(bearing), 0.0, 1.0) * far
    angular = np.clip(heading_gain * bearing, -1.0, 1.0) * far
    return np.stack([linear, angular], axis=-1)
