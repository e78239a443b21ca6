"""Tabular learners: Q-learning, n-step TD, Dyna-Q and Dyna-MPC, with compute accounting.

Every learner follows one protocol, driven by the training loop (:mod:`learned_mpc.tabular.training`):
``a = agent.start(s)`` at the start of an episode, then ``a = agent.step(r, s_next, terminated, truncated)``
after each real step, which learns from the step and returns the next action (``None`` once the episode is
over). ``agent.act(s)`` is the greedy policy (the ``Controller`` protocol), ``agent.explore(s)`` the ε-greedy
behaviour policy. Termination and truncation are kept apart: a truncated episode's targets bootstrap from
the last state, a terminated one's do not.

Compute accounting: :attr:`TabularAgent.value_updates` counts Q-table writes (real and planning updates;
Dyna-MPC's rollout forms write up to N pairs per sample), :attr:`TabularAgent.model_lookups` counts outcome
reads of the tabular model.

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
    "model_rollout",
    "rollout_targets",
    "make_agent",
]


def model_rollout(
    q: np.ndarray,
    model: TabularModel,
    s: int,
    a: int,
    horizon: int,
    first: tuple[float, int, bool] | None = None,
) -> tuple[list[int], list[int], list[float], bool]:
    """The greedy N-step rollout on the tabular model from the pair ``(s, a)`` (Algorithm 2, tabular form).

    Step 0 is the outcome ``(r_0, s_1, d_0)`` of ``(s, a)``: ``first`` if given (a real transition), else the
    model's. For ``n = 1, ..., N-1`` it continues with the greedy policy of ``q``, ``a_n = argmax_a Q(s_n, a)``
    (lowest index on ties), ``(r_n, s_{n+1}, d_n) = model(s_n, a_n)``, and stops early after a terminal step
    ``d_{n-1}`` or at an unvisited pair ``(s_n, a_n)``, which is never read.

    Parameters
    ----------
    q : numpy.ndarray
        Q table, shape ``(n_states, n_actions)``.
    model : TabularModel
        The tabular model; only visited pairs are read.
    s, a : int
        The first pair. Without ``first`` it must be visited.
    horizon : int
        N >= 1, the most pairs the rollout holds.
    first : tuple, optional
        ``(r, s_next, terminated)`` of a real transition from ``(s, a)``, used instead of the model's.

    Returns
    -------
    tuple
        ``(states, actions, rewards, terminated)``: the ``M + 1`` states ``s_0..s_M``, the ``M`` actions and
        rewards of the pairs ``(s_n, a_n)``, ``1 <= M <= N``, and whether the last step ``d_{M-1}`` was terminal.
    """
    if first is None:
        r, s1, done = model.lookup(s, a)
    else:
        r, s1, done = first
    states, actions, rewards = [int(s), int(s1)], [int(a)], [float(r)]
    visited = model.visited
    while len(actions) < horizon and not done:
        state = states[-1]
        action = int(q[state].argmax())
        if not visited[state, action]:
            break
        r, s_next, done = model.lookup(state, action)
        states.append(int(s_next))
        actions.append(action)
        rewards.append(float(r))
    return states, actions, rewards, bool(done)


def rollout_targets(
    q: np.ndarray,
    states: list[int],
    rewards: list[float],
    terminated: bool,
    gamma: float,
    form: str = "rollout",
) -> list[float]:
    """The targets of the pairs of a rollout (:func:`model_rollout`), from the table ``q`` as it is.

    ``form="rollout"`` gives equ12 for every pair, with the horizon cut to the rollout's ``M`` pairs,
    ``y_n = sum_{i=n}^{M-1} γ^{i-n} r_i + γ^{M-n} max_a Q(s_M, a)``; ``form="one-step"`` gives equ10's
    one-step targets ``y_n = r_n + γ max_a Q(s_{n+1}, a)``. Either way a terminal last step drops the bootstrap
    of the last state.

    Parameters
    ----------
    q : numpy.ndarray
        Q table, shape ``(n_states, n_actions)``.
    states : list of int
        ``s_0..s_M``.
    rewards : list of float
        ``r_0..r_{M-1}``.
    terminated : bool
        Whether the step into ``s_M`` was terminal.
    gamma : float
        Discount factor.
    form : {"rollout", "one-step"}, default "rollout"
        Which targets.

    Returns
    -------
    list of float
        ``y_0..y_{M-1}``.
    """
    m = len(rewards)
    if len(states) != m + 1 or m < 1:
        raise ValueError(f"states must hold one more entry than rewards (>= 1), got {len(states)} and {m}")
    last = 0.0 if terminated else float(q[states[m]].max())
    if form == "one-step":
        return [rewards[n] + gamma * (float(q[states[n + 1]].max()) if n + 1 < m else last) for n in range(m)]
    if form != "rollout":
        raise ValueError(f"form must be one of ['rollout', 'one-step'], got {form!r}")
    targets = [0.0] * m
    y = last
    for n in range(m - 1, -1, -1):  # y_n = r_n + γ y_{n+1}, with y_M the bootstrap
        y = rewards[n] + gamma * y
        targets[n] = y
    return targets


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
    outcome. :class:`DynaMPC` differs only in :meth:`learn`: what one sample updates, and towards what.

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

    def learn(self, s: int, a: int, first: tuple[float, int, bool] | None = None) -> None:
        """The update of one sample: the pair ``(s, a)`` towards its target.

        Parameters
        ----------
        s, a : int
            The sampled pair (visited unless ``first`` is given).
        first : tuple, optional
            ``(r, s_next, terminated)`` of the real transition from ``(s, a)`` (the real step's update).
        """
        self._update(s, a, self._target(s, a, first))

    def plan(self, n_updates: int) -> None:
        """Make ``n_updates`` planning samples of visited pairs drawn uniformly from the model, each learnt from.

        Parameters
        ----------
        n_updates : int
            Number of samples (each reads the model at least once; :meth:`learn` says what each one updates).
        """
        pairs = self.model.pairs
        if n_updates <= 0 or not pairs:
            return
        for k in self.rng.integers(0, len(pairs), size=n_updates).tolist():
            s, a = pairs[k]
            self.learn(s, a)

    def step(self, r: float, s_next: int, terminated: bool, truncated: bool) -> int | None:
        """See :meth:`TabularAgent.step`."""
        s, a, s_next = self._s, self._a, int(s_next)
        self.model.update(s, a, r, s_next, terminated)
        self.learn(s, a, first=(float(r), s_next, bool(terminated)))
        self.plan(self.config.n_planning)
        if terminated or truncated:
            self._s = self._a = None
            return None
        self._s, self._a = s_next, self.explore(s_next)
        return self._a


class DynaMPC(DynaQ):
    """Dyna-MPC: Dyna-Q whose every sample (the real step and each planning draw) is one sample of Algorithm 2.

    From the sampled pair ``(s_k, a_k)`` the agent rolls the tabular model greedily (:func:`model_rollout`:
    at most N pairs, stopping after a terminal step and at an unvisited pair, which is never read; for the real
    step the first step is the real transition), computes the targets from the table as it is before this
    sample's updates (the tabular ``Q_{ω⁻}``), then writes, by ``config.dyna_mpc_update``:

    * ``"rollout"`` (default; Algorithm 2 with equ11 and equ12): every pair of the rollout,
      ``Q(s_{k+n}, a_{k+n}) += α γ^n (y_{k+n} - Q(s_{k+n}, a_{k+n}))`` for ``n = 0..M-1``, with ``y_{k+n}``
      equ12 over the rollout's ``M <= N`` pairs (:func:`rollout_targets`); the factor ``γ^n`` is equ11's weight
      (a gradient step of size α on equ11 for a table);
    * ``"sampled-pair"`` (ablation): the sampled pair alone, ``Q(s_k, a_k) += α (y_k - Q(s_k, a_k))``
      (:func:`model_target`);
    * ``"one-step"`` (ablation, equ10): every pair of the rollout towards its one-step target,
      ``Q(s_{k+n}, a_{k+n}) += α (r_{k+n} + γ max_a Q(s_{k+n+1}, a) - Q(s_{k+n}, a_{k+n}))``, unit weights.

    A rollout that visits a pair twice writes it twice, in order. :attr:`value_updates` counts every write, so
    the rollout forms spend up to N writes per sample. N = 1 is exactly :class:`DynaQ` in every form.

    Parameters
    ----------
    config : TabularConfig
        Settings with ``algo="dyna-mpc"`` (``horizon`` is N, ``dyna_mpc_update`` the form).
    n_states, n_actions : int
        Sizes of the discrete spaces.
    rng : numpy.random.Generator
        The run's generator.
    """

    def learn(self, s: int, a: int, first: tuple[float, int, bool] | None = None) -> None:
        """The update of one sample of Algorithm 2 (see the class docstring for the three forms).

        Parameters
        ----------
        s, a : int
            The sampled pair (visited unless ``first`` is given).
        first : tuple, optional
            ``(r, s_next, terminated)`` of the real transition from ``(s, a)`` (the real step's sample).
        """
        form = self.config.dyna_mpc_update
        if form == "sampled-pair":
            self._update(s, a, self._target(s, a, first))
            return
        gamma = self.config.gamma
        states, actions, rewards, done = model_rollout(self.q, self.model, s, a, self.config.horizon, first)
        targets = rollout_targets(self.q, states, rewards, done, gamma, "one-step" if form == "one-step" else "rollout")
        alpha, q = self.config.alpha, self.q
        weight = 1.0
        for n, y in enumerate(targets):
            sn, an = states[n], actions[n]
            q[sn, an] += alpha * weight * (y - q[sn, an])
            self.value_updates += 1
            if form == "rollout":
                weight *= gamma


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
