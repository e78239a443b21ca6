"""mpc_bridge: the shared vocabulary of the toolkit.

Problems, the cost-reward bridge, environments, the closed-loop evaluation harness and the theory of
the horizon bound. This package imports none of ``linear_mpc``, ``learned_mpc`` or ``studies``.

Importing it registers the project's gymnasium environments under the ``mpc_bridge/`` namespace:
``mpc_bridge/UAVObstacle-v0``, ``mpc_bridge/LinearQuadratic-v0`` and ``mpc_bridge/CartPoleContinuous-v0``.
"""

from mpc_bridge.controller import Controller
from mpc_bridge.envs import register_envs

__all__ = ["Controller", "register_envs", "__version__"]
__version__ = "0.1.0"

register_envs()
