"""The horizon bound of SPEC section 7 (equ15, equ16 and MBPO's Theorem 4.3 form).

equ15 as printed (MBPO Thm 4.2 with rollout length ``N``)::

    C(N) = 2 r_max [ g^(N+1) e_pi / (1-g)^2 + ((g^N + 2) e_pi + N (e_m + 2 e_pi)) / (1-g) ]

increases with ``N`` for every ``N >= 1`` and ``g`` in (0, 1): its derivative in ``N`` divided by
``2 r_max e_pi / (1-g)^2`` is ``g^N ln g + (1-g)(2 + e_m/e_pi)`` and ``g^N ln g >= -(1-g)`` for ``N >= 1``. So its
argmin is the smallest ``N`` and it cannot produce the paper's ``N* = 2`` or ``3``. MBPO's Thm 4.3 form::

    C'(N) = 2 r_max [ g^(N+1) e_pi / (1-g)^2 + g^N e_pi / (1-g) + N e_m' / (1-g) ]

with ``e_m' ~ e_m + e_pi de_m'/de_pi`` (model error under the new policy) is convex in ``N`` and stationary at
``g^N = e_m' (1-g) / (e_pi (-ln g))``, an interior minimum when that ``N`` exceeds 1.

Deterministic models and policies need proxies for the total-variation terms; the ones provided here:
``e_m``: mean held-out model error divided by the state scale (:func:`model_error_proxy`); ``e_pi``: mean action
distance between successive policies divided by the action range (:func:`policy_shift_proxy`); the slope
``de_m'/de_pi`` fitted by least squares from the model error on data of increasingly older policies against
their policy shift (:func:`fit_model_error_slope`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpc_bridge.checks import check_positive

__all__ = [
    "mbpo_bound",
    "mbpo_bound_derivative",
    "mbpo_bound_prime",
    "mbpo_bound_prime_derivative",
    "equ16_objective",
    "argmin_horizon",
    "interior_minimum",
    "eps_m_prime",
    "model_error_proxy",
    "policy_shift_proxy",
    "fit_model_error_slope",
]


def _gamma(gamma: float) -> float:
    check_positive("gamma", gamma)
    if not gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma!r}")
    return float(gamma)


def _eps(name: str, value: float, strict: bool = False) -> float:
    check_positive(name, value, strict=strict)
    return float(value)


def _horizon(N: Any) -> np.ndarray:
    arr = np.asarray(N, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"N must be non-negative (scalar or array), got {N!r}")
    return arr


def _out(x: np.ndarray) -> Any:
    return float(x) if np.ndim(x) == 0 else x


def mbpo_bound(N: Any, gamma: float, eps_pi: float, eps_m: float, r_max: float = 1.0) -> Any:
    """equ15 as printed: ``C(N)``.

    Parameters
    ----------
    N : float or array_like
        Rollout length(s) (>= 0; real values allowed for plotting).
    gamma : float
        Discount in (0, 1).
    eps_pi : float
        Policy shift (>= 0).
    eps_m : float
        Model generalisation error (>= 0).
    r_max : float, default 1.0
        Reward bound (> 0).

    Returns
    -------
    float or numpy.ndarray
        ``C(N)``, shape of ``N``.
    """
    g, ep, em = _gamma(gamma), _eps("eps_pi", eps_pi), _eps("eps_m", eps_m)
    rm = _eps("r_max", r_max, strict=True)
    n = _horizon(N)
    c = g ** (n + 1) * ep / (1 - g) ** 2 + ((g**n + 2) * ep + n * (em + 2 * ep)) / (1 - g)
    return _out(2 * rm * c)


def mbpo_bound_derivative(N: Any, gamma: float, eps_pi: float, eps_m: float, r_max: float = 1.0) -> Any:
    """``dC/dN`` of equ15 (closed form).

    Parameters
    ----------
    N : float or array_like
        Rollout length(s).
    gamma : float
        Discount in (0, 1).
    eps_pi : float
        Policy shift.
    eps_m : float
        Model error.
    r_max : float, default 1.0
        Reward bound.

    Returns
    -------
    float or numpy.ndarray
        ``2 r_max e_pi/(1-g)^2 [g^N ln g + (1-g)(2 + e_m/e_pi)]`` written without dividing by ``e_pi``.
    """
    g, ep, em = _gamma(gamma), _eps("eps_pi", eps_pi), _eps("eps_m", eps_m)
    rm = _eps("r_max", r_max, strict=True)
    n = _horizon(N)
    d = (ep * g**n * np.log(g) + (1 - g) * (2 * ep + em)) / (1 - g) ** 2
    return _out(2 * rm * d)


def mbpo_bound_prime(N: Any, gamma: float, eps_pi: float, eps_m_prime: float, r_max: float = 1.0) -> Any:
    """MBPO Thm 4.3 form ``C'(N) = 2 r_max [g^(N+1) e_pi/(1-g)^2 + g^N e_pi/(1-g) + N e_m'/(1-g)]``.

    Parameters
    ----------
    N : float or array_like
        Rollout length(s).
    gamma : float
        Discount in (0, 1).
    eps_pi : float
        Policy shift (>= 0).
    eps_m_prime : float
        Model error under the new policy (>= 0), see :func:`eps_m_prime`.
    r_max : float, default 1.0
        Reward bound.

    Returns
    -------
    float or numpy.ndarray
        ``C'(N)``.
    """
    g, ep, emp = _gamma(gamma), _eps("eps_pi", eps_pi), _eps("eps_m_prime", eps_m_prime)
    rm = _eps("r_max", r_max, strict=True)
    n = _horizon(N)
    c = g ** (n + 1) * ep / (1 - g) ** 2 + g**n * ep / (1 - g) + n * emp / (1 - g)
    return _out(2 * rm * c)


def mbpo_bound_prime_derivative(N: Any, gamma: float, eps_pi: float, eps_m_prime: float, r_max: float = 1.0) -> Any:
    """``dC'/dN`` (closed form): ``2 r_max [e_pi g^N ln g / (1-g)^2 + e_m'/(1-g)]``.

    Parameters
    ----------
    N : float or array_like
        Rollout length(s).
    gamma : float
        Discount in (0, 1).
    eps_pi : float
        Policy shift.
    eps_m_prime : float
        Model error under the new policy.
    r_max : float, default 1.0
        Reward bound.

    Returns
    -------
    float or numpy.ndarray
        The derivative.
    """
    g, ep, emp = _gamma(gamma), _eps("eps_pi", eps_pi), _eps("eps_m_prime", eps_m_prime)
    rm = _eps("r_max", r_max, strict=True)
    n = _horizon(N)
    return _out(2 * rm * (ep * g**n * np.log(g) / (1 - g) ** 2 + emp / (1 - g)))


def equ16_objective(N: Any, gamma: float, eps_pi: float) -> Any:
    """equ16's objective (equ15 with ``e_m`` dropped, without ``2 r_max``).

    ``g^(N+1) e_pi/(1-g)^2 + (g^N + 2N + 2) e_pi/(1-g)``.

    Parameters
    ----------
    N : float or array_like
        Rollout length(s).
    gamma : float
        Discount in (0, 1).
    eps_pi : float
        Policy shift.

    Returns
    -------
    float or numpy.ndarray
        The objective.
    """
    g, ep = _gamma(gamma), _eps("eps_pi", eps_pi)
    n = _horizon(N)
    return _out(g ** (n + 1) * ep / (1 - g) ** 2 + (g**n + 2 * n + 2) * ep / (1 - g))


def argmin_horizon(bound: str, gamma: float, eps_pi: float, eps_m: float, *, n_max: int = 50) -> int:
    """The integer ``N`` in ``1..n_max`` minimising a bound.

    Parameters
    ----------
    bound : {"C", "C_prime", "equ16"}
        ``"C"``: :func:`mbpo_bound` with ``eps_m``; ``"C_prime"``: :func:`mbpo_bound_prime` with ``eps_m`` read as
        ``e_m'``; ``"equ16"``: :func:`equ16_objective` (``eps_m`` ignored).
    gamma : float
        Discount in (0, 1).
    eps_pi : float
        Policy shift.
    eps_m : float
        Model error (``e_m`` or ``e_m'``).
    n_max : int, default 50
        Largest horizon searched.

    Returns
    -------
    int
        The minimiser (the smallest one on ties).
    """
    check_positive("n_max", n_max, integer=True)
    fns = {
        "C": lambda n: mbpo_bound(n, gamma, eps_pi, eps_m),
        "C_prime": lambda n: mbpo_bound_prime(n, gamma, eps_pi, eps_m),
        "equ16": lambda n: equ16_objective(n, gamma, eps_pi),
    }
    if bound not in fns:
        raise ValueError(f"bound must be one of {sorted(fns)}, got {bound!r}")
    ns = np.arange(1, n_max + 1)
    return int(ns[int(np.argmin(fns[bound](ns)))])


def interior_minimum(gamma: float, eps_pi: float, eps_m_prime: float) -> float:
    """The stationary point of ``C'(N)`` over real ``N``: ``N_c = ln(e_m'(1-g) / (e_pi (-ln g))) / ln g``.

    ``C'`` is convex in ``N``, so the best integer horizon is ``floor(N_c)`` or ``ceil(N_c)`` (clamped to >= 1).

    Parameters
    ----------
    gamma : float
        Discount in (0, 1).
    eps_pi : float
        Policy shift (> 0).
    eps_m_prime : float
        Model error under the new policy (> 0).

    Returns
    -------
    float
        ``N_c`` (may be <= 1, then no interior minimum over ``N >= 1``: ``C'`` increases from ``N = 1``).
    """
    g = _gamma(gamma)
    ep = _eps("eps_pi", eps_pi, strict=True)
    emp = _eps("eps_m_prime", eps_m_prime, strict=True)
    return float(np.log(emp * (1 - g) / (ep * (-np.log(g)))) / np.log(g))


def eps_m_prime(eps_m: float, eps_pi: float, slope: float) -> float:
    """Model error under the new policy, first order: ``e_m' = e_m + e_pi de_m'/de_pi``.

    Parameters
    ----------
    eps_m : float
        Model error on the data it was trained on (>= 0).
    eps_pi : float
        Policy shift (>= 0).
    slope : float
        ``de_m'/de_pi`` (>= 0), e.g. from :func:`fit_model_error_slope`.

    Returns
    -------
    float
        ``e_m'``.
    """
    return _eps("eps_m", eps_m) + _eps("eps_pi", eps_pi) * _eps("slope", slope)


def model_error_proxy(predicted: Any, actual: Any, state_scale: Any) -> float:
    """Proxy of ``e_m``: mean over samples of ``|| (s'_pred - s') / scale ||_2`` on held-out transitions.

    Parameters
    ----------
    predicted : array_like
        Predicted next states ``(B, n)``.
    actual : array_like
        True next states ``(B, n)``.
    state_scale : array_like
        Positive per-dimension scale ``(n,)`` (or a scalar), e.g. the data's standard deviation.

    Returns
    -------
    float
        The normalised mean error.
    """
    p = np.asarray(predicted, dtype=float)
    a = np.asarray(actual, dtype=float)
    if p.shape != a.shape or p.ndim != 2:
        raise ValueError(f"predicted and actual must both have shape (B, n), got {p.shape} and {a.shape}")
    scale = np.broadcast_to(np.asarray(state_scale, dtype=float), (p.shape[1],))
    if np.any(scale <= 0) or not np.all(np.isfinite(scale)):
        raise ValueError("state_scale must be positive and finite")
    return float(np.mean(np.linalg.norm((p - a) / scale, axis=1)))


def policy_shift_proxy(actions_new: Any, actions_old: Any, action_range: Any) -> float:
    """Proxy of ``e_pi``: mean over states of ``|| (pi_new(s) - pi_old(s)) / range ||_inf``.

    Parameters
    ----------
    actions_new : array_like
        Actions of the new policy on a set of states ``(B, m)``.
    actions_old : array_like
        Actions of the old policy on the same states ``(B, m)``.
    action_range : array_like
        ``high - low`` per action dimension ``(m,)`` (or a scalar), positive.

    Returns
    -------
    float
        The normalised mean shift, in [0, 1] for actions inside the box.
    """
    p = np.asarray(actions_new, dtype=float)
    q = np.asarray(actions_old, dtype=float)
    if p.shape != q.shape or p.ndim != 2:
        raise ValueError(f"actions_new and actions_old must both have shape (B, m), got {p.shape} and {q.shape}")
    rng = np.broadcast_to(np.asarray(action_range, dtype=float), (p.shape[1],))
    if np.any(rng <= 0) or not np.all(np.isfinite(rng)):
        raise ValueError("action_range must be positive and finite")
    return float(np.mean(np.max(np.abs(p - q) / rng, axis=1)))


def fit_model_error_slope(policy_shifts: Any, model_errors: Any) -> tuple[float, float]:
    """Least-squares line ``model_error = e_m + slope * policy_shift``.

    Parameters
    ----------
    policy_shifts : array_like
        ``e_pi`` proxies of increasingly older data (``(K,)``, K >= 2, not all equal).
    model_errors : array_like
        Model error proxies on that data ``(K,)``.

    Returns
    -------
    tuple of float
        ``(slope, intercept)``.
    """
    x = np.asarray(policy_shifts, dtype=float).reshape(-1)
    y = np.asarray(model_errors, dtype=float).reshape(-1)
    if x.shape != y.shape or x.size < 2:
        raise ValueError("policy_shifts and model_errors must be 1-D of the same length >= 2")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("policy_shifts and model_errors must be finite")
    if np.ptp(x) == 0:
        raise ValueError("policy_shifts must not all be equal")
    slope, intercept = np.polyfit(x, y, 1)
    return float(slope), float(intercept)
