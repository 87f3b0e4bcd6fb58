"""PyBullet e-puck2 swarm simulator and the rendezvous task (no ROS imports in the core)."""

from epuck_sim.env import RendezvousEnv
from epuck_sim.robot import EPUCK2, RobotSpec
from epuck_sim.task import OBS_SPEC_NAME, OBS_SPEC_VERSION, TaskConfig, observe

__all__ = ['EPUCK2', 'OBS_SPEC_NAME', 'OBS_SPEC_VERSION', 'RendezvousEnv', 'RobotSpec', 'TaskConfig', 'observe']
__version__ = '0.1.0'
