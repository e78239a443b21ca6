"""Known model of gymnasium's ``Pendulum-v1``.

State ``x = (theta, theta_dot)``, ``theta = 0`` upright, not normalised (the env keeps the raw angle); the
observation is ``(cos theta, sin theta, theta_dot)`` (:func:`obs_to_state` inverts it with ``atan2``). The input
is the torque ``u``, clipped by the env to ``[-2, 2]``; the speed is clipped to ``[-8, 8]``.

Constants: ``g = 10``, ``m = 1``, ``l = 1``, ``dt = 0.05``. The env's update is semi-implicit Euler::

    theta_dot' = clip(theta_dot + (3 g / (2 l) sin theta + 3 / (m l^2) u) dt, -8, 8)
    theta'     = theta + theta_dot' dt

with reward ``-(angle_normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)`` (of the state before the step and the
clipped torque). Functions accept numpy (batched), torch (batched, differentiable; torch is not imported here)
and CasADi inputs, and a ``params`` mapping or env (``g, m, l, dt, max_torque, max_speed``) for a scaled plant,
like :mod:`mpc_bridge.dynamics.cartpole`.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from mpc_bridge.dynamics import _ops
from mpc_bridge.plant import Plant

__all__ = [
    "GRAVITY",
    "MASS",
    "LENGTH",
    "DT",
    "MAX_TORQUE",
    "MAX_SPEED",
    "STATE_DIM",
    "INPUT_DIM",
    "PARAMS",
    "angle_normalize",
    "dynamics",
    "step",
    "reward",
    "step_obs",
    "reward_obs",
    "obs_to_state",
    "state_to_obs",
    "casadi_functions",
    "linearize",
    "upright",
    "PLANT",
]

GRAVITY = 10.0
"""Gravity in m/s^2 (Pendulum-v1's default ``g``)."""
MASS = 1.0
"""Pendulum mass in kg."""
LENGTH = 1.0
"""Pendulum length in m."""
DT = 0.05
"""Sample time in s."""
MAX_TORQUE = 2.0
"""Torque bound in N m (the env clips to it)."""
MAX_SPEED = 8.0
"""Angular speed bound in rad/s (the env clips to it)."""
STATE_DIM = 2
"""State dimension."""
INPUT_DIM = 1
"""Input dimension (torque)."""


PARAMS = {"g": GRAVITY, "m": MASS, "l": LENGTH, "dt": DT, "max_torque": MAX_TORQUE, "max_speed": MAX_SPEED}
"""Nominal parameters, by gymnasium's ``PendulumEnv`` attribute names."""


def angle_normalize(theta: Any) -> Any:
    """Wrap an angle to ``[-pi, pi)``, as the env's ``angle_normalize`` (numpy, torch or CasADi).

    Parameters
    ----------
    theta : array_like or torch.Tensor or casadi expression
        Angle(s) in rad.

    Returns
    -------
    numpy.ndarray or torch.Tensor or casadi expression
        ``((theta + pi) mod 2 pi) - pi``.
    """
    kind = _ops.backend(theta)
    if kind == _ops.CASADI:
        return theta + np.pi - 2 * np.pi * ca.floor((theta + np.pi) / (2 * np.pi)) - np.pi
    if kind == _ops.TORCH:
        return ((theta + np.pi) % (2 * np.pi)) - np.pi
    return ((np.asarray(theta, dtype=float) + np.pi) % (2 * np.pi)) - np.pi


def _accel(theta: Any, u: Any, kind: str, p: dict[str, float]) -> Any:
    return 3 * p["g"] / (2 * p["l"]) * _ops.sin(theta, kind) + 3.0 / (p["m"] * p["l"] ** 2) * u


def dynamics(x: Any, u: Any, *, params: Any = None) -> Any:
    """Continuous-time model ``d(theta, theta_dot)/dt = (theta_dot, 3g/(2l) sin theta + 3/(m l^2) u)``.

    No clipping (the torque and speed limits are the env's discrete-time rules, see :func:`step`).

    Parameters
    ----------
    x : array_like or torch.Tensor or casadi expression
        State ``(2,)`` or batch ``(..., 2)``.
    u : array_like or torch.Tensor or casadi expression
        Torque: scalar, ``(1,)`` or ``(..., 1)``.
    params : mapping or object, optional
        Parameters (keys or attributes of :data:`PARAMS`; an env's ``unwrapped`` works); default nominal.

    Returns
    -------
    numpy.ndarray or torch.Tensor or casadi expression
        Time derivative, shape of ``x`` (CasADi: a 2x1 column).
    """
    kind = _ops.backend(x, u)
    p = _ops.read_params("params", params, PARAMS)
    (theta, theta_dot), (torque,) = _ops.split_all([("x", x, STATE_DIM), ("u", u, INPUT_DIM)], kind)
    return _ops.stack([theta_dot, _accel(theta, torque, kind, p)], kind)


def step(x: Any, u: Any, *, clip: bool = True, params: Any = None) -> Any:
    """The env's exact discrete step.

    Parameters
    ----------
    x : array_like or torch.Tensor or casadi expression
        State ``(2,)`` or batch ``(..., 2)``.
    u : array_like or torch.Tensor or casadi expression
        Torque: scalar, ``(1,)`` or ``(..., 1)``.
    clip : bool, default True
        Apply the env's torque and speed clipping. ``False`` gives the smooth model an MPC linearises
        (identical whenever ``|u| <= 2`` and the new speed stays within ``[-8, 8]``).
    params : mapping or object, optional
        Parameters (see :func:`dynamics`); pass a scaled env's ``unwrapped`` to step that plant.

    Returns
    -------
    numpy.ndarray or torch.Tensor or casadi expression
        Next state ``(theta', theta_dot')``, shape of ``x``; torch in, torch out.
    """
    kind = _ops.backend(x, u)
    p = _ops.read_params("params", params, PARAMS)
    (theta, theta_dot), (torque,) = _ops.split_all([("x", x, STATE_DIM), ("u", u, INPUT_DIM)], kind)
    if clip:
        torque = _ops.clip(torque, -p["max_torque"], p["max_torque"], kind)
    new_theta_dot = theta_dot + _accel(theta, torque, kind, p) * p["dt"]
    if clip:
        new_theta_dot = _ops.clip(new_theta_dot, -p["max_speed"], p["max_speed"], kind)
    return _ops.stack([theta + new_theta_dot * p["dt"], new_theta_dot], kind)


def step_obs(z: Any, u: Any, *, clip: bool = True, params: Any = None) -> Any:
    """The env's exact step in observation coordinates ``z = (cos theta, sin theta, theta_dot)``.

    With ``delta = theta_dot' dt`` the new angle is ``theta + delta``, so ``cos`` and ``sin`` rotate by ``delta``:
    ``(c', s') = (c cos delta - s sin delta, s cos delta + c sin delta)``. This model has no angle wrap-around,
    and a quadratic cost ``(c - 1)^2 + s^2 = 2 (1 - cos theta)`` about ``z_ref = (1, 0, 0)`` is smooth and periodic
    (``~ theta^2`` near upright), which is what a swing-up MPC wants. With torch tensors it is the exact model
    of a learned-model rollout (``(B, 3)`` observations, ``(B, 1)`` actions).

    Parameters
    ----------
    z : array_like or torch.Tensor or casadi expression
        Observation-coordinate state ``(3,)`` or batch ``(..., 3)``.
    u : array_like or torch.Tensor or casadi expression
        Torque: scalar, ``(1,)`` or ``(..., 1)``.
    clip : bool, default True
        Apply the env's torque and speed clipping.
    params : mapping or object, optional
        Parameters (see :func:`dynamics`).

    Returns
    -------
    numpy.ndarray or torch.Tensor or casadi expression
        Next ``(cos theta', sin theta', theta_dot')``, shape of ``z``.
    """
    kind = _ops.backend(z, u)
    p = _ops.read_params("params", params, PARAMS)
    (c, s, w), (torque,) = _ops.split_all([("z", z, 3), ("u", u, INPUT_DIM)], kind)
    if clip:
        torque = _ops.clip(torque, -p["max_torque"], p["max_torque"], kind)
    new_w = w + (3 * p["g"] / (2 * p["l"]) * s + 3.0 / (p["m"] * p["l"] ** 2) * torque) * p["dt"]
    if clip:
        new_w = _ops.clip(new_w, -p["max_speed"], p["max_speed"], kind)
    cd, sd = _ops.cos(new_w * p["dt"], kind), _ops.sin(new_w * p["dt"], kind)
    return _ops.stack([c * cd - s * sd, s * cd + c * sd, new_w], kind)


def reward(x: Any, u: Any, *, params: Any = None) -> Any:
    """The env's reward ``-(angle_normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)``, ``u`` clipped.

    Parameters
    ----------
    x : array_like or torch.Tensor or casadi expression
        State before the step ``(2,)`` or batch ``(..., 2)``.
    u : array_like or torch.Tensor or casadi expression
        Torque: scalar, ``(1,)`` or ``(..., 1)`` (clipped to ``[-max_torque, max_torque]`` as the env does).
    params : mapping or object, optional
        Parameters (only ``max_torque`` is read).

    Returns
    -------
    float or numpy.ndarray or torch.Tensor or casadi expression
        The reward (numpy and torch: shape ``x.shape[:-1]``).
    """
    kind = _ops.backend(x, u)
    p = _ops.read_params("params", params, PARAMS)
    (theta, theta_dot), (torque,) = _ops.split_all([("x", x, STATE_DIM), ("u", u, INPUT_DIM)], kind)
    torque = _ops.clip(torque, -p["max_torque"], p["max_torque"], kind)
    r = -(angle_normalize(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * torque**2)
    if kind == _ops.NUMPY and np.ndim(r) == 0:
        return float(r)
    return r


def reward_obs(z: Any, u: Any, *, params: Any = None) -> Any:
    """The env's reward on observation coordinates ``z = (cos theta, sin theta, theta_dot)`` before the step.

    ``theta = atan2(sin, cos)`` lies in ``[-pi, pi]``, so it is the env's normalised angle (up to the sign at
    exactly ``pi``, which the square removes).

    Parameters
    ----------
    z : array_like or torch.Tensor or casadi expression
        Observation ``(3,)`` or batch ``(..., 3)``.
    u : array_like or torch.Tensor or casadi expression
        Torque: scalar, ``(1,)`` or ``(..., 1)`` (clipped as the env does).
    params : mapping or object, optional
        Parameters (only ``max_torque`` is read).

    Returns
    -------
    float or numpy.ndarray or torch.Tensor or casadi expression
        The reward (numpy and torch: shape ``z.shape[:-1]``).
    """
    kind = _ops.backend(z, u)
    p = _ops.read_params("params", params, PARAMS)
    (c, s, w), (torque,) = _ops.split_all([("z", z, 3), ("u", u, INPUT_DIM)], kind)
    torque = _ops.clip(torque, -p["max_torque"], p["max_torque"], kind)
    r = -(_ops.atan2(s, c, kind) ** 2 + 0.1 * w**2 + 0.001 * torque**2)
    if kind == _ops.NUMPY and np.ndim(r) == 0:
        return float(r)
    return r


def obs_to_state(obs: Any) -> Any:
    """Observation ``(cos theta, sin theta, theta_dot)`` to state ``(theta, theta_dot)``, theta in ``(-pi, pi]``.

    Parameters
    ----------
    obs : array_like or torch.Tensor
        Observation ``(3,)`` or batch ``(..., 3)``.

    Returns
    -------
    numpy.ndarray or torch.Tensor
        State ``(2,)`` or ``(..., 2)``: numpy float64, or a tensor of the input's dtype and device.
    """
    kind = _ops.backend(obs)
    (c, s, w), _ = _ops.split("obs", obs, 3, kind)
    return _ops.stack([_ops.atan2(s, c, kind), w], kind)


def state_to_obs(x: Any) -> Any:
    """State ``(theta, theta_dot)`` to the env's observation ``(cos theta, sin theta, theta_dot)``.

    Parameters
    ----------
    x : array_like or torch.Tensor
        State ``(2,)`` or batch ``(..., 2)``.

    Returns
    -------
    numpy.ndarray or torch.Tensor or casadi expression
        Observation: numpy float32 (as the env returns it), a tensor of the input's dtype, or a CasADi column.
    """
    kind = _ops.backend(x)
    (theta, w), _ = _ops.split("x", x, STATE_DIM, kind)
    out = _ops.stack([_ops.cos(theta, kind), _ops.sin(theta, kind), w], kind)
    return out.astype(np.float32) if kind == _ops.NUMPY else out


def upright() -> tuple[np.ndarray, np.ndarray]:
    """The upright equilibrium ``(x_eq, u_eq) = ((0, 0), 0)``."""
    return np.zeros(STATE_DIM), np.zeros(INPUT_DIM)


def casadi_functions(*, clip: bool = False, params: Any = None) -> dict[str, ca.Function]:
    """CasADi functions of the model.

    Parameters
    ----------
    clip : bool, default False
        Include the env's torque/speed clipping in ``"F"`` (non-smooth; an MPC usually wants the smooth
        model and the torque bound as a constraint).
    params : mapping or object, optional
        Parameters (see :func:`dynamics`); default nominal.

    Returns
    -------
    dict
        ``"f"`` continuous ``f(x, u)``, ``"F"`` discrete step, ``"A"``/``"B"`` Jacobians of ``F``,
        ``"Ac"``/``"Bc"`` of ``f``, ``"r"`` the reward.
    """
    x = ca.SX.sym("x", STATE_DIM)
    u = ca.SX.sym("u", INPUT_DIM)
    xdot = dynamics(x, u, params=params)
    xn = step(x, u, clip=clip, params=params)
    return {
        "f": ca.Function("pendulum_f", [x, u], [xdot], ["x", "u"], ["xdot"]),
        "F": ca.Function("pendulum_F", [x, u], [xn], ["x", "u"], ["x_next"]),
        "A": ca.Function("pendulum_A", [x, u], [ca.jacobian(xn, x)], ["x", "u"], ["A"]),
        "B": ca.Function("pendulum_B", [x, u], [ca.jacobian(xn, u)], ["x", "u"], ["B"]),
        "Ac": ca.Function("pendulum_Ac", [x, u], [ca.jacobian(xdot, x)], ["x", "u"], ["Ac"]),
        "Bc": ca.Function("pendulum_Bc", [x, u], [ca.jacobian(xdot, u)], ["x", "u"], ["Bc"]),
        "r": ca.Function("pendulum_r", [x, u], [reward(x, u, params=params)], ["x", "u"], ["r"]),
    }


def linearize(
    x0: Any = None, u0: Any = None, *, discrete: bool = True, params: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``(A, B)`` of the smooth (unclipped) model at ``(x0, u0)`` by CasADi AD.

    Parameters
    ----------
    x0 : array_like, optional
        Linearisation state ``(2,)``; default upright ``(0, 0)``.
    u0 : array_like, optional
        Linearisation torque; default 0.
    discrete : bool, default True
        True: of the env's step; False: of the continuous-time ``f``.
    params : mapping or object, optional
        Parameters (see :func:`dynamics`); default nominal.

    Returns
    -------
    tuple of numpy.ndarray
        ``A`` ``(2, 2)`` and ``B`` ``(2, 1)``. Upright and discrete:
        ``A = [[1 + 15 dt^2, dt], [15 dt, 1]]``, ``B = [[3 dt^2], [3 dt]]``.
    """
    from mpc_bridge.checks import as_vector

    x0 = np.zeros(STATE_DIM) if x0 is None else as_vector("x0", x0, STATE_DIM)
    u0 = np.zeros(INPUT_DIM) if u0 is None else as_vector("u0", np.reshape(u0, -1), INPUT_DIM)
    fns = casadi_functions(clip=False, params=params)
    a, b = ("A", "B") if discrete else ("Ac", "Bc")
    return np.array(fns[a](x0, u0), dtype=float), np.array(fns[b](x0, u0), dtype=float)


def _plant_step(x: Any, u: Any, p: Any) -> Any:
    return step(x, u, params=p)


def _plant_smooth_step(x: Any, u: Any, p: Any) -> Any:
    return step(x, u, clip=False, params=p)


def _plant_obs_step(z: Any, u: Any, p: Any) -> Any:
    return step_obs(z, u, params=p)


def _plant_smooth_obs_step(z: Any, u: Any, p: Any) -> Any:
    return step_obs(z, u, clip=False, params=p)


PLANT = Plant(
    n=STATE_DIM, m=INPUT_DIM, step=_plant_step, smooth_step=_plant_smooth_step, params=PARAMS,
    obs_to_state=obs_to_state, state_to_obs=state_to_obs, obs_step=_plant_obs_step,
    smooth_obs_step=_plant_smooth_obs_step, G=np.diag([1.0, 0.1]), E=np.array([[0.001]]),
    horizon=20, nonlinear_horizon=60, sl_horizon=30, u_min=-MAX_TORQUE, u_max=MAX_TORQUE, periodic=(0,),
    plan_in="obs", guesses=(-2.0, 0.0, 2.0), restart_every=20, noise_index=(1,), name="pendulum",
    notes="Pendulum-v1: the env's reward weights (1, 0.1, 0.001). The linear MPC regulates near upright (N = 20); "
          "the swing-up MPCs plan on the observation (cos, sin, theta_dot), where the angle's cost 2 (1 - cos theta) "
          "is smooth and periodic: NMPC N = 60 (3 s), SL-MPC N = 30 (one linearisation along 3 s is poor: mean "
          "return -191 at 30 against -467 at 60 on 8 starts), each multi-started from constant torques -2, 0, 2 and "
          "restarted every 20 steps (rescues plans that hold the pendulum below the horizontal: 3 stalls in 100 "
          "episodes without).",
)
"""The declaration of gymnasium's Pendulum-v1 (state (theta, theta_dot), the torque the input)."""
