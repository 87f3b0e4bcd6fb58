"""PyBullet e-puck2 swarm simulator and the rendezvous task (no ROS imports in the core).

Every name here is imported on first use, so that code which only needs the task, the robot
model or the policy format (the ROS nodes, ``policy_info``) does not load PyBullet (and print
its build banner), and the console entry points (:mod:`epuck_sim.entry`) start with nothing
loaded.
"""

import importlib

_EXPORTS = {'EPUCK2': 'epuck_sim.robot', 'RobotSpec': 'epuck_sim.robot', 'OBS_SPEC_NAME': 'epuck_sim.task',
            'OBS_SPEC_VERSION': 'epuck_sim.task', 'TaskConfig': 'epuck_sim.task', 'observe': 'epuck_sim.task',
            'RendezvousEnv': 'epuck_sim.env'}
__all__ = sorted(_EXPORTS)
__version__ = '0.1.0'


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
