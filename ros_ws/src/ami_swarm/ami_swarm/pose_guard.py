"""Which tracked poses a robot may act on: the bad-input rules of DESIGN.md "Safety" (no ROS).

A robot keeps, for every robot of the swarm, the last finite pose it was told and that pose's
capture stamp. A message is rejected as a whole when it has the wrong number of poses or its
stamp goes backwards. A non-finite row (a tracking dropout) keeps that robot's previous pose.
The swarm's poses are usable only while every robot has a pose no older than ``timeout_s``.
"""

from __future__ import annotations

import numpy as np


class PoseGuard:
    """Last valid pose per robot, with the rules above. Times are seconds on the node's clock."""

    def __init__(self, num_robots: int, timeout_s: float) -> None:
        self.num_robots = num_robots
        self.timeout_s = timeout_s
        self.poses = np.full((num_robots, 3), np.nan)
        """Last finite (x [m], y [m], yaw [rad]) per robot, world frame; NaN until seen."""
        self.seen_at = np.full(num_robots, -np.inf)
        """Capture stamp [s] of each robot's last finite pose."""
        self.last_stamp = -np.inf

    def update(self, poses: np.ndarray, stamp_s: float) -> str | None:
        """Take a tracking message; returns why it was rejected, or None when it was used."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.shape != (self.num_robots, 3):
            return f'pose array has {len(poses)} poses, the swarm has {self.num_robots} robots; message ignored'
        if not np.isfinite(stamp_s):
            return 'pose array stamp is not finite; message ignored'
        if stamp_s < self.last_stamp:
            return f'pose stamp went backwards by {self.last_stamp - stamp_s:.3f} s; message ignored'
        self.last_stamp = stamp_s
        valid = np.all(np.isfinite(poses), axis=1)
        self.poses[valid] = poses[valid]
        self.seen_at[valid] = stamp_s
        return None

    def current(self, now_s: float) -> tuple[np.ndarray | None, str | None]:
        """The swarm's poses (N, 3) if all are fresh, else (None, reason)."""
        never = np.flatnonzero(~np.isfinite(self.seen_at))
        if never.size:
            return None, f'no valid pose yet for robots {never.tolist()}'
        age = now_s - self.seen_at
        stale = np.flatnonzero(age > self.timeout_s)
        if stale.size:
            return None, (f'poses of robots {stale.tolist()} are stale (oldest {age.max():.2f} s > '
                          f'{self.timeout_s} s: missing, non-finite or dropped)')
        return self.poses.copy(), None
