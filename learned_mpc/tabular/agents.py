"""Tabular learners: Q-learning, n-step TD, Dyna-Q and Dyna-MPC, with compute accounting.

Every learner follows one protocol, driven by the training loop (:mod:`learned_mpc.tabular.training`):
``a = agent.start(s)`` at the start of an episode, then ``a = agent.step(r, s_next, terminated, truncated)``
after each real step, which learns from the step and returns the next action (``None`` once the episode is
over). ``agent.act(s)`` is the greedy policy (the ``Controller`` protocol), ``agent.explore(s)`` the ε-greedy
behaviour policy. Termination and truncation are kept apart: a truncated episode's targets bootstrap from
the last state, a terminated one's do not.

Compute accounting: :attr:`TabularAgent.value_updates` counts Q-table writes (real and planning updates),
:attr:`TabularAgent.model_lookups` counts outcome reads of the tabular model.

Greedy actions break ties by the lowest action index (deterministic, no random draw); the behaviour policy
breaks ties uniformly at random, with the run's generator.
"""

from __future__ import annotations

import math

import numpy as np

from learned_mpc.tabular.config import TabularConfig
from learned_mpc.tabular.model import TabularModel

__all__ = [
    "TabularAgent",
    "QLearning",
    "NStepTD",
    "DynaQ",
    "DynaMPC",
    "model_target",
    "make_agent",
]


def model_target(
    q: np.ndarray,
    model: TabularModel,
    s: int,
    a: int,
    horizon: int,
    gamma: float,
    first: tuple[float, int, bool] | None = None,
) -> tuple[float, int]:
    """The N-step model-predicted target of ``(s, a)`` (equ12 with n = 0, tabular form).

    The rollout starts with ``(r_0, s_1, d_0)``, the outcome of ``(s, a)``: ``first`` if given (a real
    transition), else the model's. For ``i = 1, ..., N-1`` it continues on the model with the greedy policy,
    ``a_i = argmax_a Q(s_i, a)``, ``(r_i, s_{i+1}, d_i) = model(s_i, a_i)``, and stops early

    * after a terminal step ``d_{i-1}``: ``y = sum_{j<i} γ^j r_j`` (no bootstrap);
    * at an unvisited pair ``(s_i, a_i)``, which is never read: ``y = sum_{j<i} γ^j r_j + γ^i max_a Q(s_i, a)``.

    A full rollout gives ``y = sum_{j=0}^{N-1} γ^j r_j + γ^N max_a Q(s_N, a)`` (no bootstrap if ``d_{N-1}``).
    With N = 1 this is the one-step Q-learning / Dyna-Q target ``r_0 + γ max_a Q(s_1, a)``.

    Parameters
    ----------
    q : numpy.ndarray
        Q table, shape ``(n_states, n_actions)``.
    model : TabularModel
        The tabular model; only visited pairs are read.
    s, a : int
        The pair whose target is computed. Without ``first`` it must be visited.
    horizon : int
        N >= 1.
    gamma : float
        Discount factor.
    first : tuple, optional
        ``(r, s_next, terminated)`` of a real transition from ``(s, a)``, used instead of the model's.

    Returns
    -------
    tuple
        ``(target, steps)``: the target and the number of reward terms it sums (1..N).
    """
    if first is None:
        r, s1, done = model.lookup(s, a)
    else:
        r, s1, done = first
    target = r
    discount = 1.0
    steps = 1
    state = s1
    visited = model.visited
    while steps < horizon and not done:
        row = q[state]
        action = int(row.argmax())
        if not visited[state, action]:
            break
        discount *= gamma
        r, state, done = model.lookup(state, action)
        target += discount * r
        steps += 1
    if not done:
        target += discount * gamma * float(q[state].max())
    return target, steps


