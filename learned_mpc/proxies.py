"""The horizon bound's proxies (SPEC section 7), measured during training and logged with the run.

Deterministic models and policies have no total-variation distances, so the bound's ``e_m`` and ``e_pi`` are
replaced by proxies (the functions of :mod:`mpc_bridge.theory`):

Deep MPC variants (:class:`DeepProxyLog`, one row of ``proxies.csv`` at every evaluation point):

- ``eps_m``: the learned model's error on the held-out (validation) slots of the replay buffer: the mean over
  slots of ``|| (s'_pred - s') / scale ||_2`` with ``scale`` the per-dimension standard deviation of the
  buffer's states (:func:`mpc_bridge.theory.model_error_proxy`);
- ``eps_pi``: the shift of the greedy policy between two successive evaluation points on a fixed set of probe
  states (drawn once from the buffer, the first time it holds ``n_probe`` transitions): the mean over probes
  of ``max_i |a_new,i - a_old,i| / (high_i - low_i)`` for boxes (:func:`mpc_bridge.theory.policy_shift_proxy`);
  for discrete actions the fraction of probes whose greedy action changed (the total-variation distance of
  two deterministic policies, per state);
- the slope ``d eps_m' / d eps_pi``: the held-out slots are bucketed by the evaluation interval they were
  collected in (slot ``i``'s env step follows from the ring buffer's write order); bucket ``j`` (collected
  after evaluation point ``j``) was collected by the policy of point ``j`` (plus exploration noise). Per
  bucket: the current model's error on it (as ``eps_m``) and the probe distance between the current policy and
  the policy of point ``j`` (``proxy_buckets.csv``); the least-squares slope of error on distance
  (:func:`mpc_bridge.theory.fit_model_error_slope`), negative slopes read as 0 in
  ``eps_m' = eps_m + eps_pi max(slope, 0)``.

With ``auto=True`` (``horizon="auto"``) the log also sets the agent's horizon at every evaluation point to the
argmin over ``1..n_max`` of the Thm 4.3 form ``C'(N)`` (:func:`mpc_bridge.theory.argmin_horizon`) at the
point's ``(gamma, eps_pi, eps_m')``; it keeps the current ``N`` while ``eps_pi`` is not yet defined (before two
points with probes). The agents read ``config.horizon`` at every update (``model_targets``), so the new ``N``
applies from the next update on.

Tabular Dyna-MPC (:class:`TabularProxyLog`; Cliff Walking: deterministic env, a model that stores the last
outcome of every visited pair):

- ``eps_m``: the model's error on the state-action pairs the current greedy policy visits from the start
  state in the true env (up to the env's step cap): the fraction of those pairs the model has not visited.
  On a visited pair a deterministic table is exact (distance 0), on an unvisited one it has no prediction
  (distance 1);
- ``eps_pi``: the fraction of all states whose greedy action (first argmax of the Q table) changed since the
  previous evaluation point;
- the slope: the table reproduces every transition it was given, so its error on the data of every older
  policy is 0 and the slope is 0 by construction (logged as 0, ``eps_m' = eps_m``).

Nothing here draws from a generator the training uses (the probe draw has its own), nor changes a network, so a
run with the log writes the same ``eval.csv`` as without it; the log's state goes into the run's checkpoint.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mpc_bridge.checks import check_positive
from mpc_bridge.theory import argmin_horizon, eps_m_prime, fit_model_error_slope, model_error_proxy, policy_shift_proxy

__all__ = ["PROXY_COLUMNS", "BUCKET_COLUMNS", "AUTO_N_MAX", "slot_steps", "action_distance", "state_scale",
           "DeepProxyLog", "TabularProxyLog", "bound_argmins"]

PROXY_COLUMNS = ("step", "episode", "updates", "gamma", "eps_m", "eps_pi", "slope", "intercept", "eps_m_prime",
                 "buckets", "gate", "horizon", "argmin_C", "argmin_C_prime")
"""Columns of ``proxies.csv``: one row per evaluation point; ``horizon`` is the N used after the point."""
BUCKET_COLUMNS = ("step", "bucket", "policy_step", "start_step", "end_step", "transitions", "policy_distance",
                  "model_error")
"""Columns of ``proxy_buckets.csv``: the slope's data at every evaluation point."""
AUTO_N_MAX = 6
"""Largest N ``horizon="auto"`` chooses (the horizon study's grid is 1..6)."""

