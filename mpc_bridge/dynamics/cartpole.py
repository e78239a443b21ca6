"""Known model of gymnasium's ``CartPole-v1`` (Barto, Sutton and Anderson's cart-pole).

State ``x = (cart position, cart velocity, pole angle, pole angular velocity)``, angle 0 upright, in the
env's own units and order; the observation is the state (as float32), so :func:`obs_to_state` is a cast.
The input is the horizontal force ``u`` in newtons on the cart. CartPole-v1 applies ``+10`` N for action 1 and
``-10`` N for action 0 (see :class:`mpc_bridge.adapters.BangBang`); ``mpc_bridge/CartPoleContinuous-v0``
applies any force in ``[-10, 10]``.

The functions accept numpy arrays (batched over leading axes: ``(..., 4)`` and ``(..., 1)`` or scalars), torch
tensors (batched likewise, differentiable, on their device; torch is never imported here) and CasADi
``SX``/``MX``/``DM`` vectors (then they return CasADi column expressions), so the same model feeds NMPC,
successive linearisation, learned-model rollouts and closed-form checks. ``params`` (a mapping or an env's
``unwrapped``) replaces the nominal constants, for a scaled plant (mismatch study). :func:`step` is the env's
exact update (explicit Euler, ``tau = 0.02`` s, gymnasium's operation order), checked against the real env to
1e-12.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import casadi as ca
import numpy as np

from mpc_bridge.dynamics import _ops
from mpc_bridge.envs.registry import CARTPOLE_THETA_THRESHOLD, CARTPOLE_X_THRESHOLD
from mpc_bridge.plant import Plant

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
    "PARAMS",
    "dynamics",
    "step",
    "terminated",
    "obs_to_state",
    "state_to_obs",
    "casadi_functions",
    "linearize",
    "upright",
    "PLANT",
    "PLANT_CONTINUOUS",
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
THETA_THRESHOLD = CARTPOLE_THETA_THRESHOLD
"""Pole angle beyond which the episode terminates (rad; the env registry's rule, 12 deg)."""
X_THRESHOLD = CARTPOLE_X_THRESHOLD
"""Cart position beyond which the episode terminates (m; the env registry's rule, 2.4)."""
STATE_DIM = 4
"""State dimension."""
INPUT_DIM = 1
"""Input dimension (force)."""

PARAMS = {"gravity": GRAVITY, "masscart": MASS_CART, "masspole": MASS_POLE, "length": HALF_LENGTH, "tau": TAU}
"""Nominal physical parameters, by gymnasium's ``CartPoleEnv`` attribute names (``length`` is the half-length)."""


def _accelerations(theta_dot: Any, sintheta: Any, costheta: Any, force: Any, p: dict[str, float]) -> tuple[Any, Any]:
    total_mass = p["masspole"] + p["masscart"]
    polemass_length = p["masspole"] * p["length"]
    temp = (force + polemass_length * theta_dot**2 * sintheta) / total_mass
    thetaacc = (p["gravity"] * sintheta - costheta * temp) / (
        p["length"] * (4.0 / 3.0 - p["masspole"] * costheta**2 / total_mass)
    )
    xacc = temp - polemass_length * thetaacc * costheta / total_mass
    return xacc, thetaacc


def dynamics(x: Any, u: Any, *, params: Any = None) -> Any:
    """Continuous-time model ``dx/dt = f(x, u)``.

    Parameters
    ----------
    x : array_like or torch.Tensor or casadi.SX or casadi.MX
        State ``(4,)`` or batch ``(..., 4)`` (CasADi: a 4-vector).
    u : array_like or torch.Tensor or casadi.SX or casadi.MX
        Force in N: scalar, ``(1,)`` or batch ``(..., 1)`` (CasADi: a scalar).
    params : mapping or object, optional
        Physical parameters (keys or attributes of :data:`PARAMS`; an env's ``unwrapped`` works); default
        nominal. Total mass and ``polemass_length`` are derived from them.

    Returns
    -------
    numpy.ndarray or torch.Tensor or casadi expression
        ``(x_dot, x_acc, theta_dot, theta_acc)``, shape of ``x`` (CasADi: a 4x1 column); torch in, torch out.
    """
    kind = _ops.backend(x, u)
    p = _ops.read_params("params", params, PARAMS)
    (_, x_dot, theta, theta_dot), (force,) = _ops.split_all([("x", x, STATE_DIM), ("u", u, INPUT_DIM)], kind)
    xacc, thetaacc = _accelerations(theta_dot, _ops.sin(theta, kind), _ops.cos(theta, kind), force, p)
    return _ops.stack([x_dot, xacc, theta_dot, thetaacc], kind)


def step(x: Any, u: Any, *, params: Any = None) -> Any:
    """The env's exact discrete step (explicit Euler with ``tau = 0.02``), force applied as given.

    Parameters
    ----------
    x : array_like or torch.Tensor or casadi.SX or casadi.MX
        State ``(4,)`` or batch ``(..., 4)``.
    u : array_like or torch.Tensor or casadi.SX or casadi.MX
        Force in N (scalar, ``(1,)`` or ``(..., 1)``). CartPole-v1 uses ``+-FORCE_MAG``.
    params : mapping or object, optional
        Physical parameters (see :func:`dynamics`); pass a scaled env's ``unwrapped`` to step that plant.

    Returns
    -------
    numpy.ndarray or torch.Tensor or casadi expression
        Next state, shape of ``x`` (CasADi: a 4x1 column); torch in, torch out (differentiable).
    """
    kind = _ops.backend(x, u)
    p = _ops.read_params("params", params, PARAMS)
    (pos, x_dot, theta, theta_dot), (force,) = _ops.split_all([("x", x, STATE_DIM), ("u", u, INPUT_DIM)], kind)
    xacc, thetaacc = _accelerations(theta_dot, _ops.sin(theta, kind), _ops.cos(theta, kind), force, p)
    tau = p["tau"]
    return _ops.stack(
        [pos + tau * x_dot, x_dot + tau * xacc, theta + tau * theta_dot, theta_dot + tau * thetaacc], kind
    )


def terminated(x: Any) -> Any:
    """The env's termination rule: ``|position| > 2.4`` or ``|angle| > 12 deg`` (numpy or torch, batched).

    Parameters
    ----------
    x : array_like or torch.Tensor
        State ``(4,)`` or batch ``(..., 4)``.

    Returns
    -------
    bool or numpy.ndarray or torch.Tensor
        True where the state is terminal (a Python bool for one numpy state).
    """
    kind = _ops.backend(x)
    if kind == _ops.CASADI:
        raise ValueError("terminated(x) takes numpy arrays or torch tensors, not CasADi expressions")
    (pos, _, theta, _), _ = _ops.split("x", x, STATE_DIM, kind)
    out = (pos < -X_THRESHOLD) | (pos > X_THRESHOLD) | (theta < -THETA_THRESHOLD) | (theta > THETA_THRESHOLD)
    return bool(out) if kind == _ops.NUMPY and np.ndim(out) == 0 else out


def obs_to_state(obs: Any) -> Any:
    """Observation to state: CartPole observes its state, so this is a copy (float64 for numpy).

    Parameters
    ----------
    obs : array_like or torch.Tensor
        Observation ``(4,)`` or batch ``(..., 4)``.

    Returns
    -------
    numpy.ndarray or torch.Tensor
        State: numpy float64, or a clone of the tensor (dtype and device kept).
    """
    kind = _ops.backend(obs)
    _, arr = _ops.split("obs", obs, STATE_DIM, kind)
    return arr.clone() if kind == _ops.TORCH else np.array(arr, dtype=float)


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
    _, arr = _ops.split("x", x, STATE_DIM, _ops.NUMPY)
    return np.asarray(arr, dtype=np.float32)


def upright() -> tuple[np.ndarray, np.ndarray]:
    """The upright equilibrium ``(x_eq, u_eq) = (0, 0)``."""
    return np.zeros(STATE_DIM), np.zeros(INPUT_DIM)


def casadi_functions(*, params: Any = None) -> dict[str, ca.Function]:
    """CasADi functions of the model.

    Parameters
    ----------
    params : mapping or object, optional
        Physical parameters (see :func:`dynamics`); default nominal.

    Returns
    -------
    dict
        ``"f"``: ``f(x, u) -> dx/dt`` (continuous); ``"F"``: ``F(x, u) -> x_next`` (the env's step);
        ``"A"``/``"B"``: the Jacobians of ``F`` in ``x`` and ``u``, ``(4, 4)`` and ``(4, 1)``.
    """
    x = ca.SX.sym("x", STATE_DIM)
    u = ca.SX.sym("u", INPUT_DIM)
    xdot = dynamics(x, u, params=params)
    xn = step(x, u, params=params)
    return {
        "f": ca.Function("cartpole_f", [x, u], [xdot], ["x", "u"], ["xdot"]),
        "F": ca.Function("cartpole_F", [x, u], [xn], ["x", "u"], ["x_next"]),
        "A": ca.Function("cartpole_A", [x, u], [ca.jacobian(xn, x)], ["x", "u"], ["A"]),
        "B": ca.Function("cartpole_B", [x, u], [ca.jacobian(xn, u)], ["x", "u"], ["B"]),
        "Ac": ca.Function("cartpole_Ac", [x, u], [ca.jacobian(xdot, x)], ["x", "u"], ["Ac"]),
        "Bc": ca.Function("cartpole_Bc", [x, u], [ca.jacobian(xdot, u)], ["x", "u"], ["Bc"]),
    }


def linearize(
    x0: Any = None, u0: Any = None, *, discrete: bool = True, params: Any = None
) -> tuple[np.ndarray, np.ndarray]:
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
    params : mapping or object, optional
        Physical parameters (see :func:`dynamics`); default nominal.

    Returns
    -------
    tuple of numpy.ndarray
        ``A`` ``(4, 4)`` and ``B`` ``(4, 1)``.
    """
    from mpc_bridge.checks import as_vector

    x0 = np.zeros(STATE_DIM) if x0 is None else as_vector("x0", x0, STATE_DIM)
    u0 = np.zeros(INPUT_DIM) if u0 is None else as_vector("u0", np.reshape(u0, -1), INPUT_DIM)
    fns = casadi_functions(params=params)
    a, b = ("A", "B") if discrete else ("Ac", "Bc")
    return np.array(fns[a](x0, u0), dtype=float), np.array(fns[b](x0, u0), dtype=float)


def _plant_step(x: Any, u: Any, p: Any) -> Any:
    return step(x, u, params=p)


PLANT = Plant(
    n=STATE_DIM, m=INPUT_DIM, step=_plant_step, params=PARAMS, obs_to_state=obs_to_state,
    G=np.diag([1.0, 1.0, 10.0, 1.0]), E=np.array([[0.1]]), horizon=20,
    u_min=-FORCE_MAG, u_max=FORCE_MAG, action_inputs=[[-FORCE_MAG], [FORCE_MAG]],
    sindy={"angles": (2,)}, noise_index=(1, 3), name="cartpole",
    safe_min=[-X_THRESHOLD, -np.inf, -THETA_THRESHOLD, -np.inf],
    safe_max=[X_THRESHOLD, np.inf, THETA_THRESHOLD, np.inf], safe_tighten=0.9,
    notes="CartPole-v1 / v0: action 0 pushes -10 N, action 1 +10 N. The track (|x| <= 2.4) and angle (|theta| <= "
          "12 deg) limits terminate the episode: the env's termination rule, not controller constraints (a safety "
          "filter keeps them: safe_min / safe_max, 0.9 of them on the linearisation at upright).",
)
"""The declaration of gymnasium's CartPole (discrete pushes of +-10 N): upright regulation, G = diag(1, 1, 10, 1) on
(x, x_dot, theta, theta_dot), E = 0.1, N = 20; SINDy with sin/cos of the pole angle. A safety filter keeps 0.9 of the
track and angle limits (``safe_tighten``): on the linearisation at upright with the full limits, a filter under
proposals pushing +10 N or uniform in [-10, 10] N let the angle pass 12 deg in 10 of 10 episodes (the state rides the
bound where the model's error is largest); at 0.9 and 0.8, 0 violations in 5000 steps (10 episodes of 500, N = 10,
DAQP; 17 and 15 steps without a plan, the backup controller's)."""

PLANT_CONTINUOUS = dataclasses.replace(PLANT, action_inputs=None, name="cartpole-continuous",
                                       notes="mpc_bridge/CartPoleContinuous-v0: the force in [-10, 10] N is the "
                                             "action.")
"""The continuous-force CartPole's declaration (the action is the force)."""
