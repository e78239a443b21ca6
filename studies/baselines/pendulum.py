"""Classical baselines for Pendulum-v1: linear MPC near upright, successive-linearisation MPC and NMPC swing-up.

Three controllers from :mod:`linear_mpc`, all on the known model :mod:`mpc_bridge.dynamics.pendulum`:

- **Linear MPC near upright** (:func:`make_upright_mpc`): :class:`linear_mpc.LinearMPC` on the upright
  linearisation of the env's step in the state ``(theta, theta_dot)`` (``theta`` wrapped to ``(-pi, pi]`` by
  :func:`~mpc_bridge.dynamics.pendulum.obs_to_state`), the env's own weights ``G = diag(1, 0.1)``,
  ``E = 0.001``, DARE terminal cost, ``|u| <= 2``. It only makes sense from states near upright
  (:func:`near_upright_options`): gravity beats the 2 N m torque beyond ``asin(6/15) = 0.41`` rad.
- **Swing-up** by successive linearisation (:func:`make_swingup_slmpc`,
  :class:`linear_mpc.SuccessiveLinearizationMPC`) and by CasADi + IPOPT NMPC (:func:`make_swingup_nmpc`,
  :class:`linear_mpc.NonlinearMPC`), both on the exact step in observation coordinates
  ``z = (cos theta, sin theta, theta_dot)`` (:func:`~mpc_bridge.dynamics.pendulum.step_obs`): no angle
  wrap-around, and the quadratic cost about ``z_ref = (1, 0, 0)`` with ``G = diag(1, 1, 0.1)`` is
  ``2 (1 - cos theta) + 0.1 theta_dot^2`` (``~ theta^2`` near upright, like the env's reward). The terminal
  weight is the upright DARE solution of the ``(theta, theta_dot)`` problem placed on ``(sin theta, theta_dot)``
  (the linearisation in ``z`` has an uncontrollable unit mode along ``cos theta``, so ``P="dare"`` cannot be
  used there).

A swing-up from rest at the bottom is a non-convex problem whose local optima differ by the direction and
number of pumps. :class:`MultiStartMPC` therefore starts every episode from several initial input guesses
(constant torques ``-2, 0, 2`` by default), scores each plan by the true nonlinear cost of its rollout and keeps
the best candidate (each candidate warm-starts itself from its shifted plan); every ``restart_every`` steps (20 by
default) the other candidates are restarted from the current state and may take over. Successive linearisation
stays local all the same: it can settle on holding the pendulum below the horizontal at full torque.

Run ``python -m studies.baselines.measure`` for the 100-episode numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from linear_mpc import LinearMPC, NonlinearMPC, SuccessiveLinearizationMPC
from linear_mpc.multistart import MultiStartMPC
from mpc_bridge.adapters import ClipToBox, PolicyController
from mpc_bridge.checks import check_choice, check_positive, reject_unknown
from mpc_bridge.dynamics import pendulum
from mpc_bridge.evaluation import EpisodeRecord, EvaluationResult, evaluate
from mpc_bridge.lq import LQProblem

__all__ = [
    "PendulumMPCSettings",
    "MultiStartMPC",
    "near_upright_options",
    "make_upright_mpc",
    "make_swingup_slmpc",
    "make_swingup_nmpc",
    "upright_at_end",
    "evaluate_pendulum_baseline",
    "METHODS",
]

METHODS = ("linear-upright", "slmpc-swingup", "nmpc-swingup")
"""Baselines :func:`evaluate_pendulum_baseline` runs."""

Z_REF = np.array([1.0, 0.0, 0.0])
"""Upright in observation coordinates."""


@dataclass(frozen=True)
class PendulumMPCSettings:
    """Settings of the Pendulum MPCs (validated on construction)."""

    horizon: int = 60
    """Prediction horizon ``N`` of the NMPC (steps of 0.05 s); a swing-up needs about 3 s."""
    sl_horizon: int = 30
    """Horizon of the successive-linearisation MPC: one linearisation along a 3 s plan is poor, and 1.5 s does
    better (measured on 8 starts: mean return -191 at 30 against -467 at 60 and -827 at 20)."""
    angle_weight: float = 1.0
    """Weight on ``theta^2`` (upright MPC) or on ``(cos theta - 1)^2 + sin^2 theta`` (swing-up MPCs)."""
    speed_weight: float = 0.1
    """Weight on ``theta_dot^2`` (the env's 0.1)."""
    input_weight: float = 0.001
    """Weight on ``u^2`` (the env's 0.001)."""
    guesses: tuple[float, ...] = (-2.0, 0.0, 2.0)
    """Constant-torque initial guesses of :class:`MultiStartMPC` at the start of an episode."""
    iterations: int = 1
    """Linearise-solve iterations per step of the successive-linearisation MPC."""
    restart_every: int | None = 20
    """:class:`MultiStartMPC` re-runs its candidates every this many steps (None: only at an episode's start).

    Every 20 steps (1 s) rescues the NMPC from plans that hold the pendulum below the horizontal with full torque
    (measured on 100 episodes: 3 such stalls without restarts)."""
    solver: str = "osqp"
    """QP backend of LinearMPC / SuccessiveLinearizationMPC: ``"osqp"``, ``"daqp"`` or ``"casadi"``."""

    def __post_init__(self) -> None:
        check_positive("horizon", self.horizon, integer=True)
        check_positive("sl_horizon", self.sl_horizon, integer=True)
        check_positive("angle_weight", self.angle_weight)
        check_positive("speed_weight", self.speed_weight, strict=False)
        check_positive("input_weight", self.input_weight)
        check_positive("iterations", self.iterations, integer=True)
        if self.restart_every is not None:
            check_positive("restart_every", self.restart_every, integer=True)
        g = np.asarray(self.guesses, dtype=float)
        if g.ndim != 1 or g.size == 0 or np.any(np.abs(g) > pendulum.MAX_TORQUE) or not np.all(np.isfinite(g)):
            raise ValueError(f"guesses must be a non-empty tuple of torques in [-2, 2], got {self.guesses!r}")
        check_choice("solver", self.solver, ("osqp", "daqp", "casadi"))


def near_upright_options(theta: float = 0.2, theta_dot: float = 0.5) -> dict[str, float]:
    """Reset options of Pendulum-v1 for starts near upright: ``theta ~ U(-theta, theta)``, ``theta_dot`` likewise.

    Parameters
    ----------
    theta : float, default 0.2
        Half-width of the initial angle (rad).
    theta_dot : float, default 0.5
        Half-width of the initial angular velocity (rad/s).

    Returns
    -------
    dict
        ``{"x_init": theta, "y_init": theta_dot}`` (Pendulum-v1's reset options).
    """
    check_positive("theta", theta)
    check_positive("theta_dot", theta_dot, strict=False)
    return {"x_init": float(theta), "y_init": float(theta_dot)}


def _weights(s: PendulumMPCSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A, B = pendulum.linearize()
    G2 = np.diag([s.angle_weight, s.speed_weight])
    E = np.array([[s.input_weight]])
    P2 = LQProblem(A, B, G2, E).discounted_dare()
    return G2, E, P2


def make_upright_mpc(settings: PendulumMPCSettings | None = None, *, horizon: int | None = None) -> PolicyController:
    """Linear MPC on the upright linearisation (a Controller for Pendulum-v1 observations).

    Parameters
    ----------
    settings : PendulumMPCSettings, optional
        Weights and backend.
    horizon : int, optional
        Overrides ``settings.horizon`` (a short horizon, e.g. 20, is plenty near upright).

    Returns
    -------
    PolicyController
        Observation -> ``(theta, theta_dot)`` -> LinearMPC -> torque clipped to ``[-2, 2]``.
    """
    s = settings or PendulumMPCSettings()
    N = s.horizon if horizon is None else check_positive("horizon", horizon, integer=True)
    A, B = pendulum.linearize()
    G2, E, _ = _weights(s)
    mpc = LinearMPC((A, B), G2, E, N, P="dare", u_min=-pendulum.MAX_TORQUE, u_max=pendulum.MAX_TORQUE, solver=s.solver)
    return PolicyController(mpc, obs_to_state=pendulum.obs_to_state, action_map=_torque_map())


def _torque_map() -> ClipToBox:
    return ClipToBox([-pendulum.MAX_TORQUE], [pendulum.MAX_TORQUE], dtype=np.float32)


def _z_weights(s: PendulumMPCSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    _, E, P2 = _weights(s)
    G3 = np.diag([s.angle_weight, s.angle_weight, s.speed_weight])
    P3 = np.zeros((3, 3))
    P3[1:, 1:] = P2
    return G3, E, P3


def _z_model(z: Any, u: Any) -> Any:
    return pendulum.step_obs(z, u, clip=False)


def plan_cost(z0: np.ndarray, u: np.ndarray, G: np.ndarray, E: np.ndarray, P: np.ndarray) -> float:
    """True cost of an input plan: roll the exact (clipped) model out and sum the quadratic cost about upright.

    Parameters
    ----------
    z0 : numpy.ndarray
        Initial observation-coordinate state ``(3,)``.
    u : numpy.ndarray
        Plan ``(N, 1)``.
    G, E, P : numpy.ndarray
        Stage, input and terminal weights (about ``Z_REF``).

    Returns
    -------
    float
        ``sum_k (z_k - z_ref)'G(z_k - z_ref) + u_k'E u_k + (z_N - z_ref)'P(z_N - z_ref)``.
    """
    z = np.asarray(z0, dtype=float)
    total = 0.0
    for uk in np.asarray(u, dtype=float).reshape(-1, 1):
        d = z - Z_REF
        total += float(d @ G @ d + uk @ E @ uk)
        z = pendulum.step_obs(z, uk)
    d = z - Z_REF
    return total + float(d @ P @ d)


def _scorer(s: PendulumMPCSettings) -> Callable[[np.ndarray, np.ndarray], float]:
    G3, E, P3 = _z_weights(s)
    return lambda z, u: plan_cost(z, u, G3, E, P3)


def make_swingup_slmpc(settings: PendulumMPCSettings | None = None) -> MultiStartMPC:
    """Successive-linearisation MPC swing-up in observation coordinates, multi-started.

    One :class:`linear_mpc.SuccessiveLinearizationMPC` per initial guess ``g`` (its first plan is the constant
    ``u = g``), torque bounded to ``[-2, 2]``.

    Parameters
    ----------
    settings : PendulumMPCSettings, optional
        Horizon, weights, guesses, iterations, backend.

    Returns
    -------
    MultiStartMPC
        A Controller for Pendulum-v1 (the observation is the model state).
    """
    s = settings or PendulumMPCSettings()
    G3, E, P3 = _z_weights(s)
    cands = [
        SuccessiveLinearizationMPC(
            _z_model,
            G3,
            E,
            s.sl_horizon,
            P3,
            n=3,
            m=1,
            x_ref=Z_REF,
            x_lin=Z_REF,
            u_lin=[g],
            u_min=-pendulum.MAX_TORQUE,
            u_max=pendulum.MAX_TORQUE,
            iterations=s.iterations,
            solver=s.solver,
            fallback="shift",
        )
        for g in s.guesses
    ]
    return MultiStartMPC(cands, _scorer(s), action_map=_torque_map(), restart_every=s.restart_every)


def make_swingup_nmpc(settings: PendulumMPCSettings | None = None) -> MultiStartMPC:
    """CasADi + IPOPT NMPC swing-up in observation coordinates, multi-started.

    One :class:`linear_mpc.NonlinearMPC` per initial guess ``g``: at an episode's first step it is primed by a
    solve with input reference ``g`` (which makes the constant ``g`` its initial guess and shifts the cost by at
    most ``0.001 * 16`` per step), then solved with the true cost; later steps warm-start from the shifted plan.

    Parameters
    ----------
    settings : PendulumMPCSettings, optional
        Horizon, weights, guesses.

    Returns
    -------
    MultiStartMPC
        A Controller for Pendulum-v1.
    """
    s = settings or PendulumMPCSettings()
    G3, E, P3 = _z_weights(s)
    cands = [
        NonlinearMPC(
            _z_model, G3, E, s.horizon, P3, n=3, m=1, x_ref=Z_REF, u_min=-pendulum.MAX_TORQUE, u_max=pendulum.MAX_TORQUE
        )
        for _ in s.guesses
    ]
    prime = [(lambda c, x, g=g: c.solve(x, u_ref=[g])) for g in s.guesses]
    return MultiStartMPC(cands, _scorer(s), prime=prime, action_map=_torque_map(), restart_every=s.restart_every)


def upright_at_end(episode: EpisodeRecord, *, angle: float = 0.1, speed: float = 0.5) -> bool:
    """Success of a Pendulum episode: upright at the end (``|theta| < angle``, ``|theta_dot| < speed``).

    Parameters
    ----------
    episode : EpisodeRecord
        A finished episode.
    angle : float, default 0.1
        Angle tolerance (rad).
    speed : float, default 0.5
        Speed tolerance (rad/s).

    Returns
    -------
    bool
        Whether the final observation is upright and slow.
    """
    theta, theta_dot = pendulum.obs_to_state(episode.last_obs)
    return bool(abs(theta) < angle and abs(theta_dot) < speed)


def evaluate_pendulum_baseline(
    method: str,
    episodes: int = 100,
    seed: int = 0,
    settings: PendulumMPCSettings | None = None,
    **kwargs: Any,
) -> EvaluationResult:
    """Evaluate one Pendulum baseline with the harness.

    Parameters
    ----------
    method : {"linear-upright", "slmpc-swingup", "nmpc-swingup"}
        ``"linear-upright"`` starts from :func:`near_upright_options` (horizon 20 unless ``settings`` says
        otherwise); the swing-ups start from the env's own initial distribution (``theta ~ U(-pi, pi)``,
        ``theta_dot ~ U(-1, 1)``).
    episodes : int, default 100
        Number of episodes.
    seed : int, default 0
        Evaluation seed.
    settings : PendulumMPCSettings, optional
        Controller settings.
    **kwargs
        ``upright_options`` (dict) overrides the near-upright reset options; nothing else is accepted.

    Returns
    -------
    EvaluationResult
        Success is :func:`upright_at_end`.
    """
    reject_unknown("evaluate_pendulum_baseline", kwargs, ("upright_options",))
    check_choice("method", method, METHODS)
    options = None
    if method == "linear-upright":
        ctrl = make_upright_mpc(settings, horizon=None if settings else 20)
        options = kwargs.get("upright_options") or near_upright_options()
        label = "LinearMPC near upright"
    elif method == "slmpc-swingup":
        ctrl = make_swingup_slmpc(settings)
        label = "SL-MPC swing-up"
    else:
        ctrl = make_swingup_nmpc(settings)
        label = "NMPC swing-up"
    return evaluate(
        ctrl, "Pendulum-v1", episodes=episodes, seed=seed, options=options, success_fn=upright_at_end, label=label
    )
