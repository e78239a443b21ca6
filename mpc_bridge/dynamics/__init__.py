"""Known models of the classical-control environments, written for numpy and CasADi alike.

- :mod:`mpc_bridge.dynamics.cartpole`: ``CartPole-v1`` (and ``mpc_bridge/CartPoleContinuous-v0``);
- :mod:`mpc_bridge.dynamics.pendulum`: ``Pendulum-v1``.

Each module has ``dynamics(x, u)`` (continuous time), ``step(x, u)`` (the env's exact discrete step),
``linearize(x0, u0)`` (CasADi AD Jacobians, upright by default), ``casadi_functions()``, ``obs_to_state``
and ``state_to_obs``.
"""

from mpc_bridge.dynamics import cartpole, pendulum

__all__ = ["cartpole", "pendulum"]