_NAN = float("nan")


def slot_steps(capacity: int, ptr: int, size: int, added: int) -> np.ndarray:
    """The env step (1-based) at which each filled slot of a ring buffer was written.

    Parameters
    ----------
    capacity : int
        Buffer capacity.
    ptr : int
        Next slot to write.
    size : int
        Filled slots.
    added : int
        Transitions written so far (one per env step).

    Returns
    -------
    numpy.ndarray
        ``(size,)`` int64: slot ``i`` holds the transition of env step ``steps[i]`` (transition ``t`` of the run,
        0-based, is the step ``t + 1``).
    """
    check_positive("capacity", capacity, integer=True)
    if not (0 <= size <= capacity and 0 <= ptr < capacity and added >= size):
        raise ValueError(f"inconsistent buffer pointers (capacity {capacity}, ptr {ptr}, size {size}, "
                         f"added {added}); pass the buffer's own ptr, size and added")
    i = np.arange(size, dtype=np.int64)
    if added <= capacity:
        return i + 1
    return added - capacity + (i - ptr) % capacity + 1


def action_distance(actions_new: Any, actions_old: Any, action_range: Any | None) -> float:
    """The policy-shift proxy between two policies' actions on the same states.

    Parameters
    ----------
    actions_new, actions_old : array_like
        ``(B, m)`` continuous actions, or ``(B,)`` integer actions when ``action_range`` is None.
    action_range : array_like or None
        ``high - low`` per dimension (continuous, :func:`mpc_bridge.theory.policy_shift_proxy`); ``None``:
        discrete actions, the fraction of states whose action differs.

    Returns
    -------
    float
        The distance, in [0, 1] for actions inside the box.
    """
    if action_range is None:
        a, b = np.asarray(actions_new).reshape(-1), np.asarray(actions_old).reshape(-1)
        if a.shape != b.shape or a.size == 0:
            raise ValueError(f"actions_new and actions_old must be non-empty and of one shape, got {a.shape} and "
                             f"{b.shape}")
        return float(np.mean(a != b))
    return policy_shift_proxy(actions_new, actions_old, action_range)


def state_scale(states: Any) -> np.ndarray:
    """Per-dimension scale of ``eps_m``: the states' standard deviation, 1 where a dimension is constant.

    Parameters
    ----------
    states : array_like
        ``(B, n)`` states.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` positive scales.
    """
    x = np.asarray(states, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"states must have shape (B, n) with B >= 1, got {x.shape}")
    std = x.std(0)
    return np.where(std > 1e-8, std, 1.0)


def bound_argmins(gamma: float, eps_pi: float, eps_m_prime_value: float, eps_m: float,
                  n_max: int = AUTO_N_MAX) -> tuple[int, int]:
    """``(argmin C, argmin C')`` over ``1..n_max`` (printed equ15 with ``eps_m``, Thm 4.3 form with ``eps_m'``).

    Parameters
    ----------
    gamma : float
        Discount in (0, 1).
    eps_pi, eps_m_prime_value, eps_m : float
        The proxies (>= 0).
    n_max : int, default :data:`AUTO_N_MAX`
        Largest horizon.

    Returns
    -------
    tuple of int
        The two minimisers.
    """
    return (argmin_horizon("C", gamma, eps_pi, eps_m, n_max=n_max),
            argmin_horizon("C_prime", gamma, eps_pi, eps_m_prime_value, n_max=n_max))


