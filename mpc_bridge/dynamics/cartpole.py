"""Known model of gymnasium's ``CartPole-v1`` (Barto, Sutton and Anderson's cart-pole).

State ``x = (cart position, cart velocity, pole angle, pole angular velocity)``, angle 0 upright, in the
env's own units and order; the observation is the state (as float32), so :func:`obs_to_state` is a cast.
The input is the horizontal force ``u`` in newtons on the cart. CartPole-v1 applies ``+10`` N for action 1 and
``-10`` N for action 0 (see :class:`mpc_bridge.adapters.BangBang`); ``mpc_bridge/CartPoleContinuous-v0``
applies any force in ``[-10, 10]``.

The functions accept numpy arrays (batched over leading axes: ``(..., 4)`` and ``(..., 1)`` or scalars) and
CasADi ``SX``/``MX``/``DM`` vectors (then they return CasADi column expressions), so the same model feeds
NMPC, successive linearisation and closed-form checks. :func:`step` is the env's exact update (explicit
Euler, ``tau = 0.02`` s, gymnasium's operation order), checked against the real env to 1e-12.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from mpc_bridge.dynamics import _ops

__all__ = [
    "GRAVITY",
    "MASS_CART",
    "MASS_POLE",
    "HALF_LENGTH",
    "FORCE_MAG",
    "TAU",
    "THETA_THRESHOLD",
    "X_THRESHOLD",
    "STATE_DIM",
    "INPUT_DIM",
    "dynamics",
    "step",
    "terminated",
    "obs_to_state",
    "state_to_obs",
    "casadi_functions",
    "linearize",
    "upright",
]

GRAVITY = 9.8
"""Gravity in m/s^2 (gymnasium's value)."""
MASS_CART = 1.0
"""Cart mass in kg."""
MASS_POLE = 0.1
"""Pole mass in kg."""
HALF_LENGTH = 0.5
"""Half the pole length in m (gymnasium's ``length``)."""
FORCE_MAG = 10.0
"""Magnitude of the discrete env's force in N."""
TAU = 0.02
"""Sample time in s."""
THETA_THRESHOLD = 12 * 2 * math.pi / 360
"""Pole angle beyond which the episode terminates (rad)."""
X_THRESHOLD = 2.4
"""Cart position beyond which the episode terminates (m)."""
STATE_DIM = 4
"""State dimension."""
INPUT_DIM = 1
"""Input dimension (force)."""

_TOTAL_MASS = MASS_POLE + MASS_CART
_POLEMASS_LENGTH = MASS_POLE * HALF_LENGTH


def _accelerations(theta_dot: Any, sintheta: Any, costheta: Any, force: Any) -> tuple[Any, Any]:
    temp = (force + _POLEMASS_LENGTH * theta_dot**2 * sintheta) / _TOTAL_MASS
    thetaacc = (GRAVITY * sintheta - costheta * temp) / (
        HALF_LENGTH * (4.0 / 3.0 - MASS_POLE * costheta**2 / _TOTAL_MASS)
    )
    xacc = temp - _POLEMASS_LENGTH * thetaacc * costheta / _TOTAL_MASS
    return xacc, thetaacc


def dynamics(x: Any, u: Any) -> Any:
    """Continuous-time model ``dx/dt = f(x, u)``.

    Parameters
    ----------
    x : array_like or casadi.SX or casadi.MX
        State ``(4,)`` or batch ``(..., 4)`` (CasADi: a 4-vector).
    u : array_like or casadi.SX or casadi.MX
        Force in N: scalar, ``(1,)`` or batch ``(..., 1)`` (CasADi: a scalar).

    Returns
    -------
    numpy.ndarray or casadi expression
        ``(x_dot, x_acc, theta_dot, theta_acc)``, shape of ``x`` (CasADi: a 4x1 column).
    """
    cas = _ops.is_casadi(x, u)
    (_, x_dot, theta, theta_dot), _ = _ops.split("x", x, STATE_DIM, cas)
    (force,), _ = _ops.split("u", u, INPUT_DIM, cas)
    xacc, thetaacc = _accelerations(theta_dot, _ops.sin(theta, cas), _ops.cos(theta, cas), force)
    return _ops.stack([x_dot, xacc, theta_dot, thetaacc], cas)


def step(x: Any, u: Any) -> Any:
    """The env's exact discrete step (explicit Euler with ``tau = 0.02``), force applied as given.

    Parameters
    ----------
    x : array_like or casadi.SX or casadi.MX
        State ``(4,)`` or batch ``(..., 4)``.
    u : array_like or casadi.SX or casadi.MX
        Force in N (scalar, ``(1,)`` or ``(..., 1)``). CartPole-v1 uses ``+-FORCE_MAG``.

    Returns
    -------
    numpy.ndarray or casadi expression
        Next state, shape of ``x`` (CasADi: a 4x1 column).
    """
    cas = _ops.is_casadi(x, u)
    (pos, x_dot, theta, theta_dot), _ = _ops.split("x", x, STATE_DIM, cas)
    (force,), _ = _ops.split("u", u, INPUT_DIM, cas)
    xacc, thetaacc = _accelerations(theta_dot, _ops.sin(theta, cas), _ops.cos(theta, cas), force)
    return _ops.stack(
        [pos + TAU * x_dot, x_dot + TAU * xacc, theta + TAU * theta_dot, theta_dot + TAU * thetaacc], cas
    )


def terminated(x: Any) -> Any:
    """The env's termination rule: ``|position| > 2.4`` or ``|angle| > 12 deg`` (numpy, batched).

    Parameters
    ----------
    x : array_like
        State ``(4,)`` or batch ``(..., 4)``.

    Returns
    -------
    bool or numpy.ndarray
        True where the state is terminal.
    """
    (pos, _, theta, _), _ = _ops.split("x", x, STATE_DIM, False)
    out = (pos < -X_THRESHOLD) | (pos > X_THRESHOLD) | (theta < -THETA_THRESHOLD) | (theta > THETA_THRESHOLD)
    return bool(out) if np.ndim(out) == 0 else out


def obs_to_state(obs: Any) -> np.ndarray:
    """Observation to state: CartPole observes its state, so this is a float64 copy.

    Parameters
    ----------
    obs : array_like
        Observation ``(4,)`` or batch ``(..., 4)``.

    Returns
    -------
    numpy.ndarray
        State, float64.
    """
    _, arr = _ops.split("obs", obs, STATE_DIM, False)
    return np.array(arr, dtype=float)


def state_to_obs(x: Any) -> np.ndarray:
    """State to observation (float32, as the env returns it).

    Parameters
    ----------
    x : array_like
        State ``(4,)`` or batch ``(..., 4)``.

    Returns
    -------
    numpy.ndarray
        Observation, float32.
    """
    _, arr = _ops.split("x", x, STATE_DIM, False)
    return np.asarray(arr, dtype=np.float32)


def upright() -> tuple[np.ndarray, np.ndarray]:
    """The upright equilibrium ``(x_eq, u_eq) = (0, 0)``."""
    return np.zeros(STATE_DIM), np.zeros(INPUT_DIM)


def casadi_functions() -> dict[str, ca.Function]:
    """CasADi functions of the model.

    Returns
    -------
    dict
        ``"f"``: ``f(x, u) -> dx/dt`` (continuous); ``"F"``: ``F(x, u) -> x_next`` (the env's step);
        ``"A"``/``"B"``: the Jacobians of ``F`` in ``x`` and ``u``, ``(4, 4)`` and ``(4, 1)``.
    """
    x = ca.SX.sym("x", STATE_DIM)
    u = ca.SX.sym("u", INPUT_DIM)
    xdot = dynamics(x, u)
    xn = step(x, u)
    return {
        "f": ca.Function("cartpole_f", [x, u], [xdot], ["x", "u"], ["xdot"]),
        "F": ca.Function("cartpole_F", [x, u], [xn], ["x", "u"], ["x_next"]),
        "A": ca.Function("cartpole_A", [x, u], [ca.jacobian(xn, x)], ["x", "u"], ["A"]),
        "B": ca.Function("cartpole_B", [x, u], [ca.jacobian(xn, u)], ["x", "u"], ["B"]),
        "Ac": ca.Function("cartpole_Ac", [x, u], [ca.jacobian(xdot, x)], ["x", "u"], ["Ac"]),
        "Bc": ca.Function("cartpole_Bc", [x, u], [ca.jacobian(xdot, u)], ["x", "u"], ["Bc"]),
    }


def linearize(x0: Any = None, u0: Any = None, *, discrete: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``(A, B)`` of the model at ``(x0, u0)`` by CasADi automatic differentiation.

    Parameters
    ----------
    x0 : array_like, optional
        Linearisation state ``(4,)``; default the upright equilibrium.
    u0 : array_like, optional
        Linearisation force ``(1,)`` or scalar; default 0.
    discrete : bool, default True
        True: Jacobians of the env's discrete step (``x[k+1] ~ A x[k] + B u[k]`` near the equilibrium);
        False: of the continuous-time ``f``.

    Returns
    -------
    tuple of numpy.ndarray
        ``A`` ``(4, 4)`` and ``B`` ``(4, 1)``.
    """
    from mpc_bridge.checks import as_vector

    x0 = np.zeros(STATE_DIM) if x0 is None else as_vector("x0", x0, STATE_DIM)
    u0 = np.zeros(INPUT_DIM) if u0 is None else as_vector("u0", np.reshape(u0, -1), INPUT_DIM)
    fns = casadi_functions()
    a, b = ("A", "B") if discrete else ("Ac", "Bc")
    return np.array(fns[a](x0, u0), dtype=float), np.array(fns[b](x0, u0), dtype=float)
