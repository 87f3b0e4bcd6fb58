"""Console entry points that exit quietly when stopped while starting (``ros2 run epuck_sim sim``).

Loading a node's module (PyBullet, rclpy; torch for the robots) takes a second or more; a SIGINT
then (a launcher that stops the graph at start-up, or Ctrl-C) would print a ``KeyboardInterrupt``
traceback. An entry point made by :func:`quietly` imports its node's module only when called and
turns an interrupt during start-up into exit code 130 (128 + SIGINT), with one line instead of a
traceback. Once a node runs, its own handlers (:func:`epuck_sim.ros_common.run_nodes`) take over.
``ami_swarm.entry`` uses the same helper for its nodes.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable

INTERRUPTED = 130


def quietly(module: str, function: str = 'main') -> Callable[[], int]:
    """An entry point that runs ``module.function()``; an interrupt before it has its handlers exits 130."""

    def run() -> int:
        try:
            return getattr(importlib.import_module(module), function)()
        except KeyboardInterrupt:
            print(f'{module.rsplit(".", 1)[-1]}: interrupted while starting; nothing was driven', file=sys.stderr)
            return INTERRUPTED

    return run


sim = quietly('epuck_sim.sim_node')
