"""PyBullet worlds: one walled arena with N e-puck2 robots per physics client.

Two backends share one interface (:class:`ArenaWorlds`): ``kinematic`` drives each body's base
velocity every physics step and lets PyBullet resolve robot-robot and robot-wall contacts (the
training default); ``dynamic`` drives the wheel joints with velocity motors on a floor with
friction. Every PyBullet call passes ``physicsClientId``; clients are headless (DIRECT).

Poses are (x [m], y [m], yaw [rad]) in the world frame (origin at the arena centre).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pybullet

from epuck_sim.geometry import WALL_HEIGHT_M, WALL_THICKNESS_M, yaw_from_quaternions
from epuck_sim.robot import EPUCK2, RobotSpec, motor_lag, wheel_to_body_velocity
from epuck_sim.urdf import LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT, epuck2_urdf

BACKENDS = ('kinematic', 'dynamic')


class ArenaWorlds:
    """``num_worlds`` square arenas, each with walls and ``num_robots`` robots in its own client.

    The robot arithmetic is vectorised over every world and robot; only the PyBullet calls loop.
    """

    backend = ''

    def __init__(
        self, num_worlds: int, num_robots: int, arena_size_m: float, control_period_s: float,
        robot: RobotSpec = EPUCK2,
    ) -> None:
        self.num_worlds = num_worlds
        self.num_robots = num_robots
        self.arena_size_m = arena_size_m
        self.control_period_s = control_period_s
        self.robot = robot
        self.clients = [pybullet.connect(pybullet.DIRECT) for _ in range(num_worlds)]
        self.bodies: list[list[int]] = []
        self.wheel_speeds = np.zeros((num_worlds, num_robots, 2))
        """Actual left and right rim speeds [m/s] after the motor lag."""
        for client in self.clients:
            self._build_walls(client)

    def _build_walls(self, client: int) -> None:
        half = 0.5 * self.arena_size_m
        offset = half + 0.5 * WALL_THICKNESS_M
        length = self.arena_size_m + 2.0 * WALL_THICKNESS_M
        for axis in (0, 1):
            extents = [0.5 * length, 0.5 * length, 0.5 * WALL_HEIGHT_M]
            extents[axis] = 0.5 * WALL_THICKNESS_M
            shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=extents, physicsClientId=client)
            for sign in (-1.0, 1.0):
                position = [0.0, 0.0, 0.5 * WALL_HEIGHT_M]
                position[axis] = sign * offset
                pybullet.createMultiBody(0.0, shape, -1, position, physicsClientId=client)

    def reset(self, poses: np.ndarray) -> np.ndarray:
        """Place the robots at ``poses`` (W, N, 3), at rest. Returns the poses read back."""
        raise NotImplementedError

    def step(self, wheel_commands: np.ndarray) -> np.ndarray:
        """Run one control period with commanded rim speeds (W, N, 2) [m/s]; return poses (W, N, 3)."""
        raise NotImplementedError

    def _read_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Base positions (W, N, 3) [m] and quaternions (W, N, 4) of every robot."""
        get = pybullet.getBasePositionAndOrientation
        states = [get(body, physicsClientId=client) for client, bodies in zip(self.clients, self.bodies) for body in bodies]
        positions = np.array([s[0] for s in states]).reshape(self.num_worlds, self.num_robots, 3)
        quaternions = np.array([s[1] for s in states]).reshape(self.num_worlds, self.num_robots, 4)
        return positions, quaternions

    def read_poses(self) -> np.ndarray:
        """Current poses (W, N, 3) of every robot."""
        positions, quaternions = self._read_states()
        return np.concatenate([positions[..., :2], yaw_from_quaternions(quaternions)[..., None]], axis=-1)

    def _place(self, poses: np.ndarray, height: float) -> None:
        for client, bodies, world_poses in zip(self.clients, self.bodies, np.asarray(poses, dtype=float).tolist()):
            for body, (x, y, yaw) in zip(bodies, world_poses):
                pybullet.resetBasePositionAndOrientation(
                    body, (x, y, height), (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)), physicsClientId=client
                )
                pybullet.resetBaseVelocity(body, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), physicsClientId=client)
        self.wheel_speeds[:] = 0.0

    def close(self) -> None:
        """Disconnect every physics client (idempotent)."""
        for client in self.clients:
            pybullet.disconnect(physicsClientId=client)
        self.clients = []

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown may have torn pybullet down
            pass