class TabularAgent:
    """Base of the tabular learners: Q table, policies and counters.

    Parameters
    ----------
    config : TabularConfig
        The learner's settings.
    n_states, n_actions : int
        Sizes of the discrete observation and action spaces.
    rng : numpy.random.Generator
        The run's one generator (exploration, tie-breaking, planning samples).
    """

    def __init__(self, config: TabularConfig, n_states: int, n_actions: int, rng: np.random.Generator) -> None:
        if not isinstance(config, TabularConfig):
            raise ValueError(f"config must be a TabularConfig, got {type(config).__name__}")
        self.config = config
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.rng = rng
        self.q = np.full((self.n_states, self.n_actions), config.q_init, dtype=float)
        self.value_updates = 0
        """Q-table writes so far."""
        self.model: TabularModel | None = None
        self._s: int | None = None
        self._a: int | None = None

    @property
    def model_lookups(self) -> int:
        """Model outcome reads so far (0 for the model-free learners)."""
        return 0 if self.model is None else self.model.lookups

    # -- policies ---------------------------------------------------------------------------------------
    def act(self, obs: int) -> int:
        """Greedy action ``argmax_a Q(obs, a)`` (lowest index on ties).

        Parameters
        ----------
        obs : int
            The state.

        Returns
        -------
        int
            The greedy action.
        """
        return int(self.q[int(obs)].argmax())

    def reset(self, seed: int | None = None) -> None:
        """Forget the current episode.

        Parameters
        ----------
        seed : int, optional
            If given, the generator is replaced with ``numpy.random.default_rng(seed)``.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._s = self._a = None

    def explore(self, s: int) -> int:
        """ε-greedy behaviour action (greedy ties broken uniformly at random).

        Parameters
        ----------
        s : int
            The state.

        Returns
        -------
        int
            A uniformly random action with probability ε, else a greedy one.
        """
        rng = self.rng
        if self.config.epsilon > 0 and rng.random() < self.config.epsilon:
            return int(rng.integers(self.n_actions))
        row = self.q[s].tolist()
        best = max(row)
        ties = [i for i, v in enumerate(row) if v == best]
        return ties[0] if len(ties) == 1 else ties[int(rng.integers(len(ties)))]

    # -- learning ---------------------------------------------------------------------------------------
    def _update(self, s: int, a: int, target: float) -> None:
        self.q[s, a] += self.config.alpha * (target - self.q[s, a])
        self.value_updates += 1

    def start(self, s: int) -> int:
        """Begin an episode at state ``s`` and return the first action.

        Parameters
        ----------
        s : int
            The initial state.

        Returns
        -------
        int
            The behaviour action at ``s``.
        """
        self.reset()
        self._s = int(s)
        self._a = self.explore(self._s)
        return self._a

    def step(self, r: float, s_next: int, terminated: bool, truncated: bool) -> int | None:
        """Learn from the real step taken with the last returned action; return the next action.

        Parameters
        ----------
        r : float
            The reward of the step.
        s_next : int
            The state reached.
        terminated : bool
            ``s_next`` is terminal: no bootstrap from it.
        truncated : bool
            The episode is cut here (time limit or budget) without ``s_next`` being terminal: targets
            bootstrap from ``s_next``.

        Returns
        -------
        int or None
            The next behaviour action, or ``None`` when the episode is over.
        """
        raise NotImplementedError


class QLearning(TabularAgent):
    """One-step Q-learning: ``Q(s,a) += α (r + γ max_a' Q(s',a') - Q(s,a))`` (no bootstrap at termination).

    Parameters
    ----------
    config : TabularConfig
        Settings with ``algo="q-learning"``.
    n_states, n_actions : int
        Sizes of the discrete spaces.
    rng : numpy.random.Generator
        The run's generator.
    """

    def step(self, r: float, s_next: int, terminated: bool, truncated: bool) -> int | None:
        """See :meth:`TabularAgent.step`."""
        s_next = int(s_next)
        target = r if terminated else r + self.config.gamma * float(self.q[s_next].max())
        self._update(self._s, self._a, target)
        if terminated or truncated:
            self._s = self._a = None
            return None
        self._s, self._a = s_next, self.explore(s_next)
        return self._a


class NStepTD(TabularAgent):
    """True n-step TD control (Sutton and Barto, section 7.2): n-step Q-learning or n-step Sarsa.

    The update of ``(s_τ, a_τ)`` waits until ``r_{τ+n}`` is observed (or the episode ends), then uses
    ``G = sum_{i=0}^{h-1} γ^i r_{τ+i+1} + γ^h B(s_{τ+h})`` with ``h = min(n, T - τ)`` and the bootstrap
    ``B(s) = max_a Q(s, a)`` (Q-learning) or ``Q(s, a_{τ+h})`` (Sarsa, the behaviour action taken there);
    ``B`` is dropped when ``s_{τ+h}`` is terminal and kept when the episode was truncated there. n = 1
    n-step Q-learning is exactly :class:`QLearning` (same updates, same random draws). Without a correction
    the n-step Q-learning sum follows the behaviour actions, exploratory ones included (the usual off-policy
    bias: on Cliff Walking it prices in the ε-chance of stepping into the cliff and prefers a safer, longer
    route). ``tree_backup=True`` is n-step Tree Backup with the greedy target policy (Sutton and Barto,
    section 7.5): the sum stops at the first behaviour action that is not greedy under the current Q
    (``Q(s_i, a_i) < max_a Q(s_i, a)``) and bootstraps there with ``max_a Q(s_i, a)``, an unbiased target of Q*.

    Parameters
    ----------
    config : TabularConfig
        Settings with ``algo="n-step-td"`` (``horizon`` is n, ``sarsa`` picks the bootstrap).
    n_states, n_actions : int
        Sizes of the discrete spaces.
    rng : numpy.random.Generator
        The run's generator.
    """

    def __init__(self, config: TabularConfig, n_states: int, n_actions: int, rng: np.random.Generator) -> None:
        super().__init__(config, n_states, n_actions, rng)
        self._states: list[int] = []
        self._actions: list[int] = []
        self._rewards: list[float] = []
        self._end = math.inf
        self._terminated = False

    def start(self, s: int) -> int:
        """See :meth:`TabularAgent.start`."""
        a = super().start(s)
        self._states, self._actions, self._rewards = [int(s)], [a], [0.0]
        self._end, self._terminated = math.inf, False
        return a

    def _bootstrap(self, j: int) -> float:
        s = self._states[j]
        if self.config.sarsa:
            return float(self.q[s, self._actions[j]])
        return float(self.q[s].max())

    def _update_at(self, tau: int) -> None:
        n, gamma, end = self.config.horizon, self.config.gamma, self._end
        h = int(min(tau + n, end))
        if self.config.tree_backup:
            q, states, actions = self.q, self._states, self._actions
            for i in range(tau + 1, h):
                row = q[states[i]]
                if row[actions[i]] < row.max():  # a non-greedy behaviour action: the greedy target stops here
                    h = i
                    break
        target, discount = 0.0, 1.0
        for i in range(tau + 1, h + 1):
            target += discount * self._rewards[i]
            discount *= gamma
        if h < end or not self._terminated:
            target += discount * self._bootstrap(h)
        self._update(self._states[tau], self._actions[tau], target)

    def step(self, r: float, s_next: int, terminated: bool, truncated: bool) -> int | None:
        """See :meth:`TabularAgent.step`."""
        s_next = int(s_next)
        t = len(self._states) - 1
        self._rewards.append(float(r))
        self._states.append(s_next)
        done = terminated or truncated
        if done:
            self._end, self._terminated = t + 1, bool(terminated)
        next_action = None
        if self.config.sarsa and not terminated:
            next_action = self.explore(s_next)  # Sarsa needs a_{t+1} before updating (also when truncated)
            self._actions.append(next_action)
        tau = t - self.config.horizon + 1
        if tau >= 0:
            self._update_at(tau)
        if done:
            for k in range(max(tau + 1, 0), t + 1):
                self._update_at(k)
            self._s = self._a = None
            return None
        if not self.config.sarsa:
            next_action = self.explore(s_next)
            self._actions.append(next_action)
        self._s, self._a = s_next, next_action
        return next_action


class DynaQ(TabularAgent):
    """Dyna-Q: Q-learning plus ``n_planning`` one-step updates per real step on the tabular model.

    After each real step the model records it, the real pair gets its update, then ``n_planning`` pairs are
    drawn uniformly (with replacement) from the visited pairs and each gets an update with the model's
    outcome. :class:`DynaMPC` differs only in the target (:func:`model_target` with N > 1).

    Parameters
    ----------
    config : TabularConfig
        Settings with ``algo="dyna-q"`` (or ``"dyna-mpc"`` for the subclass).
    n_states, n_actions : int
        Sizes of the discrete spaces.
    rng : numpy.random.Generator
        The run's generator.
    """

    def __init__(self, config: TabularConfig, n_states: int, n_actions: int, rng: np.random.Generator) -> None:
        super().__init__(config, n_states, n_actions, rng)
        self.model = TabularModel(self.n_states, self.n_actions)

    def _target(self, s: int, a: int, first: tuple[float, int, bool] | None = None) -> float:
        return model_target(self.q, self.model, s, a, self.config.horizon, self.config.gamma, first)[0]

    def plan(self, n_updates: int) -> None:
        """Make ``n_updates`` planning updates of visited pairs drawn uniformly from the model.

        Parameters
        ----------
        n_updates : int
            Number of updates (each reads the model at least once).
        """
        pairs = self.model.pairs
        if n_updates <= 0 or not pairs:
            return
        for k in self.rng.integers(0, len(pairs), size=n_updates).tolist():
            s, a = pairs[k]
            self._update(s, a, self._target(s, a))

    def step(self, r: float, s_next: int, terminated: bool, truncated: bool) -> int | None:
        """See :meth:`TabularAgent.step`."""
        s, a, s_next = self._s, self._a, int(s_next)
        self.model.update(s, a, r, s_next, terminated)
        self._update(s, a, self._target(s, a, first=(float(r), s_next, bool(terminated))))
        self.plan(self.config.n_planning)
        if terminated or truncated:
            self._s = self._a = None
            return None
        self._s, self._a = s_next, self.explore(s_next)
        return self._a


class DynaMPC(DynaQ):
    """Dyna-MPC: Dyna-Q whose every update (real and planning) uses the N-step model target of equ12.

    The target of a pair is :func:`model_target`: its outcome, then N-1 greedy steps on the tabular model,
    bootstrapped with ``γ^N max_a Q``; the rollout stops at an unvisited pair (bootstrapping there, the pair
    is never read) and at a terminal state (no bootstrap). For the real pair the first step is the real
    transition. N = 1 is exactly :class:`DynaQ`.

    Parameters
    ----------
    config : TabularConfig
        Settings with ``algo="dyna-mpc"`` (``horizon`` is N).
    n_states, n_actions : int
        Sizes of the discrete spaces.
    rng : numpy.random.Generator
        The run's generator.
    """


_AGENTS = {"q-learning": QLearning, "n-step-td": NStepTD, "dyna-q": DynaQ, "dyna-mpc": DynaMPC}


def make_agent(config: TabularConfig, n_states: int, n_actions: int, rng: np.random.Generator) -> TabularAgent:
    """The learner of ``config.algo``.

    Parameters
    ----------
    config : TabularConfig
        The learner's settings.
    n_states, n_actions : int
        Sizes of the discrete observation and action spaces.
    rng : numpy.random.Generator
        The run's generator.

    Returns
    -------
    TabularAgent
        A :class:`QLearning`, :class:`NStepTD`, :class:`DynaQ` or :class:`DynaMPC`.
    """
    return _AGENTS[config.algo](config, n_states, n_actions, rng)