class DeepProxyLog:
    """The proxies of a deep MPC-variant run, one row per evaluation point (see the module docstring).

    Parameters
    ----------
    buffer : ReplayBuffer
        The run's replay buffer (read directly: its sampling generator is never used).
    dynamics : callable
        ``dynamics(s, a) -> s'`` of the learned model on batched torch tensors.
    policy : callable
        Greedy policy on batched torch states: ``(B, n) -> (B, m)`` actions, or ``(B,)`` integer actions.
    gamma : float
        The agent's discount (for the argmins).
    action_range : array_like or None
        ``high - low`` of a box, or ``None`` for discrete actions.
    seed : int
        Seed of the probe draw (a generator of its own).
    n_probe : int, default 256
        Probe states.
    min_bucket : int, default 8
        Held-out transitions a bucket needs to enter the slope fit.
    n_max : int, default :data:`AUTO_N_MAX`
        Largest horizon of the argmins (and of ``auto``).
    auto : bool, default False
        Choose the horizon (``horizon="auto"``) through ``set_horizon``.
    set_horizon : callable, optional
        ``set_horizon(n)``, called with every chosen N when ``auto``.
    horizon : int, default 1
        The N in use now (the starting N with ``auto``).
    """

    def __init__(self, buffer: Any, dynamics: Callable, policy: Callable, gamma: float, action_range: Any | None,
                 seed: int, *, n_probe: int = 256, min_bucket: int = 8, n_max: int = AUTO_N_MAX, auto: bool = False,
                 set_horizon: Callable[[int], None] | None = None, horizon: int = 1) -> None:
        check_positive("n_probe", n_probe, integer=True)
        check_positive("min_bucket", min_bucket, integer=True)
        check_positive("n_max", n_max, integer=True)
        check_positive("horizon", horizon, integer=True)
        if not 0.0 < gamma < 1.0:
            raise ValueError(f"gamma must be in (0, 1) for the bound, got {gamma!r}")
        if auto and set_horizon is None:
            raise ValueError("auto=True needs set_horizon (the agent's horizon setter)")
        self.buffer, self.dynamics, self.policy = buffer, dynamics, policy
        self.gamma, self.seed = float(gamma), int(seed)
        self.action_range = None if action_range is None else np.asarray(action_range, dtype=np.float64)
        self.n_probe, self.min_bucket, self.n_max, self.auto = int(n_probe), int(min_bucket), int(n_max), bool(auto)
        self.set_horizon = set_horizon
        self.horizon = int(horizon)
        self.probes: np.ndarray | None = None
        self.history: list[tuple[int, np.ndarray]] = []
        self.rows: list[dict[str, Any]] = []
        self.bucket_rows: list[dict[str, Any]] = []

    # -- measuring -----------------------------------------------------------------------------------------
    def _actions(self, states: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            a = self.policy(torch.as_tensor(states, dtype=torch.float32))
        return a.detach().cpu().numpy().astype(np.float64 if self.action_range is not None else np.int64)

    def _predict(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import torch

        buf = self.buffer
        s = torch.as_tensor(buf.obs[idx])
        a = torch.as_tensor(buf.actions[idx])
        with torch.no_grad():
            pred = self.dynamics(s, a).detach().cpu().numpy().astype(np.float64)
        return pred, buf.next_obs[idx].astype(np.float64)

    def held_out(self) -> np.ndarray:
        """Slot indices of the buffer's validation split (every slot when it has none)."""
        buf = self.buffer
        idx = np.arange(buf.size, dtype=np.int64)
        return idx[idx % buf.k == buf.k - 1] if buf.k else idx

    def measure(self, step: int, *, episode: int = 0, updates: int = 0, gate: int = 0) -> dict[str, Any] | None:
        """Measure the proxies now (an evaluation point) and, with ``auto``, set the horizon.

        Parameters
        ----------
        step : int
            Env steps so far.
        episode : int, default 0
            Episodes so far (logged).
        updates : int, default 0
            Agent updates so far (logged).
        gate : int, default 0
            Whether the model gate is open (logged).

        Returns
        -------
        dict or None
            The ``proxies.csv`` row, or ``None`` while the buffer is empty (no row).
        """
        buf = self.buffer
        if buf.size == 0:
            return None
        if self.probes is None and buf.size >= self.n_probe:
            rng = np.random.default_rng(self.seed)
            self.probes = buf.obs[np.sort(rng.choice(buf.size, self.n_probe, replace=False))].astype(np.float32)
        eps_pi = _NAN
        if self.probes is not None:
            now = self._actions(self.probes)
            if self.history:
                eps_pi = action_distance(now, self.history[-1][1], self.action_range)
        scale = state_scale(buf.obs[:buf.size])
        idx = self.held_out()
        pred, actual = self._predict(idx)
        eps_m = model_error_proxy(pred, actual, scale)
        steps = slot_steps(buf.capacity, buf.ptr, buf.size, buf.added)[idx]
        xs, ys = [], []
        if self.probes is not None:
            bounds = [h[0] for h in self.history] + [step]
            for j, (p_step, p_actions) in enumerate(self.history):
                inside = (steps > bounds[j]) & (steps <= bounds[j + 1])
                n_in = int(inside.sum())
                if n_in == 0:
                    continue
                dist = action_distance(now, p_actions, self.action_range)
                err = model_error_proxy(pred[inside], actual[inside], scale)
                self.bucket_rows.append({"step": step, "bucket": j, "policy_step": p_step, "start_step": bounds[j] + 1,
                                         "end_step": bounds[j + 1], "transitions": n_in, "policy_distance": dist,
                                         "model_error": err})
                if n_in >= self.min_bucket:
                    xs.append(dist)
                    ys.append(err)
            self.history.append((int(step), now))
        slope = intercept = _NAN
        if len(xs) >= 2 and np.ptp(xs) > 0:
            slope, intercept = fit_model_error_slope(xs, ys)
        emp, a_c, a_cp = _NAN, "", ""
        if np.isfinite(eps_pi):
            emp = eps_m_prime(eps_m, eps_pi, max(slope, 0.0) if np.isfinite(slope) else 0.0)
            a_c, a_cp = bound_argmins(self.gamma, eps_pi, emp, eps_m, self.n_max)
            if self.auto and a_cp != self.horizon:
                self.horizon = int(a_cp)
                self.set_horizon(self.horizon)
        row = {"step": int(step), "episode": int(episode), "updates": int(updates), "gamma": self.gamma,
               "eps_m": eps_m, "eps_pi": eps_pi, "slope": slope, "intercept": intercept, "eps_m_prime": emp,
               "buckets": len(xs), "gate": int(gate), "horizon": self.horizon, "argmin_C": a_c,
               "argmin_C_prime": a_cp}
        self.rows.append(row)
        return row

    # -- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Probes, the policy history, the rows and the current horizon (everything to continue identically)."""
        return {"probes": None if self.probes is None else self.probes.copy(),
                "history": [(s, a.copy()) for s, a in self.history], "rows": [dict(r) for r in self.rows],
                "bucket_rows": [dict(r) for r in self.bucket_rows], "horizon": self.horizon}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (with ``auto``, the agent's horizon is set to the saved one).

        Parameters
        ----------
        state : dict
            A state from :meth:`state_dict`.
        """
        if not isinstance(state, dict) or set(state) != {"probes", "history", "rows", "bucket_rows", "horizon"}:
            raise ValueError("state must be a DeepProxyLog.state_dict() (keys probes, history, rows, bucket_rows, "
                             "horizon)")
        self.probes = None if state["probes"] is None else np.asarray(state["probes"], dtype=np.float32)
        self.history = [(int(s), np.asarray(a)) for s, a in state["history"]]
        self.rows = [dict(r) for r in state["rows"]]
        self.bucket_rows = [dict(r) for r in state["bucket_rows"]]
        self.horizon = int(state["horizon"])
        if self.auto:
            self.set_horizon(self.horizon)


class TabularProxyLog:
    """The proxies of a tabular Dyna-MPC run (see the module docstring), one row per evaluation point.

    Stateless between points apart from the previous greedy policy, which each row keeps (column ``greedy``,
    not written to the CSV by :meth:`csv_rows`), so a resumed run continues from the rows of its checkpointed
    episodes.

    Parameters
    ----------
    env_factory : callable
        ``env_factory() -> gymnasium.Env``: a fresh copy of the true (deterministic) env for the greedy path.
    gamma : float
        The learner's discount.
    step_cap : int
        Length cap of the greedy path.
    n_max : int, default :data:`AUTO_N_MAX`
        Largest horizon of the argmins.
    """

    def __init__(self, env_factory: Callable[[], Any], gamma: float, step_cap: int, *,
                 n_max: int = AUTO_N_MAX) -> None:
        if not 0.0 < gamma < 1.0:
            raise ValueError(f"gamma must be in (0, 1) for the bound, got {gamma!r}")
        check_positive("step_cap", step_cap, integer=True)
        check_positive("n_max", n_max, integer=True)
        self.env_factory, self.gamma, self.step_cap, self.n_max = env_factory, float(gamma), int(step_cap), int(n_max)
        self.rows: list[dict[str, Any]] = []

    @staticmethod
    def greedy(q: np.ndarray) -> np.ndarray:
        """First argmax of each row of the Q table (no tie-breaking draw).

        Parameters
        ----------
        q : numpy.ndarray
            ``(n_states, n_actions)`` table.
        """
        return np.argmax(np.asarray(q), axis=1)

    def greedy_path_pairs(self, policy: np.ndarray) -> list[tuple[int, int]]:
        """The distinct state-action pairs of the greedy policy's path from the env's reset state.

        Parameters
        ----------
        policy : numpy.ndarray
            ``(n_states,)`` greedy actions.
        """
        env = self.env_factory()
        try:
            s, _ = env.reset(seed=0)
            pairs: list[tuple[int, int]] = []
            for _ in range(self.step_cap):
                a = int(policy[int(s)])
                if (int(s), a) not in pairs:
                    pairs.append((int(s), a))
                s, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    break
        finally:
            env.close()
        return pairs

    def measure(self, q: np.ndarray, visited: np.ndarray, *, step: int, episode: int, updates: int,
                horizon: int) -> dict[str, Any]:
        """One evaluation point's row.

        Parameters
        ----------
        q : numpy.ndarray
            The Q table ``(n_states, n_actions)``.
        visited : numpy.ndarray
            ``(n_states, n_actions)`` bool: the pairs the model has seen.
        step, episode, updates : int
            Env steps, episodes and value updates so far (logged).
        horizon : int
            The run's N (logged).

        Returns
        -------
        dict
            The row (with the ``greedy`` policy kept for the next point).
        """
        policy = self.greedy(q)
        pairs = self.greedy_path_pairs(policy)
        eps_m = float(np.mean([not visited[s, a] for s, a in pairs])) if pairs else 0.0
        prev = self.rows[-1]["greedy"] if self.rows else None
        eps_pi = action_distance(policy, prev, None) if prev is not None else _NAN
        emp, a_c, a_cp = _NAN, "", ""
        if np.isfinite(eps_pi):
            emp = eps_m_prime(eps_m, eps_pi, 0.0)
            a_c, a_cp = bound_argmins(self.gamma, eps_pi, emp, eps_m, self.n_max)
        row = {"step": int(step), "episode": int(episode), "updates": int(updates), "gamma": self.gamma,
               "eps_m": eps_m, "eps_pi": eps_pi, "slope": 0.0, "intercept": eps_m, "eps_m_prime": emp, "buckets": 0,
               "gate": 1, "horizon": int(horizon), "argmin_C": a_c, "argmin_C_prime": a_cp,
               "greedy": policy.astype(np.int64)}
        self.rows.append(row)
        return row

    def truncate(self, episode: int) -> None:
        """Drop the rows after ``episode`` (a resumed run continues from its checkpoint's episode).

        Parameters
        ----------
        episode : int
            Last episode to keep.
        """
        self.rows = [r for r in self.rows if r["episode"] <= episode]

    def csv_rows(self) -> list[dict[str, Any]]:
        """The rows with the greedy policy as dot-separated actions (column ``greedy``)."""
        return [{**{k: r[k] for k in PROXY_COLUMNS}, "greedy": ".".join(str(int(a)) for a in r["greedy"])}
                for r in self.rows]

    def load_csv_rows(self, rows: list[dict[str, Any]]) -> None:
        """Restore rows written by :meth:`csv_rows` (read back as strings).

        Parameters
        ----------
        rows : list of dict
            Rows of ``proxies.csv``.
        """
        out = []
        for r in rows:
            row: dict[str, Any] = {}
            for k in PROXY_COLUMNS:
                v = r[k]
                if k in ("step", "episode", "updates", "buckets", "gate", "horizon"):
                    row[k] = int(float(v))
                elif k in ("argmin_C", "argmin_C_prime"):
                    row[k] = "" if v in ("", None) else int(float(v))
                else:
                    row[k] = _NAN if v in ("", None) else float(v)
            row["greedy"] = np.array([int(c) for c in str(r["greedy"]).split(".")], dtype=np.int64)
            out.append(row)
        self.rows = out