class KinematicWorlds(ArenaWorlds):
    """Base-velocity drive: no floor, no gravity, contacts resolved by PyBullet.

    Each physics step sets every body's velocity to the chord of the unicycle arc that the
    lagged wheel speeds drive over that step, so free motion is exact for any number of
    substeps. Two substeps per 0.1 s control period (the default) keep robot-robot overlaps
    under about 7 mm in pile-ups at full speed (one substep: about 24 mm); the contact ERP is
    raised so a robot pushed into a wall is pushed back out within a step. Bodies are kept
    planar (z, roll and pitch are reset whenever contacts disturb them).

    PyBullet's velocity-level solver leaves robots that keep pushing into a pile (the victims'
    final cluster) about 3 mm inside each other, as no real e-puck can be. So after the physics of
    each control period the overlaps that remain are projected out (:func:`separate_discs`) and
    only the bodies that moved are written back; free motion is untouched. ``separate=False``
    gives the solver's result alone (the physics before 2026-12-16).
    """

    backend = 'kinematic'
    PLANAR_TOLERANCE = 1e-4
    CONTACT_ERP = 0.8
    SOLVER_ITERATIONS = 10

    def __init__(
        self, num_worlds, num_robots, arena_size_m, control_period_s, robot=EPUCK2, substeps: int = 2,
        separate: bool = True,
    ):
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f'kinematic substeps must be an integer >= 1, got {substeps!r}')
        if not isinstance(separate, bool):
            raise ValueError(f'kinematic separate must be true or false, got {separate!r}')
        super().__init__(num_worlds, num_robots, arena_size_m, control_period_s, robot)
        self.substeps = substeps
        self.separate = separate
        self.dt = control_period_s / substeps
        self.height = robot.ground_clearance_m + 0.5 * robot.body_height_m
        mass = robot.body_mass_kg + 2.0 * robot.wheel_mass_kg
        for client in self.clients:
            pybullet.setGravity(0.0, 0.0, 0.0, physicsClientId=client)
            pybullet.setPhysicsEngineParameter(
                fixedTimeStep=self.dt, numSolverIterations=self.SOLVER_ITERATIONS, contactERP=self.CONTACT_ERP,
                deterministicOverlappingPairs=1, physicsClientId=client,
            )
            shape = pybullet.createCollisionShape(
                pybullet.GEOM_CYLINDER, radius=robot.body_radius_m, height=robot.body_height_m, physicsClientId=client
            )
            bodies = []
            for index in range(num_robots):
                body = pybullet.createMultiBody(mass, shape, -1, [3.0 * index, 10.0, self.height], physicsClientId=client)
                pybullet.changeDynamics(
                    body, -1, linearDamping=0.0, angularDamping=0.0, lateralFriction=0.3, physicsClientId=client
                )
                bodies.append(body)
            self.bodies.append(bodies)
        self._yaw = np.zeros((num_worlds, num_robots))

    def reset(self, poses: np.ndarray) -> np.ndarray:
        self._place(poses, self.height)
        poses = self.read_poses()
        self._yaw = poses[..., 2]
        return poses

    def step(self, wheel_commands: np.ndarray) -> np.ndarray:
        reset_velocity = pybullet.resetBaseVelocity
        step_simulation = pybullet.stepSimulation
        yaw = self._yaw
        for _ in range(self.substeps):
            self.wheel_speeds, mean_wheels = motor_lag(self.wheel_speeds, wheel_commands, self.dt, self.robot)
            linear, angular = wheel_to_body_velocity(mean_wheels[..., 0], mean_wheels[..., 1], self.robot)
            half_turn = 0.5 * angular * self.dt
            chord = linear * np.sinc(half_turn / math.pi)  # 2 v sin(w dt / 2) / (w dt)
            heading = yaw + half_turn
            velocities = np.stack([chord * np.cos(heading), chord * np.sin(heading), angular], axis=-1).tolist()
            for client, bodies, world_velocities in zip(self.clients, self.bodies, velocities):
                for body, (vx, vy, wz) in zip(bodies, world_velocities):
                    reset_velocity(body, (vx, vy, 0.0), (0.0, 0.0, wz), physicsClientId=client)
                step_simulation(physicsClientId=client)
            yaw = yaw + 2.0 * half_turn  # poses are read once per control period
        positions, quaternions = self._read_states()
        poses = np.concatenate([positions[..., :2], yaw_from_quaternions(quaternions)[..., None]], axis=-1)
        rewrite = (np.abs(positions[..., 2] - self.height) > self.PLANAR_TOLERANCE) | (
            np.abs(quaternions[..., :2]).max(axis=-1) > self.PLANAR_TOLERANCE
        )
        if self.separate:
            limit = 0.5 * self.arena_size_m - self.robot.body_radius_m
            separated = separate_discs(poses[..., :2], self.robot.body_radius_m, limit)
            rewrite |= np.abs(separated - poses[..., :2]).max(axis=-1) > 0.0
            poses[..., :2] = separated
        self._write_planar(poses, rewrite)
        self._yaw = poses[..., 2]
        return poses

    def _write_planar(self, poses: np.ndarray, which: np.ndarray) -> None:
        """Put the ``which`` (W, N) robots back at ``poses`` (W, N, 3), upright at their driving height."""
        reset_pose = pybullet.resetBasePositionAndOrientation
        for world, index in np.argwhere(which).tolist():
            x, y, yaw = poses[world, index].tolist()
            reset_pose(
                self.bodies[world][index], (x, y, self.height), (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)),
                physicsClientId=self.clients[world],
            )


