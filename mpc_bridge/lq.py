"""Linear-quadratic ground truth (SPEC section 4).

For ``s' = As + Ba`` with stage cost ``s'Gs + a'Ea`` and discount ``gamma`` every object of the bridge has a
closed form:

- ``P = DARE(sqrt(gamma) A, sqrt(gamma) B, G, E)`` (:meth:`LQProblem.discounted_dare`),
- gain ``K = gamma (E + gamma B'PB)^-1 B'PA`` with ``a = -K s`` (:meth:`LQProblem.gain`),
- cost-to-go ``s'Ps`` and value ``V*(s) = -s'Ps``,
- ``Q*(s, a) = -(s'Gs + a'Ea + gamma (As+Ba)'P(As+Ba))`` in reward form, with ``max_a Q*(s, a) = V*(s)``.

The DARE is solved with :func:`scipy.linalg.solve_discrete_are` (the tests check it against python-control).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from mpc_bridge.bridge import quadratic_form
from mpc_bridge.checks import as_matrix, check_positive_definite, check_symmetric_psd

__all__ = ["LQProblem"]


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


@dataclass(frozen=True, eq=False)
class LQProblem:
    """A discounted linear-quadratic problem and its exact solution.

    Parameters
    ----------
    A : array_like
        State matrix ``(n, n)`` of the discrete dynamics ``s' = As + Ba``.
    B : array_like
        Input matrix ``(n, m)``.
    G : array_like
        State weight ``(n, n)``, symmetric positive semidefinite.
    E : array_like
        Input weight ``(m, m)``, symmetric positive definite.
    gamma : float, default 1.0
        Discount factor in ``(0, 1]``.

    Notes
    -----
    Arrays are validated and stored as float64 copies on construction. The DARE solution is computed
    lazily and cached; an ``(A, B)`` for which the (discounted) DARE has no stabilising solution raises
    ``ValueError`` naming ``(A, B)``.
    """

    A: np.ndarray
    """State matrix ``(n, n)``."""
    B: np.ndarray
    """Input matrix ``(n, m)``."""
    G: np.ndarray
    """State weight ``(n, n)``, symmetric PSD."""
    E: np.ndarray
    """Input weight ``(m, m)``, symmetric PD."""
    gamma: float = 1.0
    """Discount factor in ``(0, 1]``."""
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        A = as_matrix("A", self.A)
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A must be square (n, n), got shape {A.shape}")
        B = as_matrix("B", self.B, n)
        if B.ndim != 2 or B.shape[0] != n:
            raise ValueError(f"B must have shape ({n}, m), got {B.shape}")
        m = B.shape[1]
        G = check_symmetric_psd("G", as_matrix("G", self.G, n, n))
        E = check_positive_definite("E", as_matrix("E", self.E, m, m))
        gamma = self.gamma
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.integer, np.floating)):
            raise ValueError(f"gamma must be a number in (0, 1], got {gamma!r}")
        if not (0.0 < float(gamma) <= 1.0):
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        object.__setattr__(self, "A", A.copy())
        object.__setattr__(self, "B", B.copy())
        object.__setattr__(self, "G", G.copy())
        object.__setattr__(self, "E", E.copy())
        object.__setattr__(self, "gamma", float(gamma))

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    # ------------------------------------------------------------------ closed forms
    def discounted_dare(self) -> np.ndarray:
        """The discounted Riccati solution ``P = DARE(sqrt(gamma) A, sqrt(gamma) B, G, E)``.

        Returns
        -------
        numpy.ndarray
            Symmetric ``(n, n)`` matrix; ``s'Ps`` is the optimal discounted cost-to-go.
        """
        if "P" not in self._cache:
            g = np.sqrt(self.gamma)
            try:
                P = scipy.linalg.solve_discrete_are(g * self.A, g * self.B, self.G, self.E)
            except (np.linalg.LinAlgError, ValueError) as exc:
                raise ValueError(
                    "(A, B) must be stabilisable (with (G, A) detectable) for the discounted DARE to have a "
                    f"stabilising solution: {exc}"
                ) from exc
            if not np.all(np.isfinite(P)):
                raise ValueError("(A, B): the discounted DARE has no finite solution")
            self._cache["P"] = 0.5 * (P + P.T)
        return self._cache["P"].copy()

    @property
    def P(self) -> np.ndarray:
        """Alias of :meth:`discounted_dare`."""
        return self.discounted_dare()

    def gain(self) -> np.ndarray:
        """The optimal gain ``K = gamma (E + gamma B'PB)^-1 B'PA`` (the optimal action is ``a = -K s``).

        Returns
        -------
        numpy.ndarray
            ``(m, n)`` gain.
        """
        if "K" not in self._cache:
            P = self.discounted_dare()
            g = self.gamma
            H = self.E + g * self.B.T @ P @ self.B
            self._cache["K"] = g * np.linalg.solve(H, self.B.T @ P @ self.A)
        return self._cache["K"].copy()

    def optimal_action(self, s: Any) -> np.ndarray:
        """The optimal action ``a* = -K s`` (batched).

        Parameters
        ----------
        s : array_like
            State ``(n,)`` or batch ``(B, n)``.

        Returns
        -------
        numpy.ndarray
            ``(m,)`` or ``(B, m)``.
        """
        s = self._states("s", s)
        return -s @ self.gain().T

    def closed_loop(self) -> np.ndarray:
        """The closed-loop matrix ``A - BK``."""
        return self.A - self.B @ self.gain()

    def cost_to_go(self, x: Any) -> Any:
        """Optimal discounted cost-to-go ``x'Px`` (batched).

        Parameters
        ----------
        x : array_like
            State ``(n,)`` or batch ``(B, n)``.

        Returns
        -------
        float or numpy.ndarray
            Scalar or ``(B,)``.
        """
        return quadratic_form(self.discounted_dare(), self._states("x", x))

    def v_star(self, s: Any) -> Any:
        """Optimal value in reward form ``V*(s) = -s'Ps`` (batched).

        Parameters
        ----------
        s : array_like
            State ``(n,)`` or batch ``(B, n)``.

        Returns
        -------
        float or numpy.ndarray
            Scalar or ``(B,)``.
        """
        return -self.cost_to_go(s)

    def q_star(self, s: Any, a: Any) -> Any:
        """Optimal action value ``Q*(s, a) = -(s'Gs + a'Ea + gamma (As+Ba)'P(As+Ba))`` (batched).

        Parameters
        ----------
        s : array_like
            State ``(n,)`` or batch ``(B, n)``.
        a : array_like
            Action ``(m,)`` or batch ``(B, m)`` (same leading shape as ``s``).

        Returns
        -------
        float or numpy.ndarray
            Scalar or ``(B,)``.
        """
        s = self._states("s", s)
        a = self._actions("a", a)
        nxt = self.step(s, a)
        return self.reward(s, a) - self.gamma * quadratic_form(self.discounted_dare(), nxt)

    # ------------------------------------------------------------------ model pieces (numpy)
    def step(self, s: Any, a: Any) -> np.ndarray:
        """The dynamics ``s' = As + Ba`` (batched).

        Parameters
        ----------
        s : array_like
            State ``(n,)`` or batch ``(B, n)``.
        a : array_like
            Action ``(m,)`` or batch ``(B, m)``.

        Returns
        -------
        numpy.ndarray
            Next state, same shape as ``s``.
        """
        s = self._states("s", s)
        a = self._actions("a", a)
        return s @ self.A.T + a @ self.B.T

    def reward(self, s: Any, a: Any) -> Any:
        """The reward ``r(s, a) = -(s'Gs + a'Ea)`` (batched).

        Parameters
        ----------
        s : array_like
            State ``(n,)`` or batch ``(B, n)``.
        a : array_like
            Action ``(m,)`` or batch ``(B, m)``.

        Returns
        -------
        float or numpy.ndarray
            Scalar or ``(B,)``.
        """
        s = self._states("s", s)
        a = self._actions("a", a)
        return -(quadratic_form(self.G, s) + quadratic_form(self.E, a))

    # ------------------------------------------------------------------ torch model
    def torch_model(
        self, *, terminal: str = "value"
    ) -> tuple[Callable[[Any, Any], Any], Callable[[Any, Any], Any], Callable[[Any], Any]]:
        """Batched torch callables ``(dynamics, reward, terminal_value)`` of the true model.

        Parameters
        ----------
        terminal : {"value"}, default "value"
            ``"value"``: ``terminal_value(s) = -s'Ps`` (equal to ``max_a Q*(s, a)``).

        Returns
        -------
        tuple of callables
            ``dynamics(s, a) -> s'`` ((B, n), (B, m) -> (B, n)), ``reward(s, a) -> r`` (-> (B,)),
            ``terminal_value(s) -> V`` (-> (B,)). Each takes and returns torch tensors; the matrices follow
            the input's dtype and device. They also accept numpy arrays.
        """
        if terminal != "value":
            raise ValueError(f"terminal must be one of ['value'], got {terminal!r}")
        A, B, G, E, P = self.A, self.B, self.G, self.E, self.discounted_dare()

        cache: dict[tuple, Any] = {}  # torch copies of the matrices, one per (name, dtype, device)

        def _mat(name: str, M: np.ndarray, like: Any) -> Any:
            key = (name, like.dtype, like.device)
            if key not in cache:
                import torch

                cache[key] = torch.as_tensor(M, dtype=like.dtype, device=like.device)
            return cache[key]

        def _quad(name: str, M: np.ndarray, x: Any) -> Any:
            if _is_torch(x):
                return ((x @ _mat(name, M, x)) * x).sum(-1)
            return quadratic_form(M, x)

        def dynamics(s: Any, a: Any) -> Any:
            if _is_torch(s):
                return s @ _mat("A", A, s).T + a @ _mat("B", B, a).T
            return s @ A.T + a @ B.T

        def reward(s: Any, a: Any) -> Any:
            return -(_quad("G", G, s) + _quad("E", E, a))

        def terminal_value(s: Any) -> Any:
            return -_quad("P", P, s)

        return dynamics, reward, terminal_value

    # ------------------------------------------------------------------ helpers
    def _states(self, name: str, s: Any) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if s.ndim not in (1, 2) or s.shape[-1] != self.n:
            raise ValueError(f"{name} must have shape ({self.n},) or (B, {self.n}), got {s.shape}")
        return s

    def _actions(self, name: str, a: Any) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        if a.ndim not in (1, 2) or a.shape[-1] != self.m:
            raise ValueError(f"{name} must have shape ({self.m},) or (B, {self.m}), got {a.shape}")
        return a
