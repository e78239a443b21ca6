"""Standard test problems: the OSQP documentation's quadcopter, python-control's MPT3 aircraft and MPT3 regulation
problem, do-mpc's oscillating masses, a cart-pole.

Each function returns a dict of keyword data for :class:`linear_mpc.LinearMPC` plus the example's initial
state and references, so tests, benchmarks and notebooks share one definition.
"""

from __future__ import annotations

import numpy as np

from linear_mpc.models import discretize

__all__ = ["quadcopter", "aircraft", "cartpole", "mpt3_regulation", "oscillating_masses"]


def quadcopter() -> dict:
    """The linearised quadcopter of the OSQP documentation's MPC example (12 states, 4 inputs, dt = 0.1 s).

    Inputs are deviations from the hover thrust 10.5916; bounds on roll, pitch (``|.| <= pi/6``) and the
    altitude-rate state (>= -1); weights ``Q = diag(0, 0, 10, 10, 10, 10, 0, 0, 0, 5, 5, 5)``, ``R = 0.1 I``,
    ``QN = Q``; reference ``x_ref = e_3`` (state 2 to 1) from ``x0 = 0``.

    Returns
    -------
    dict
        ``A, B, G, E, P, x_min, x_max, u_min, u_max, x0, x_ref``.
    """
    A = np.array(
        [
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0],
            [0.0488, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0016, 0.0, 0.0, 0.0992, 0.0, 0.0],
            [0.0, -0.0488, 0.0, 0.0, 1.0, 0.0, 0.0, -0.0016, 0.0, 0.0, 0.0992, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0992],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [0.9734, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0488, 0.0, 0.0, 0.9846, 0.0, 0.0],
            [0.0, -0.9734, 0.0, 0.0, 0.0, 0.0, 0.0, -0.0488, 0.0, 0.0, 0.9846, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.9846],
        ]
    )
    B = np.array(
        [
            [0.0, -0.0726, 0.0, 0.0726],
            [-0.0726, 0.0, 0.0726, 0.0],
            [-0.0152, 0.0152, -0.0152, 0.0152],
            [0.0, -0.0006, 0.0, 0.0006],
            [0.0006, 0.0, -0.0006, 0.0],
            [0.0106, 0.0106, 0.0106, 0.0106],
            [0.0, -1.4512, 0.0, 1.4512],
            [-1.4512, 0.0, 1.4512, 0.0],
            [-0.3049, 0.3049, -0.3049, 0.3049],
            [0.0, -0.0236, 0.0, 0.0236],
            [0.0236, 0.0, -0.0236, 0.0],
            [0.2107, 0.2107, 0.2107, 0.2107],
        ]
    )
    u0 = 10.5916
    inf = np.inf
    Q = np.diag([0.0, 0.0, 10.0, 10.0, 10.0, 10.0, 0.0, 0.0, 0.0, 5.0, 5.0, 5.0])
    return {
        "A": A,
        "B": B,
        "G": Q,
        "E": 0.1 * np.eye(4),
        "P": Q.copy(),
        "x_min": np.array([-np.pi / 6, -np.pi / 6, -inf, -inf, -inf, -1.0, -inf, -inf, -inf, -inf, -inf, -inf]),
        "x_max": np.array([np.pi / 6, np.pi / 6, inf, inf, inf, inf, inf, inf, inf, inf, inf, inf]),
        "u_min": np.array([9.6, 9.6, 9.6, 9.6]) - u0,
        "u_max": np.array([13.0, 13.0, 13.0, 13.0]) - u0,
        "x0": np.zeros(12),
        "x_ref": np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
    }


def aircraft() -> dict:
    """python-control's MPC aircraft example, the MPT3 regulation problem (5 states, 2 inputs, dt = 0.2 s).

    ``Q = C' diag(10, 10, 10, 10) C``, ``R = diag(3, 2)``, inputs in ``[-5, 5] x [-6, 6]``, the steady state
    ``xd = (I - A)^-1 B ud`` for ``ud = (0.8, -0.3)`` as the reference, from ``x0 = 0``.

    Returns
    -------
    dict
        ``A, B, C, G, E, u_min, u_max, x0, x_ref, u_ref, dt``.
    """
    A = np.array(
        [
            [0.99, 0.01, 0.18, -0.09, 0.0],
            [0.0, 0.94, 0.0, 0.29, 0.0],
            [0.0, 0.14, 0.81, -0.9, 0.0],
            [0.0, -0.2, 0.0, 0.95, 0.0],
            [0.0, 0.09, 0.0, 0.0, 0.9],
        ]
    )
    B = np.array([[0.01, -0.02], [-0.14, 0.0], [0.05, -0.2], [0.02, 0.0], [-0.01, 0.0]])
    C = np.array([[0, 1, 0, 0, -1], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [1, 0, 0, 0, 0]], dtype=float)
    ud = np.array([0.8, -0.3])
    xd = np.linalg.solve(np.eye(5) - A, B @ ud)
    return {
        "A": A,
        "B": B,
        "C": C,
        "G": C.T @ np.diag([10.0, 10.0, 10.0, 10.0]) @ C,
        "E": np.diag([3.0, 2.0]),
        "u_min": np.array([-5.0, -6.0]),
        "u_max": np.array([5.0, 6.0]),
        "x0": np.zeros(5),
        "x_ref": xd,
        "u_ref": ud,
        "dt": 0.2,
    }