def separate_discs(
    positions: np.ndarray, radius_m: float, limit_m: float, iterations: int = 16, tolerance_m: float = 2e-4,
) -> np.ndarray:
    """Positions (W, N, 2) [m] with overlapping discs of ``radius_m`` pushed apart, kept in ``|x|, |y| <= limit_m``.

    Each iteration moves both discs of every pair that overlaps by more than ``tolerance_m`` half
    the overlap apart along their centre line, all pairs at once, then clamps to the walls, until
    no such pair is left (at most ``iterations`` times). Coincident centres are split along x,
    lower index to -x. Each world's result depends on that world alone.
    """
    positions = np.clip(np.array(positions, dtype=float), -limit_m, limit_m)
    num = positions.shape[-2]
    contact = 2.0 * radius_m
    apart = 1e9 * np.eye(num)
    split = np.sign(np.arange(num)[:, None] - np.arange(num)[None, :]).astype(float)
    for _ in range(iterations):
        offsets = positions[..., :, None, :] - positions[..., None, :, :]
        distances = np.sqrt(np.einsum('...k,...k->...', offsets, offsets)) + apart
        overlapping = distances < contact - tolerance_m
        if not overlapping.any():
            break
        coincident = distances < 1e-12
        if coincident.any():
            offsets[..., 0] = np.where(coincident, split * 1e-12, offsets[..., 0])
            distances = np.where(coincident, 1e-12, distances)
        scale = np.where(overlapping, 0.5 * (contact - distances) / distances, 0.0)
        positions = np.clip(positions + np.einsum('...ij,...ijk->...ik', scale, offsets), -limit_m, limit_m)
    return positions


