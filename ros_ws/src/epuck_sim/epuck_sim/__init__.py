"""PyBullet e-puck2 swarm simulator and the rendezvous task (no ROS imports in the core).

``RendezvousEnv`` is imported on first use, so that code which only needs the task, the robot
model or the policy format (the ROS nodes, ``policy_info``) does not load PyBullet (and print
its build banner).
"""

from epuck_sim.robot import EPUCK2, RobotSpec
from epuck_sim.task import OBS_SPEC_NAME, OBS_SPEC_VERSION, TaskConfig, observe

__all__ = ['EPUCK2', 'OBS_SPEC_NAME', 'OBS_SPEC_VERSION', 'RendezvousEnv', 'RobotSpec', 'TaskConfig', 'observe']
__version__ = '0.1.0'


def __getattr__(name: str):
    if name == 'RendezvousEnv':
        from epuck_sim.env import RendezvousEnv

        return RendezvousEnv
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