def cartpole(dt: float = 0.02) -> dict:
    """The 4-state inverted pendulum on a cart (CartPole-v1 constants), linearised upright, ZOH at ``dt``.

    State ``(x, xdot, theta, thetadot)``, input the force (``|F| <= 10 N``); masscart 1.0, masspole 0.1,
    half-length 0.5, g = 9.8; weights ``G = diag(1, 0.1, 10, 0.1)``, ``E = 0.01``; bounds ``|x| <= 2.4``,
    ``|theta| <= 0.21``; initial state ``(0, 0, 0.1, 0)``.

    Parameters
    ----------
    dt : float, default 0.02
        Sample time.

    Returns
    -------
    dict
        ``A, B, Ac, Bc, G, E, x_min, x_max, u_min, u_max, x0, dt``.
    """
    g, mc, mp, l = 9.8, 1.0, 0.1, 0.5
    mt = mc + mp
    den = l * (4.0 / 3.0 - mp / mt)
    # linearised gym equations: temp = F/mt; th_acc = (g th - F/mt)/den; x_acc = F/mt - mp l th_acc / mt
    Ac = np.zeros((4, 4))
    Bc = np.zeros((4, 1))
    Ac[0, 1] = 1.0
    Ac[2, 3] = 1.0
    Ac[3, 2] = g / den
    Bc[3, 0] = -1.0 / (mt * den)
    Ac[1, 2] = -mp * l * (g / den) / mt
    Bc[1, 0] = 1.0 / mt + mp * l / (mt * mt * den)
    A, B = discretize(Ac, Bc, dt)
    return {
        "A": A,
        "B": B,
        "Ac": Ac,
        "Bc": Bc,
        "G": np.diag([1.0, 0.1, 10.0, 0.1]),
        "E": np.array([[0.01]]),
        "x_min": np.array([-2.4, -np.inf, -0.21, -np.inf]),
        "x_max": np.array([2.4, np.inf, 0.21, np.inf]),
        "u_min": np.array([-10.0]),
        "u_max": np.array([10.0]),
        "x0": np.array([0.0, 0.0, 0.1, 0.0]),
        "dt": dt,
    }


def mpt3_regulation() -> dict:
    """The MPT3 regulation problem of python-control's finite-horizon test (https://www.mpt3.org/UI/RegulationProblem).

    ``A = [[1, 1], [0, 1]]``, ``B = [[1], [0.5]]``, ``|x| <= 5``, ``|u| <= 1``, ``G = P = I``, ``E = 1``, ``N = 4``
    (python-control's 5 time points), from ``x0 = (4, 0)``. Published answer: inputs ``(-1, -1, 0.1393, 0.3361)``
    and cost 32.4898.

    Returns
    -------
    dict
        ``A, B, G, E, P, N, x_min, x_max, u_min, u_max, x0, u_star, cost_star``.
    """
    return {
        "A": np.array([[1.0, 1.0], [0.0, 1.0]]),
        "B": np.array([[1.0], [0.5]]),
        "G": np.eye(2),
        "E": np.eye(1),
        "P": np.eye(2),
        "N": 4,
        "x_min": np.full(2, -5.0),
        "x_max": np.full(2, 5.0),
        "u_min": np.array([-1.0]),
        "u_max": np.array([1.0]),
        "x0": np.array([4.0, 0.0]),
        "u_star": np.array([-1.0, -1.0, 0.1393, 0.3361]),
        "cost_star": 32.4898,
    }


def oscillating_masses(tight: bool = True) -> dict:
    """do-mpc's oscillating masses (its discrete example: 4 states, 1 input, dt = 0.5 s).

    Stage and terminal cost ``sum x^2`` (``G = P = I``), a rate-only input penalty (do-mpc's ``set_rterm(u=1e-4)``:
    ``E = 0``, ``rate_weight = 1e-4``), horizon 7. ``tight=True``: the near-degenerate variant ``|u| <= 0.3``,
    ``|x| <= 0.4853``; else do-mpc's ``|u| <= 0.5``, ``|x| <= (4, 10, 4, 10)``.

    Parameters
    ----------
    tight : bool, default True
        The tightened bounds.

    Returns
    -------
    dict
        ``A, B, G, E, P, N, rate_weight, x_min, x_max, u_min, u_max, dt``.
    """
    x_max = np.full(4, 0.4853) if tight else np.array([4.0, 10.0, 4.0, 10.0])
    u_max = np.array([0.3 if tight else 0.5])
    return {
        "A": np.array([[0.763, 0.460, 0.115, 0.020], [-0.899, 0.763, 0.420, 0.115],
                       [0.115, 0.020, 0.763, 0.460], [0.420, 0.115, -0.899, 0.763]]),
        "B": np.array([[0.014], [0.063], [0.221], [0.367]]),
        "G": np.eye(4),
        "E": np.zeros((1, 1)),
        "P": np.eye(4),
        "N": 7,
        "rate_weight": 1e-4,
        "x_min": -x_max,
        "x_max": x_max,
        "u_min": -u_max,
        "u_max": u_max,
        "dt": 0.5,
    }
