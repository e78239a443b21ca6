"""The closed-loop evaluation harness: run a controller in an env for some episodes and measure it.

Measured per episode: return, length, whether it terminated / was truncated / hit the step cap, success,
collision steps (``info["collision"]`` when the env reports it), constraint violations (an optional
``violation_fn(obs, info)``), and the compute time of every ``controller.act`` call (nothing else is timed).

Determinism: episode ``i`` resets the env with ``episode_seed(seed, i)`` and the controller with
``controller.reset(seed=episode_seed(seed, i))``, so the same controller, env and seed give the same
episodes (compute times aside).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.checks import check_positive, reject_unknown
from mpc_bridge.controller import Controller
from mpc_bridge.envs.registry import find_env_spec

__all__ = ["EpisodeRecord", "EvaluationResult", "evaluate", "episode_seed", "markdown_table", "DEFAULT_STEP_CAP",
           "step_cap_for"]

DEFAULT_STEP_CAP = 10_000
"""Step cap used when ``max_steps`` is None, the env id has no registered spec and the env has no time limit."""


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of an evaluation seeded with ``seed``.

    Parameters
    ----------
    seed : int
        Evaluation seed (non-negative).
    episode : int
        Episode index (non-negative).

    Returns
    -------
    int
        A 32-bit seed drawn from ``numpy.random.SeedSequence([seed, episode])``.
    """
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


