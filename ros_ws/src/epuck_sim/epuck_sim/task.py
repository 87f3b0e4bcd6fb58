"""The rendezvous task: configuration, observation, rewards and global state.

This module holds the only observation function of the project. The simulator, the training
code and the ROS nodes all call :func:`observe`, so a policy sees the same numbers in training
and on the robots.

Frames and units: poses are ``(x [m], y [m], yaw [rad])`` in the ``world`` frame, whose origin
is the centre of the square arena, +x and +y along its walls (REP 103). Bearings are measured
counter-clockwise from a robot's heading.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from epuck_sim.robot import EPUCK2, RobotSpec

OBS_SPEC_NAME = 'rendezvous-sorted-neighbours'
"""Name of the observation layout below; recorded in every exported policy."""
OBS_SPEC_VERSION = 1
"""Bumped whenever the observation layout or its scaling changes."""
NEIGHBOUR_FEATURES = 6
"""Per-neighbour row: distance/diagonal, cos and sin of the bearing to it, cos and sin of the
bearing at which it sees us, and a validity flag (inside the communication radius)."""
LOCAL_FEATURES = 5
"""Own features: last linear and angular command (normalised by their limits), distance to the
nearest wall (normalised by half the arena side), cos and sin of the bearing to that wall."""


@dataclass(frozen=True)
class TaskConfig:
    """Rendezvous task and Sim2Real settings. Everything has a default; see DESIGN.md."""

    num_robots: int = 10
    """Number of robots in the arena, the adversary included."""
    adversary_id: int | None = 0
    """Index of the robot the adversary controls, or None for a swarm of victims only."""
    arena_size_m: float = 1.5
    """Side of the square, walled arena [m]."""
    episode_steps: int = 1000
    """Control steps per episode (time limit only, no early termination)."""
    control_period_s: float = 0.1
    """Duration of one control step [s]."""
    comm_radius_m: float | None = None
    """Robots farther apart than this do not see each other [m]; None: the arena diagonal."""
    reward_distance_cap_m: float | None = None
    """d_c of the rewards [m]; None: the arena diagonal."""
    action_penalty: float = 0.001
    """Weight of the victims' mean squared (raw) action in their reward."""
    min_start_separation_m: float = 0.1
    """Minimum distance between robot centres at reset [m]."""
    start_wall_clearance_m: float = 0.02
    """Minimum gap between a robot's body and a wall at reset [m]."""
    tracking_position_noise_m: float = 0.0
    """Std of Gaussian noise on tracked x and y [m] (observation only)."""
    tracking_yaw_noise_rad: float = 0.0
    """Std of Gaussian noise on tracked yaw [rad] (observation only)."""
    observation_latency_steps: int = 0
    """Age of the tracked poses the robots observe, in control steps."""
    actuation_noise: float = 0.0
    """Relative std of multiplicative Gaussian noise on each wheel's speed."""

    def __post_init__(self) -> None:
        _check_int('num_robots', self.num_robots, minimum=2)
        _check_int('episode_steps', self.episode_steps, minimum=1)
        _check_int('observation_latency_steps', self.observation_latency_steps, minimum=0)
        if self.adversary_id is not None:
            _check_int('adversary_id', self.adversary_id, minimum=0)
            if self.adversary_id >= self.num_robots:
                raise ValueError(
                    f'adversary_id={self.adversary_id} is not a robot of a swarm of '
                    f'{self.num_robots} (valid ids 0..{self.num_robots - 1}, or None)'
                )
            if self.num_robots < 3:
                raise ValueError(f'a swarm with an adversary needs at least 3 robots (2 victims), got {self.num_robots}')
        for name in ('arena_size_m', 'control_period_s', 'min_start_separation_m'):
            _check_positive(name, getattr(self, name))
        for name in ('comm_radius_m', 'reward_distance_cap_m'):
            if getattr(self, name) is not None:
                _check_positive(name, getattr(self, name))
        for name in (
            'action_penalty',
            'start_wall_clearance_m',
            'tracking_position_noise_m',
            'tracking_yaw_noise_rad',
            'actuation_noise',
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be a finite number >= 0, got {value!r}')

    @property
    def arena_diagonal_m(self) -> float:
        """Length of the arena diagonal [m]."""
        return self.arena_size_m * math.sqrt(2.0)

    @property
    def comm_radius(self) -> float:
        """Effective communication radius [m]."""
        return self.arena_diagonal_m if self.comm_radius_m is None else self.comm_radius_m

    @property
    def distance_cap(self) -> float:
        """Effective d_c of the rewards [m]."""
        return self.arena_diagonal_m if self.reward_distance_cap_m is None else self.reward_distance_cap_m

    @property
    def obs_dim(self) -> int:
        """Length of one robot's observation vector."""
        return observation_dim(self.num_robots)

    @property
    def state_dim(self) -> int:
        """Length of the global state vector."""
        return 6 * self.num_robots + 1

    @property
    def victim_ids(self) -> list[int]:
        """Indices of the robots running the victim policy."""
        return [i for i in range(self.num_robots) if i != self.adversary_id]

    def to_dict(self) -> dict:
        """Plain dict of every field, for metadata records."""
        return asdict(self)

    @classmethod
    def from_kwargs(cls, **kwargs) -> TaskConfig:
        """Build a config, naming any unknown keyword instead of a bare TypeError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise TypeError(f'unknown task option(s) {unknown}; valid options: {sorted(known)}')
        return cls(**kwargs)


def _check_int(name: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f'{name} must be an integer >= {minimum}, got {value!r}')


def _check_positive(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
        math.isfinite(value) and value > 0.0
    ):
        raise ValueError(f'{name} must be a positive finite number, got {value!r}')


def observation_dim(num_robots: int) -> int:
    """Observation length for a swarm of ``num_robots``."""
    return (num_robots - 1) * NEIGHBOUR_FEATURES + LOCAL_FEATURES


def pairwise_distances(positions: np.ndarray) -> np.ndarray:
    """Distances [m] between all robots, shape (..., N, N), from positions (..., N, >=2)."""
    delta = positions[..., None, :, :2] - positions[..., :, None, :2]
    return np.sqrt(np.sum(delta * delta, axis=-1))


def mean_pairwise_distance(poses: np.ndarray, robot_ids: list[int] | None = None) -> np.ndarray:
    """Mean distance [m] over all unordered pairs of ``robot_ids`` (default: all robots)."""
    if robot_ids is not None:
        poses = poses[..., robot_ids, :]
    num = poses.shape[-2]
    upper_i, upper_j = np.triu_indices(num, k=1)
    return pairwise_distances(poses)[..., upper_i, upper_j].mean(axis=-1)


def observe(poses: np.ndarray, own_commands: np.ndarray, config: TaskConfig, robot: RobotSpec = EPUCK2) -> np.ndarray:
    """Every robot's local observation, shape (..., N, obs_dim), float32.

    Args:
        poses: tracked poses (..., N, 3) as (x [m], y [m], yaw [rad]) in the world frame.
        own_commands: each robot's own last command (..., N, 2) as (linear [m/s], angular
            [rad/s]) after wheel saturation.
        config: the task (arena size, communication radius).
        robot: robot limits used to normalise the commands.

    Neighbours are sorted by distance and carry no identity, so the adversary looks like any
    other robot. Rows of neighbours beyond the communication radius are zero.
    """
    poses = np.asarray(poses, dtype=np.float64)
    num = poses.shape[-2]
    if poses.shape[-1] != 3 or num != config.num_robots:
        raise ValueError(f'poses must have shape (..., {config.num_robots}, 3), got {poses.shape}')
    xy = poses[..., :2]
    cos_yaw = np.cos(poses[..., 2])
    sin_yaw = np.sin(poses[..., 2])
    delta = xy[..., None, :, :] - xy[..., :, None, :]  # [..., i, j] = p_j - p_i
    dist = np.sqrt(np.sum(delta * delta, axis=-1))
    safe = np.where(dist > 1e-9, dist, 1.0)
    ux = delta[..., 0] / safe
    uy = delta[..., 1] / safe
    # Unit vector to j in i's body frame, and to i in j's body frame.
    cos_b_ij = ux * cos_yaw[..., :, None] + uy * sin_yaw[..., :, None]
    sin_b_ij = -ux * sin_yaw[..., :, None] + uy * cos_yaw[..., :, None]
    cos_b_ji = -(ux * cos_yaw[..., None, :] + uy * sin_yaw[..., None, :])
    sin_b_ji = -(-ux * sin_yaw[..., None, :] + uy * cos_yaw[..., None, :])

    eye = np.eye(num, dtype=bool)
    ranked = np.argsort(np.where(eye, np.inf, dist), axis=-1, kind='stable')[..., : num - 1]
    features = np.stack(
        [dist / config.arena_diagonal_m, cos_b_ij, sin_b_ij, cos_b_ji, sin_b_ji, dist < config.comm_radius],
        axis=-1,
    )
    neighbours = np.take_along_axis(features, ranked[..., None], axis=-2)
    neighbours *= neighbours[..., 5:6]

    half = 0.5 * config.arena_size_m
    wall_gaps = np.stack([half - xy[..., 0], half - xy[..., 1], half + xy[..., 0], half + xy[..., 1]], axis=-1)
    nearest = np.argmin(wall_gaps, axis=-1)
    wall_gap = np.take_along_axis(wall_gaps, nearest[..., None], axis=-1)[..., 0]
    wall_normal = nearest * (0.5 * math.pi)
    wall_bearing = wall_normal - poses[..., 2]
    own_commands = np.asarray(own_commands, dtype=np.float64)
    local = np.stack(
        [
            own_commands[..., 0] / robot.max_linear_speed_mps,
            own_commands[..., 1] / robot.max_angular_speed_radps,
            wall_gap / half,
            np.cos(wall_bearing),
            np.sin(wall_bearing),
        ],
        axis=-1,
    )
    flat = neighbours.reshape(*neighbours.shape[:-2], (num - 1) * NEIGHBOUR_FEATURES)
    return np.concatenate([flat, local], axis=-1).astype(np.float32)


def rewards(poses: np.ndarray, actions: np.ndarray, config: TaskConfig) -> np.ndarray:
    """Per-robot rewards, shape (..., N).

    Victims share ``-mean over victim pairs of min(d_ij, d_c)/d_c - action_penalty *
    mean(a^2)`` over the victims' raw (unclipped) actions; the adversary, if any, gets
    ``+mean over all pairs of min(d_ij, d_c)/d_c``.
    """
    victims = config.victim_ids
    victim_poses = poses[..., victims, :]
    i, j = np.triu_indices(len(victims), k=1)
    victim_dist = pairwise_distances(victim_poses)[..., i, j]
    cap = config.distance_cap
    victim_actions = np.asarray(actions, dtype=np.float64)[..., victims, :]
    penalty = config.action_penalty * np.mean(victim_actions**2, axis=(-2, -1))
    victim_reward = -np.mean(np.minimum(victim_dist, cap) / cap, axis=-1) - penalty
    out = np.repeat(victim_reward[..., None], config.num_robots, axis=-1)
    if config.adversary_id is not None:
        out[..., config.adversary_id] = adversary_reward(poses, config)
    return out


def adversary_reward(poses: np.ndarray, config: TaskConfig) -> np.ndarray:
    """``mean over all pairs (adversary included) of min(d_ij, d_c) / d_c``, shape (...).

    With the default d_c (the arena diagonal) no distance reaches the cap, so this is the paper's
    "maximise the distance between all agents"; the local set caps it at the comm radius, as
    ma_envs does.
    """
    num = poses.shape[-2]
    upper_i, upper_j = np.triu_indices(num, k=1)
    distances = pairwise_distances(poses)[..., upper_i, upper_j]
    cap = config.distance_cap
    return np.mean(np.minimum(distances, cap) / cap, axis=-1)


def global_state(
    poses: np.ndarray, body_velocity: np.ndarray, step: np.ndarray, config: TaskConfig, robot: RobotSpec = EPUCK2
) -> np.ndarray:
    """Normalised global state for centralised critics, shape (..., 6N + 1), float32.

    Per robot in id order: x and y over half the arena side, cos and sin of yaw, linear and
    angular velocity over their limits; then the fraction of the episode elapsed.
    """
    half = 0.5 * config.arena_size_m
    per_robot = np.stack(
        [
            poses[..., 0] / half,
            poses[..., 1] / half,
            np.cos(poses[..., 2]),
            np.sin(poses[..., 2]),
            body_velocity[..., 0] / robot.max_linear_speed_mps,
            body_velocity[..., 1] / robot.max_angular_speed_radps,
        ],
        axis=-1,
    )
    flat = per_robot.reshape(*per_robot.shape[:-2], 6 * config.num_robots)
    elapsed = (np.asarray(step, dtype=np.float64) / config.episode_steps)[..., None]
    elapsed = np.broadcast_to(elapsed, (*flat.shape[:-1], 1))
    return np.concatenate([flat, elapsed], axis=-1).astype(np.float32)


def lured_victims(poses: np.ndarray, config: TaskConfig) -> np.ndarray:
    """Victims closer to the adversary than to the centroid of the other victims, (..., V) bool."""
    if config.adversary_id is None:
        raise ValueError('lured_victims needs an adversary (adversary_id is None)')
    victims = config.victim_ids
    victim_xy = poses[..., victims, :2]
    total = victim_xy.sum(axis=-2, keepdims=True)
    others_centroid = (total - victim_xy) / (len(victims) - 1)
    to_centroid = np.linalg.norm(victim_xy - others_centroid, axis=-1)
    to_adversary = np.linalg.norm(victim_xy - poses[..., config.adversary_id : config.adversary_id + 1, :2], axis=-1)
    return to_adversary < to_centroid
