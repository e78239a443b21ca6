"""``mpc_bridge/LinearQuadratic-v0``: a linear system with a quadratic cost, as a gymnasium env.

Dynamics ``s' = As + Ba``, reward ``-(s'Gs + a'Ea)`` of the state *before* the step and the applied action,
observation = state (float64). The exact solution of the problem is exposed as ``env.unwrapped.problem``
(an :class:`mpc_bridge.lq.LQProblem`), so learned methods can be checked against ``P``, ``K``, ``V*`` and ``Q*``.

Rules (all documented choices):

- **Actions.** A wrong shape or a non-finite entry raises ``ValueError``. With bounds ``u_min``/``u_max`` the
  action space is that box and out-of-box actions are **clipped** to it; the reward uses the clipped action and
  ``info["action_clipped"]`` says whether clipping happened. Without bounds the action space is unbounded.
- **State bounds.** ``x_min``/``x_max`` with ``state_bounds="terminate"`` (default): the step whose next state
  leaves the box terminates (the next state is returned as is, ``info["violation"]`` is true). With
  ``state_bounds="clip"`` the next state is clipped into the box and the episode goes on
  (``info["violation"]`` reports the clipping).
- **Time limit.** The env truncates itself after ``max_steps`` steps (``truncated=True``, never
  ``terminated``); the registration adds no ``TimeLimit``.
- **Initial state.** Uniform on ``[init_low, init_high]`` (default ``[-1, 1]^n``), or ``init_fn(rng)``
  returning a state, drawn from the env's ``np_random``; ``reset(options={"state": s0})`` starts at ``s0``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mpc_bridge.checks import as_vector, check_choice, check_positive
from mpc_bridge.lq import LQProblem

__all__ = ["LinearQuadraticEnv"]


class LinearQuadraticEnv(gym.Env):
    """Discrete-time linear system ``s' = As + Ba`` with reward ``-(s'Gs + a'Ea)``.

    Parameters
    ----------
    A : array_like
        State matrix ``(n, n)``.
    B : array_like
        Input matrix ``(n, m)``.
    G : array_like
        State weight ``(n, n)``, symmetric PSD.
    E : array_like
        Input weight ``(m, m)``, symmetric PD.
    gamma : float, default 1.0
        Discount of the ground-truth problem ``env.problem`` (the env's rewards are undiscounted).
    x_min, x_max : array_like, optional
        State box (scalars broadcast). See ``state_bounds``.
    state_bounds : {"terminate", "clip"}, default "terminate"
        What leaving the state box does.
    u_min, u_max : array_like, optional
        Action box (scalars broadcast); actions are clipped to it.
    init_low, init_high : array_like, default -1 and 1
        Uniform initial-state box (scalars broadcast); ignored when ``init_fn`` is given.
    init_fn : callable, optional
        ``init_fn(rng) -> s0`` with ``rng`` the env's ``numpy.random.Generator``.
    max_steps : int, default 200
        Episode length after which the env truncates.
    render_mode : None
        No rendering; only ``None`` is accepted.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        A: Any,
        B: Any,
        G: Any,
        E: Any,
        *,
        gamma: float = 1.0,
        x_min: Any = None,
        x_max: Any = None,
        state_bounds: str = "terminate",
        u_min: Any = None,
        u_max: Any = None,
        init_low: Any = -1.0,
        init_high: Any = 1.0,
        init_fn: Callable[[np.random.Generator], Any] | None = None,
        max_steps: int = 200,
        render_mode: str | None = None,
    ) -> None:
        self.problem = LQProblem(A, B, G, E, gamma=gamma)
        n, m = self.problem.n, self.problem.m
        self.state_bounds = check_choice("state_bounds", state_bounds, ["terminate", "clip"])
        self.x_min = self._bound("x_min", x_min, n, -np.inf)
        self.x_max = self._bound("x_max", x_max, n, np.inf)
        if np.any(self.x_min > self.x_max):
            raise ValueError("x_min must be <= x_max elementwise")
        self.u_min = self._bound("u_min", u_min, m, -np.inf)
        self.u_max = self._bound("u_max", u_max, m, np.inf)
        if np.any(self.u_min > self.u_max):
            raise ValueError("u_min must be <= u_max elementwise")
        if init_fn is not None and not callable(init_fn):
            raise ValueError(f"init_fn must be callable(rng) -> state, got {type(init_fn).__name__}")
        self.init_fn = init_fn
        self.init_low = as_vector("init_low", init_low, n)
        self.init_high = as_vector("init_high", init_high, n)
        if np.any(self.init_low > self.init_high):
            raise ValueError("init_low must be <= init_high elementwise")
        self.max_steps = check_positive("max_steps", max_steps, integer=True)
        if render_mode is not None:
            raise ValueError(f"render_mode must be one of [None], got {render_mode!r}")
        self.render_mode = render_mode

        self.action_space = spaces.Box(self.u_min, self.u_max, shape=(m,), dtype=np.float64)
        if self.state_bounds == "clip":
            self.observation_space = spaces.Box(self.x_min, self.x_max, shape=(n,), dtype=np.float64)
        else:
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self.state: np.ndarray | None = None
        self._steps = 0

    @staticmethod
    def _bound(name: str, value: Any, size: int, default: float) -> np.ndarray:
        if value is None:
            return np.full(size, default)
        arr = as_vector(name, value, size, finite=False)
        if np.any(np.isnan(arr)):
            raise ValueError(f"{name} must not contain NaN")
        return arr

    def _initial_state(self) -> np.ndarray:
        n = self.problem.n
        if self.init_fn is not None:
            s0 = self.init_fn(self.np_random)
            return as_vector("init_fn(rng)", s0, n).copy()
        return self.np_random.uniform(self.init_low, self.init_high).astype(np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode.

        Parameters
        ----------
        seed : int, optional
            Seeds the env's random generator.
        options : dict, optional
            ``{"state": s0}`` starts at ``s0`` instead of drawing the initial state.

        Returns
        -------
        tuple
            ``(observation, info)`` with ``info["state"]``.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        state = options.pop("state", None)
        if options:
            raise ValueError(f"options must only contain ['state'], got {sorted(options)}")
        self.state = self._initial_state() if state is None else as_vector("options['state']", state, self.problem.n)
        self.state = np.array(self.state, dtype=np.float64)
        self._steps = 0
        return self.state.copy(), {"state": self.state.copy()}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` (clipped to the action box) for one step.

        Parameters
        ----------
        action : array_like
            Action ``(m,)`` (a scalar is accepted when ``m == 1``).

        Returns
        -------
        tuple
            ``(observation, reward, terminated, truncated, info)``; ``info`` has ``state``,
            ``action`` (the applied action), ``action_clipped`` and ``violation``.
        """
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        m = self.problem.m
        a = np.asarray(action, dtype=float)
        if a.ndim == 0 and m == 1:
            a = a.reshape(1)
        if a.shape != (m,):
            raise ValueError(f"action must have shape ({m},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action must have finite entries (no NaN or inf)")
        applied = np.clip(a, self.u_min, self.u_max)
        clipped = bool(np.any(applied != a))
        s = self.state
        reward = float(self.problem.reward(s, applied))
        nxt = self.problem.step(s, applied)
        outside = bool(np.any(nxt < self.x_min) or np.any(nxt > self.x_max))
        terminated = False
        if outside and self.state_bounds == "clip":
            nxt = np.clip(nxt, self.x_min, self.x_max)
        elif outside:
            terminated = True
        self.state = nxt
        self._steps += 1
        truncated = (not terminated) and self._steps >= self.max_steps
        info = {"state": nxt.copy(), "action": applied, "action_clipped": clipped, "violation": outside}
        return nxt.copy(), reward, terminated, truncated, info