class DynamicWorlds(ArenaWorlds):
    """Wheel-joint drive: gravity, a floor with friction, velocity motors on both wheels."""

    backend = 'dynamic'
    WHEEL_FRICTION = 2.0  # rubber O-ring tyres; at 1.0 the wheels slip 4-7 % (measured)
    MOTOR_TORQUE_NM = 0.05

    def __init__(self, num_worlds, num_robots, arena_size_m, control_period_s, robot=EPUCK2, physics_hz: int = 200):
        steps = physics_hz * control_period_s if isinstance(physics_hz, int) and not isinstance(physics_hz, bool) else 0.5
        if abs(steps - round(steps)) > 1e-9 or steps < 1:
            raise ValueError(
                f'dynamic physics_hz={physics_hz!r} must be an integer multiple of the control rate '
                f'{1.0 / control_period_s:g} Hz'
            )
        super().__init__(num_worlds, num_robots, arena_size_m, control_period_s, robot)
        self.substeps = int(round(steps))
        self.dt = control_period_s / self.substeps
        with tempfile.TemporaryDirectory() as folder:
            urdf_path = Path(folder) / 'epuck2.urdf'
            urdf_path.write_text(epuck2_urdf(robot))
            for client in self.clients:
                self._build_client(client, str(urdf_path))

    def _build_client(self, client: int, urdf_path: str) -> None:
        pybullet.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
        pybullet.setPhysicsEngineParameter(
            fixedTimeStep=self.dt, numSolverIterations=50, deterministicOverlappingPairs=1, physicsClientId=client
        )
        floor_shape = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=client)
        floor = pybullet.createMultiBody(0.0, floor_shape, -1, [0.0, 0.0, 0.0], physicsClientId=client)
        pybullet.changeDynamics(floor, -1, lateralFriction=1.0, physicsClientId=client)
        bodies = [
            pybullet.loadURDF(
                urdf_path, [3.0 * index, 10.0, 0.001], flags=pybullet.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
            )
            for index in range(self.num_robots)
        ]
        names = {
            pybullet.getJointInfo(bodies[0], j, physicsClientId=client)[1].decode(): j
            for j in range(pybullet.getNumJoints(bodies[0], physicsClientId=client))
        }
        self.wheel_joints = [names[LEFT_WHEEL_JOINT], names[RIGHT_WHEEL_JOINT]]
        for body in bodies:
            pybullet.changeDynamics(
                body, -1, lateralFriction=0.0, spinningFriction=0.0, rollingFriction=0.0, physicsClientId=client
            )
            for joint in self.wheel_joints:
                pybullet.changeDynamics(body, joint, lateralFriction=self.WHEEL_FRICTION, physicsClientId=client)
        self.bodies.append(bodies)

    def reset(self, poses: np.ndarray) -> np.ndarray:
        self._place(poses, self.robot.ground_clearance_m + 0.5 * self.robot.body_height_m)
        for client, bodies in zip(self.clients, self.bodies):
            for body in bodies:
                for joint in self.wheel_joints:
                    pybullet.resetJointState(body, joint, 0.0, 0.0, physicsClientId=client)
        for _ in range(self.substeps):  # let the bodies settle on the floor
            self._drive(self.wheel_speeds)
        return self.read_poses()

    def _drive(self, rim_speeds: np.ndarray) -> None:
        joint_speeds = (rim_speeds / self.robot.wheel_radius_m).tolist()
        torques = [self.MOTOR_TORQUE_NM, self.MOTOR_TORQUE_NM]
        for client, bodies, world_speeds in zip(self.clients, self.bodies, joint_speeds):
            for body, targets in zip(bodies, world_speeds):
                pybullet.setJointMotorControlArray(
                    body, self.wheel_joints, pybullet.VELOCITY_CONTROL, targetVelocities=targets, forces=torques,
                    physicsClientId=client,
                )
            pybullet.stepSimulation(physicsClientId=client)

    def step(self, wheel_commands: np.ndarray) -> np.ndarray:
        for _ in range(self.substeps):
            self.wheel_speeds, _ = motor_lag(self.wheel_speeds, wheel_commands, self.dt, self.robot)
            self._drive(self.wheel_speeds)
        return self.read_poses()


def make_worlds(
    backend: str, num_worlds: int, num_robots: int, arena_size_m: float, control_period_s: float,
    robot: RobotSpec = EPUCK2, **options,
) -> ArenaWorlds:
    """Build ``num_worlds`` arenas of the named backend (``kinematic`` or ``dynamic``)."""
    if backend == 'kinematic':
        return KinematicWorlds(num_worlds, num_robots, arena_size_m, control_period_s, robot, **options)
    if backend == 'dynamic':
        return DynamicWorlds(num_worlds, num_robots, arena_size_m, control_period_s, robot, **options)
    raise ValueError(f'unknown backend {backend!r}; choose one of {BACKENDS}')