@dataclass
class EpisodeRecord:
    """What happened in one episode (passed to ``success_fn``)."""

    index: int
    """Episode index."""
    seed: int
    """Reset seed of the episode."""
    ret: float
    """Undiscounted return."""
    length: int
    """Number of steps."""
    terminated: bool
    """The env terminated the episode."""
    truncated: bool
    """The env (or its ``TimeLimit``) truncated it, or the harness's step cap stopped it."""
    capped: bool
    """The harness's step cap stopped it."""
    collisions: int
    """Steps with ``info["collision"]`` true."""
    violations: int
    """Steps where ``violation_fn`` reported a violation (its counts summed)."""
    last_obs: Any
    """Final observation."""
    last_info: dict
    """Final ``info``."""
    success: bool | None = None
    """Success, if defined (see :func:`evaluate`)."""
    step_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Seconds per ``controller.act`` call."""
    observations: np.ndarray | None = None
    """``(T+1, obs_dim)`` observations when trajectories are kept."""
    actions: np.ndarray | None = None
    """``(T, ...)`` actions when trajectories are kept."""
    rewards: np.ndarray | None = None
    """``(T,)`` rewards when trajectories are kept."""


def _default_success(ep: EpisodeRecord) -> bool | None:
    info = ep.last_info
    if "reached_goal" in info:
        return bool(info["reached_goal"]) and ep.collisions == 0
    if "is_success" in info:
        return bool(info["is_success"])
    if "success" in info:
        return bool(info["success"])
    return None


@dataclass
class EvaluationResult:
    """Per-episode measurements of :func:`evaluate` and their summary."""

    env_id: str
    """Env id (or class name)."""
    seed: int
    """Evaluation seed."""
    episodes: list[EpisodeRecord]
    """One record per episode."""
    label: str = ""
    """Free text naming the controller (copied into rows and the summary)."""

    @property
    def returns(self) -> np.ndarray:
        """Episode returns ``(E,)``."""
        return np.array([e.ret for e in self.episodes], dtype=float)

    @property
    def lengths(self) -> np.ndarray:
        """Episode lengths ``(E,)``."""
        return np.array([e.length for e in self.episodes], dtype=int)

    @property
    def success(self) -> np.ndarray:
        """Success per episode ``(E,)`` as float: 1, 0, or NaN where undefined."""
        return np.array([np.nan if e.success is None else float(e.success) for e in self.episodes])

    @property
    def collisions(self) -> np.ndarray:
        """Collision steps per episode ``(E,)``."""
        return np.array([e.collisions for e in self.episodes], dtype=int)

    @property
    def violations(self) -> np.ndarray:
        """Constraint violations per episode ``(E,)``."""
        return np.array([e.violations for e in self.episodes], dtype=int)

    @property
    def step_times(self) -> np.ndarray:
        """Seconds of every ``controller.act`` call, all episodes concatenated."""
        if not self.episodes:
            return np.zeros(0)
        return np.concatenate([e.step_times for e in self.episodes])

    def compute_time(self, q: float) -> float:
        """Quantile ``q`` (in [0, 1]) of the per-step compute time in seconds (NaN if no steps)."""
        t = self.step_times
        return float(np.quantile(t, q)) if t.size else float("nan")

    def summary(self) -> dict[str, Any]:
        """Aggregate numbers.

        Returns
        -------
        dict
            ``label, env, seed, episodes, return_mean, return_std, return_min, return_max, return_median,
            length_mean, success_rate`` (NaN if undefined), ``terminated, truncated, capped`` (counts),
            ``collision_steps, episodes_with_collision, violations, compute_ms_median, compute_ms_p95,
            compute_ms_mean, steps``.
        """
        r = self.returns
        s = self.success
        t = self.step_times
        defined = ~np.isnan(s)
        return {
            "label": self.label,
            "env": self.env_id,
            "seed": self.seed,
            "episodes": len(self.episodes),
            "return_mean": float(r.mean()) if r.size else float("nan"),
            "return_std": float(r.std()) if r.size else float("nan"),
            "return_min": float(r.min()) if r.size else float("nan"),
            "return_max": float(r.max()) if r.size else float("nan"),
            "return_median": float(np.median(r)) if r.size else float("nan"),
            "length_mean": float(self.lengths.mean()) if r.size else float("nan"),
            "success_rate": float(s[defined].mean()) if defined.any() else float("nan"),
            "terminated": int(sum(e.terminated for e in self.episodes)),
            "truncated": int(sum(e.truncated for e in self.episodes)),
            "capped": int(sum(e.capped for e in self.episodes)),
            "collision_steps": int(self.collisions.sum()),
            "episodes_with_collision": int((self.collisions > 0).sum()),
            "violations": int(self.violations.sum()),
            "compute_ms_median": 1e3 * self.compute_time(0.5),
            "compute_ms_p95": 1e3 * self.compute_time(0.95),
            "compute_ms_mean": 1e3 * float(t.mean()) if t.size else float("nan"),
            "steps": int(t.size),
        }

    def to_rows(self) -> list[dict[str, Any]]:
        """One dict per episode (for :func:`mpc_bridge.io.write_csv`).

        Returns
        -------
        list of dict
            Keys ``label, env, seed, episode, episode_seed, return, length, terminated, truncated, capped,
            success, collisions, violations, compute_ms_median, compute_ms_p95``.
        """
        rows = []
        for e in self.episodes:
            t = e.step_times
            rows.append(
                {
                    "label": self.label,
                    "env": self.env_id,
                    "seed": self.seed,
                    "episode": e.index,
                    "episode_seed": e.seed,
                    "return": e.ret,
                    "length": e.length,
                    "terminated": e.terminated,
                    "truncated": e.truncated,
                    "capped": e.capped,
                    "success": "" if e.success is None else bool(e.success),
                    "collisions": e.collisions,
                    "violations": e.violations,
                    "compute_ms_median": 1e3 * float(np.median(t)) if t.size else float("nan"),
                    "compute_ms_p95": 1e3 * float(np.quantile(t, 0.95)) if t.size else float("nan"),
                }
            )
        return rows


def _has_time_limit(env: gym.Env) -> bool:
    """Fallback for envs with no registered spec: a ``TimeLimit``, or an env-level ``max_steps`` attribute."""
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps is not None:
        return True
    inner = env.unwrapped
    if getattr(inner, "max_steps", None) is not None:
        return True
    return getattr(getattr(inner, "config", None), "max_steps", None) is not None


def step_cap_for(env: gym.Env, env_id: str | None = None) -> int | None:
    """The harness's default step cap of ``env`` (used when ``max_steps`` is not given).

    Rule: an env id whose registered :class:`~mpc_bridge.envs.registry.EnvSpec` has a ``step_cap`` (envs with
    no time limit: Cliff Walking's 100) takes it. Otherwise (a spec without a cap, or no spec) there is no cap
    when the env has a ``TimeLimit`` or its own ``max_steps`` (attribute or ``config.max_steps``), else
    :data:`DEFAULT_STEP_CAP`: so an env made without its time limit still cannot loop forever.

    Parameters
    ----------
    env : gymnasium.Env
        The env.
    env_id : str, optional
        Its id (default ``env.spec.id`` when it has a spec).

    Returns
    -------
    int or None
    """
    if env_id is None and getattr(env, "spec", None) is not None:
        env_id = env.spec.id
    spec = find_env_spec(env_id) if env_id is not None else None
    if spec is not None and spec.step_cap is not None:
        return spec.step_cap
    return None if _has_time_limit(env) else DEFAULT_STEP_CAP


def _violation_count(value: Any) -> int:
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if value is None:
        return 0
    v = int(value)
    if v < 0:
        raise ValueError(f"violation_fn must return a bool or a non-negative count, got {value!r}")
    return v


def evaluate(
    controller: Controller,
    env: gym.Env | str,
    episodes: int = 10,
    seed: int = 0,
    *,
    max_steps: int | None = None,
    success_fn: Callable[[EpisodeRecord], bool] | None = None,
    violation_fn: Callable[[Any, dict], bool | int] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    options: Mapping[str, Any] | Sequence[Mapping[str, Any] | None] | None = None,
    keep_trajectories: bool = False,
    label: str = "",
    **kwargs: Any,
) -> EvaluationResult:
    """Run ``controller`` in ``env`` for ``episodes`` episodes and measure it.

    Parameters
    ----------
    controller : Controller
        Anything with ``reset(seed=None)`` and ``act(obs)`` (see :mod:`mpc_bridge.adapters` to wrap a policy).
    env : gymnasium.Env or str
        An env, or an id for ``gymnasium.make(env, **env_kwargs)`` (made here and closed at the end).
    episodes : int, default 10
        Number of episodes (>= 1).
    seed : int, default 0
        Evaluation seed; episode ``i`` uses ``episode_seed(seed, i)`` for the env and the controller.
    max_steps : int, optional
        Step cap per episode (reaching it counts as truncation, ``capped=True``). Default: :func:`step_cap_for`
        (the registered spec's ``step_cap``, e.g. 100 for Cliff Walking and none for envs with a time limit; for
        an id with no spec, none when the env has a time limit, else :data:`DEFAULT_STEP_CAP`).
    success_fn : callable, optional
        ``success_fn(record) -> bool`` on the finished :class:`EpisodeRecord`. Default: ``info["reached_goal"]``
        and no collision step, or ``info["is_success"]`` / ``info["success"]`` of the last step, else undefined.
    violation_fn : callable, optional
        ``violation_fn(obs, info) -> bool or int`` after every step (obs the new observation).
    env_kwargs : mapping, optional
        Keyword arguments of ``gymnasium.make`` when ``env`` is an id.
    options : mapping or sequence of mappings, optional
        Reset options: one mapping for every episode, or a sequence with one entry (or None) per episode.
    keep_trajectories : bool, default False
        Store observations, actions and rewards in each record.
    label : str, default ""
        Name of the controller, copied into the result.
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    EvaluationResult
        Per-episode records and summaries.
    """
    reject_unknown("evaluate", kwargs)
    if not isinstance(controller, Controller):
        raise ValueError(
            "controller must implement the Controller protocol (reset(seed=None), act(obs)); "
            "wrap a plain policy with mpc_bridge.adapters.PolicyController"
        )
    check_positive("episodes", episodes, integer=True)
    check_positive("seed", seed, strict=False, integer=True)
    if max_steps is not None:
        check_positive("max_steps", max_steps, integer=True)
    for name, fn in (("success_fn", success_fn), ("violation_fn", violation_fn)):
        if fn is not None and not callable(fn):
            raise ValueError(f"{name} must be callable, got {type(fn).__name__}")
    if options is None or isinstance(options, Mapping):
        per_episode = [options] * episodes
    else:
        per_episode = list(options)
        if len(per_episode) != episodes:
            raise ValueError(f"options must be a mapping or a sequence of {episodes} entries, got {len(per_episode)}")
    owns_env = isinstance(env, str)
    if owns_env:
        env_id = env
        env = gym.make(env, **dict(env_kwargs or {}))
    else:
        if env_kwargs:
            raise ValueError("env_kwargs is only used when env is an id string")
        if not isinstance(env, gym.Env):
            raise ValueError(f"env must be a gymnasium.Env or an env id, got {type(env).__name__}")
        env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    cap = max_steps if max_steps is not None else step_cap_for(env, env_id)

    records = []
    try:
        for i in range(episodes):
            ep_seed = episode_seed(seed, i)
            opts = per_episode[i]
            obs, info = env.reset(seed=ep_seed, options=None if opts is None else dict(opts))
            controller.reset(seed=ep_seed)
            ret, length, collisions, violations = 0.0, 0, 0, 0
            terminated = truncated = capped = False
            times: list[float] = []
            traj_obs, traj_act, traj_rew = ([obs], [], []) if keep_trajectories else (None, None, None)
            while True:
                t0 = time.perf_counter()
                action = controller.act(obs)
                times.append(time.perf_counter() - t0)
                obs, reward, terminated, truncated, info = env.step(action)
                ret += float(reward)
                length += 1
                if info.get("collision", False):
                    collisions += 1
                if violation_fn is not None:
                    violations += _violation_count(violation_fn(obs, info))
                if keep_trajectories:
                    traj_obs.append(obs)
                    traj_act.append(action)
                    traj_rew.append(reward)
                if terminated or truncated:
                    break
                if cap is not None and length >= cap:
                    truncated = capped = True
                    break
            rec = EpisodeRecord(
                index=i,
                seed=ep_seed,
                ret=ret,
                length=length,
                terminated=bool(terminated),
                truncated=bool(truncated),
                capped=capped,
                collisions=collisions,
                violations=violations,
                last_obs=obs,
                last_info=dict(info),
                step_times=np.asarray(times),
            )
            if keep_trajectories:
                rec.observations = np.asarray(traj_obs)
                rec.actions = np.asarray(traj_act)
                rec.rewards = np.asarray(traj_rew, dtype=float)
            rec.success = (success_fn or _default_success)(rec)
            if rec.success is not None:
                rec.success = bool(rec.success)
            records.append(rec)
    finally:
        if owns_env:
            env.close()
    return EvaluationResult(env_id=env_id, seed=int(seed), episodes=records, label=str(label))


def markdown_table(results: Sequence[EvaluationResult], columns: Sequence[str] | None = None) -> str:
    """A markdown table of :meth:`EvaluationResult.summary` rows.

    Parameters
    ----------
    results : sequence of EvaluationResult
        One row each.
    columns : sequence of str, optional
        Summary keys to show; default label, env, episodes, return mean/std/min, success rate, violations,
        compute median/p95.

    Returns
    -------
    str
        The table.
    """
    cols = list(
        columns
        or [
            "label",
            "env",
            "episodes",
            "return_mean",
            "return_std",
            "return_min",
            "success_rate",
            "violations",
            "compute_ms_median",
            "compute_ms_p95",
        ]
    )
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in results:
        s = r.summary()
        cells = []
        for c in cols:
            v = s[c]
            cells.append(
                f"{v:.3g}"
                if isinstance(v, float) and c.startswith("compute")
                else (f"{v:.2f}" if isinstance(v, float) else str(v))
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
