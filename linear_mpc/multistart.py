"""Multi-start MPC: several candidates from different initial guesses, the one whose plan costs least drives.

A nonlinear MPC (IPOPT, or successive linearisation) finds a local optimum near its initial guess; a swing-up has
several (push left first, push right first, ...). :class:`MultiStartMPC` solves each candidate from its own guess
at an episode's start (and every ``restart_every`` steps), scores each plan with a cost function of the caller's
(usually the plan's cost rolled out on the model), and follows the best candidate until the next restart.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from linear_mpc.errors import MPCError
from mpc_bridge.checks import check_positive

__all__ = ["MultiStartMPC"]


class MultiStartMPC:
    """Run several MPC candidates from different initial guesses and follow the one whose plan costs least.

    At the first step of an episode (and every ``restart_every`` steps, if given) every candidate is reset,
    primed and solved from the current state; the active candidate (if any) instead continues from its own warm
    start. Each plan is scored by ``cost_fn`` and the best candidate drives the system until the next restart.

    Parameters
    ----------
    candidates : sequence
        MPC objects with ``solve(x) -> result`` (``result.u`` the plan) and ``reset()``.
    cost_fn : callable
        ``cost_fn(x, u_plan) -> float``, the score of a plan (lower is better).
    prime : sequence of callables, optional
        ``prime[i](candidate, x)`` is called after ``reset`` and before the scored solve of candidate ``i`` (e.g. a
        solve from a chosen initial guess).
    obs_to_state : callable, optional
        Observation to the candidates' state; default a float64 copy.
    action_map : callable, optional
        Planned input to env action; default identity.
    restart_every : int, optional
        Re-run the candidates every this many steps (``None``: only at the first step).

    Attributes
    ----------
    active : int or None
        Index of the candidate in use.
    switches : int
        How often a restart changed the active candidate (episodes' first choices not counted).
    fallbacks : int
        Steps whose plan came from a solver's opt-in fallback (``result.fallback`` set).
    last_scores : list of float
        The candidates' scores at the last restart (``inf`` for a failed solve).
    failures : int
        Candidate solves that raised :class:`linear_mpc.MPCError` at a restart (that candidate sat the round out).
    """

    def __init__(
        self,
        candidates: Sequence[Any],
        cost_fn: Callable[[np.ndarray, np.ndarray], float],
        prime: Sequence[Callable[[Any, np.ndarray], Any] | None] | None = None,
        obs_to_state: Callable[[Any], np.ndarray] | None = None,
        action_map: Callable[[Any], Any] | None = None,
        restart_every: int | None = None,
    ) -> None:
        if len(candidates) == 0:
            raise ValueError("candidates must hold at least one MPC")
        self.candidates = list(candidates)
        self.cost_fn = cost_fn
        self.prime = list(prime) if prime is not None else [None] * len(self.candidates)
        if len(self.prime) != len(self.candidates):
            raise ValueError(f"prime must have one entry per candidate ({len(self.candidates)}), got {len(self.prime)}")
        if restart_every is not None:
            check_positive("restart_every", restart_every, integer=True)
        self.restart_every = restart_every
        self.obs_to_state = obs_to_state
        self.action_map = action_map
        self.active: int | None = None
        self.switches = 0
        self.fallbacks = 0
        self.failures = 0
        self.last_scores: list[float] = []
        self._k = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the chosen candidate and every warm start.

        Parameters
        ----------
        seed : int, optional
            Ignored (the controllers are deterministic).
        """
        self.active = None
        self._k = 0
        for c in self.candidates:
            c.reset()

    def act(self, obs: Any) -> Any:
        """The first input of the best candidate's plan.

        Parameters
        ----------
        obs : array_like
            Env observation.

        Returns
        -------
        numpy.ndarray
            The action.
        """
        x = np.array(obs, dtype=float) if self.obs_to_state is None else self.obs_to_state(obs)
        restart = self.active is None or (self.restart_every is not None and self._k % self.restart_every == 0)
        if restart:
            results, scores = [], []
            for i, (c, p) in enumerate(zip(self.candidates, self.prime)):
                try:
                    if i != self.active:
                        c.reset()
                        if p is not None:
                            p(c, x)
                    res = c.solve(x)
                except MPCError as exc:  # a candidate that cannot solve from here is out of this round
                    results.append(exc)
                    scores.append(np.inf)
                    self.failures += 1
                    continue
                results.append(res)
                scores.append(float(self.cost_fn(x, res.u)))
            if not np.isfinite(scores).any():
                raise results[0]
            self.last_scores = scores
            best = int(np.argmin(scores))
            if self.active is not None and best != self.active:
                self.switches += 1
            self.active = best
            res = results[best]
        else:
            res = self.candidates[self.active].solve(x)
        self._k += 1
        if getattr(res, "fallback", None):
            self.fallbacks += 1
        u = np.array(res.u[0], dtype=float)
        return u if self.action_map is None else self.action_map(u)
