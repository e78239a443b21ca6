"""Settings of the tabular suite: one validated dataclass and the paper's preset (Table 1)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from learned_mpc.options import TABULAR_ALGOS
from mpc_bridge.checks import check_choice, check_positive

__all__ = ["TABULAR_ALGOS", "DYNA_MPC_UPDATES", "TabularConfig", "preset_config"]

DYNA_MPC_UPDATES = ("rollout", "sampled-pair", "one-step")
"""Dyna-MPC's update forms (:class:`learned_mpc.tabular.agents.DynaMPC`): the paper's reading first."""

_DEFAULT_HORIZON = {"q-learning": 1, "n-step-td": 3, "dyna-q": 1, "dyna-mpc": 2}
_PRESETS = ("paper", "tuned")


def _check_unit(name: str, value: Any, *, low_open: bool, high_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    low_ok = value > 0 if low_open else value >= 0
    high_ok = value < 1 if high_open else value <= 1
    if not (low_ok and high_ok):
        interval = ("(" if low_open else "[") + "0, 1" + (")" if high_open else "]")
        raise ValueError(f"{name} must be in {interval}, got {value!r}")
    return value


@dataclass
class TabularConfig:
    """Settings of one tabular learner (Q-learning, n-step TD, Dyna-Q or Dyna-MPC).

    Validated on construction: a bad value raises ``ValueError`` naming the field and what is allowed.
    """

    algo: str
    """One of :data:`TABULAR_ALGOS`."""
    horizon: int | None = None
    """n of n-step TD (``n >= 1``; n = 1 is Q-learning) or N of Dyna-MPC's model-predicted target (equ12;
    N = 1 is Dyna-Q). Must be 1 for q-learning and dyna-q. ``None``: 3 for n-step-td, 2 for dyna-mpc, else 1."""
    alpha: float = 0.1
    """Step size of every value update, in (0, 1]."""
    gamma: float = 0.9
    """Discount factor, in [0, 1]."""
    epsilon: float = 0.01
    """Exploration rate of the ε-greedy behaviour policy, in [0, 1]."""
    n_planning: int | None = None
    """Planning (model-based) value updates per real step, ``>= 0`` (dyna-q and dyna-mpc only; must be 0 for
    the model-free methods). ``None``: 20 for the Dyna methods (the authors' setting), 0 otherwise."""
    sarsa: bool = False
    """n-step TD only: bootstrap on the next behaviour action (n-step Sarsa) instead of the greedy maximum
    (n-step Q-learning, the default)."""
    tree_backup: bool = False
    """n-step TD only (n-step Q-learning): cut the n-step sum at the first non-greedy behaviour action and
    bootstrap there (n-step Tree Backup with the greedy target policy, an off-policy-correct target of Q*)."""
    dyna_mpc_update: str = "rollout"
    """Dyna-MPC only, one of :data:`DYNA_MPC_UPDATES`: ``"rollout"`` (Algorithm 2, equ11/equ12: every pair of the
    model rollout towards its N-step target), ``"sampled-pair"`` (the sampled pair alone towards its N-step
    target) or ``"one-step"`` (equ10: every pair of the rollout towards its one-step target); the last two are
    ablations."""
    q_init: float = 0.0
    """Initial value of every Q-table entry (0 is optimistic on Cliff Walking, where rewards are negative)."""
    max_episode_steps: int | None = None
    """Training episodes are truncated (not terminated: the targets bootstrap) after this many steps;
    ``None``: no cap (Cliff Walking always ends under the optimistic initial values)."""
    eval_max_steps: int | None = None
    """Step cap of a greedy evaluation episode; a capped episode is truncated and returns the rewards collected
    so far. ``None``: the harness's cap (:func:`mpc_bridge.evaluation.step_cap_for`: the env's registered
    ``step_cap``, 100 for CliffWalking-v1, which has no time limit, so a looping greedy policy would never end)."""
    eval_episodes: int = 1
    """Greedy evaluation episodes per evaluation point (one suffices on a deterministic env)."""
    eval_every: int = 1
    """Evaluate the greedy policy after every this many training episodes."""
    checkpoint_every: int = 25
    """Write a resumable checkpoint every this many episodes (run folders only)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of ``gymnasium.make`` (e.g. ``{"is_slippery": True}``)."""

    def __post_init__(self) -> None:
        check_choice("algo", self.algo, TABULAR_ALGOS)
        if self.horizon is None:
            self.horizon = _DEFAULT_HORIZON[self.algo]
        check_positive("horizon", self.horizon, integer=True)
        if self.algo in ("q-learning", "dyna-q") and self.horizon != 1:
            raise ValueError(f"horizon must be 1 (or None) for {self.algo}, got {self.horizon!r}; "
                             "use n-step-td or dyna-mpc for a longer horizon")
        self.alpha = _check_unit("alpha", self.alpha, low_open=True, high_open=False)
        self.gamma = _check_unit("gamma", self.gamma, low_open=False, high_open=False)
        self.epsilon = _check_unit("epsilon", self.epsilon, low_open=False, high_open=False)
        dyna = self.algo in ("dyna-q", "dyna-mpc")
        if self.n_planning is None:
            self.n_planning = 20 if dyna else 0
        check_positive("n_planning", self.n_planning, strict=False, integer=True)
        if not dyna and self.n_planning != 0:
            raise ValueError(f"n_planning must be 0 for {self.algo} (planning needs dyna-q or dyna-mpc), "
                             f"got {self.n_planning!r}")
        if not isinstance(self.sarsa, bool):
            raise ValueError(f"sarsa must be True or False, got {self.sarsa!r}")
        if self.sarsa and self.algo != "n-step-td":
            raise ValueError(f"sarsa=True applies to n-step-td only, got algo {self.algo!r}")
        if not isinstance(self.tree_backup, bool):
            raise ValueError(f"tree_backup must be True or False, got {self.tree_backup!r}")
        if self.tree_backup and (self.algo != "n-step-td" or self.sarsa):
            raise ValueError("tree_backup=True applies to n-step-td with sarsa=False only")
        check_choice("dyna_mpc_update", self.dyna_mpc_update, DYNA_MPC_UPDATES)
        if self.dyna_mpc_update != "rollout" and self.algo != "dyna-mpc":
            raise ValueError(f"dyna_mpc_update={self.dyna_mpc_update!r} applies to dyna-mpc only, got algo "
                             f"{self.algo!r}; leave it at 'rollout' (the default)")
        if isinstance(self.q_init, bool) or not isinstance(self.q_init, (int, float)) or not math.isfinite(self.q_init):
            raise ValueError(f"q_init must be a finite number, got {self.q_init!r}")
        self.q_init = float(self.q_init)
        if self.max_episode_steps is not None:
            check_positive("max_episode_steps", self.max_episode_steps, integer=True)
        if self.eval_max_steps is not None:
            check_positive("eval_max_steps", self.eval_max_steps, integer=True)
        for name in ("eval_episodes", "eval_every", "checkpoint_every"):
            check_positive(name, getattr(self, name), integer=True)
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"env_kwargs must be a dict, got {type(self.env_kwargs).__name__}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (what ``config.json`` stores)."""
        return asdict(self)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of the settings, in declaration order."""
        return tuple(f.name for f in fields(cls))


def preset_config(algo: str, preset: str = "paper", **overrides: Any) -> TabularConfig:
    """The settings of a preset, with overrides.

    Parameters
    ----------
    algo : str
        One of :data:`TABULAR_ALGOS`.
    preset : {"paper", "tuned"}, default "paper"
        ``"paper"``: the paper's Table 1 and the authors' code (α 0.1, γ 0.9, ε 0.01, but ε 0.1 for
        n-step TD, 20 planning updates per real step). ``"tuned"``: the same values with one exploration rate,
        ε 0.01, for every method, so that methods differ only in their targets.
    **overrides
        Any :class:`TabularConfig` field (``horizon``, ``alpha``, ``epsilon``, ``n_planning``, ``sarsa``, ...).
        An unknown name raises ``TypeError`` listing the valid ones.

    Returns
    -------
    TabularConfig
        The validated settings.
    """
    check_choice("preset", preset, _PRESETS)
    valid = [n for n in TabularConfig.field_names() if n != "algo"]
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise TypeError(f"unknown {algo} setting(s) {', '.join(unknown)}; valid: {', '.join(valid)}")
    values: dict[str, Any] = {"alpha": 0.1, "gamma": 0.9, "epsilon": 0.01}
    if preset == "paper" and algo == "n-step-td":
        values["epsilon"] = 0.1
    values.update(overrides)
    return TabularConfig(algo=algo, **values)
