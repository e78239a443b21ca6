"""Training runs of the tabular suite: in memory (:func:`run_tabular`) or in a run folder (:func:`train_tabular`).

A run has one ``numpy.random.Generator``, made from its seed once (exploration, tie-breaking, planning
samples); the training env is reset with the seed once, at its first episode, and the greedy-evaluation env
likewise. The greedy policy is evaluated after every episode (``eval_every``) on its own env instance, with a
step cap (CliffWalking-v1 has no time limit). Same seed, same rows.

A run folder holds ``config.json``, ``eval.csv`` (``step, episode, eval_return_mean, eval_return_std`` and
the cumulative compute), ``episodes.csv`` (``episode, step, return, length`` and the compute columns),
``checkpoint.pkl`` while it runs and ``summary.json`` once finished. All writes are atomic; a finished folder
is not rerun, and a killed run resumes from its last checkpoint with identical results.
"""

from __future__ import annotations

import json
import pickle
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from learned_mpc.tabular.agents import TabularAgent, make_agent
from learned_mpc.tabular.config import TabularConfig, preset_config
from mpc_bridge.checks import check_positive
from mpc_bridge.io import atomic_write, read_json, write_csv, write_json

if TYPE_CHECKING:  # pragma: no cover
    from learned_mpc.run import TrainOptions

__all__ = [
    "TabularRun",
    "run_tabular",
    "train_tabular",
    "episodes_to_threshold",
    "config_from_options",
    "EPISODE_COLUMNS",
    "EVAL_COLUMNS",
    "CLIFF_OPTIMAL_RETURN",
]

CLIFF_OPTIMAL_RETURN = -13.0
"""Optimal undiscounted return of CliffWalking-v1 (13 steps of -1): the greedy-evaluation threshold."""

EPISODE_COLUMNS = (
    "episode", "step", "return", "length", "terminated", "value_updates", "model_lookups",
    "value_updates_per_step", "model_lookups_per_step", "cumulative_value_updates",
    "cumulative_model_lookups", "eval_return",
)
"""Columns of ``episodes.csv``: per-episode compute (Q-table writes, model outcome reads) next to returns."""

EVAL_COLUMNS = ("step", "episode", "eval_return_mean", "eval_return_std", "cumulative_value_updates",
                "cumulative_model_lookups")
"""Columns of ``eval.csv``."""

DEFAULT_EPISODES = {"full": 500, "quick": 150}
"""Episode budget when none is given (the authors ran 400-500 episodes)."""


def episodes_to_threshold(returns: Sequence[float], threshold: float = CLIFF_OPTIMAL_RETURN) -> int | None:
    """The first episode after which the evaluation return holds at or above ``threshold`` to the end.

    Parameters
    ----------
    returns : sequence of float
        Greedy evaluation return after episode 1, 2, ... (one per episode).
    threshold : float, default -13
        The threshold.

    Returns
    -------
    int or None
        The 1-based episode ``e`` such that ``returns[e-1:]`` are all ``>= threshold`` (a lone spike does not
        count), or ``None`` if the last return is below it (or there are none).
    """
    values = np.asarray(returns, dtype=float)
    if values.ndim != 1:
        raise ValueError(f"returns must be 1-D, got shape {values.shape}")
    below = np.flatnonzero(values < threshold - 1e-9)
    if values.size == 0 or (below.size and below[-1] == values.size - 1):
        return None
    return int(below[-1] + 2) if below.size else 1


def _discrete_size(space: gym.Space, name: str) -> int:
    if not isinstance(space, gym.spaces.Discrete) or int(space.start) != 0:
        raise ValueError(f"the tabular suite needs a Discrete {name} space starting at 0, got {space}")
    return int(space.n)


def _rng_state(env: gym.Env) -> dict[str, Any]:
    return env.unwrapped.np_random.bit_generator.state


def _set_rng_state(env: gym.Env, state: dict[str, Any]) -> None:
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    env.unwrapped.np_random = np.random.Generator(bit_generator)


class TabularRun:
    """One tabular training run, episode by episode, with its state for checkpoints.

    Parameters
    ----------
    config : TabularConfig
        The learner's settings.
    env_id : str, default "CliffWalking-v1"
        Gymnasium id of an env with Discrete observation and action spaces.
    seed : int, default 0
        Seed of the run's generator and of the envs' first reset.
    """

    def __init__(self, config: TabularConfig, env_id: str = "CliffWalking-v1", seed: int = 0) -> None:
        if not isinstance(config, TabularConfig):
            raise ValueError(f"config must be a TabularConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.config = config
        self.env_id = env_id
        self.seed = int(seed)
        self.env = gym.make(env_id, **config.env_kwargs)
        self.eval_env = gym.make(env_id, **config.env_kwargs)
        n_states = _discrete_size(self.env.observation_space, "observation")
        n_actions = _discrete_size(self.env.action_space, "action")
        self.rng = np.random.default_rng(self.seed)
        self.agent: TabularAgent = make_agent(config, n_states, n_actions, self.rng)
        self.episode = 0
        """Episodes finished."""
        self.total_steps = 0
        """Real env steps taken."""
        self.episode_rows: list[dict[str, Any]] = []
        self.eval_rows: list[dict[str, Any]] = []
        self._seeded = False
        self._eval_seeded = False

    # -- running ----------------------------------------------------------------------------------------
    def evaluate(self) -> tuple[float, float]:
        """Greedy return of the current Q table: mean and std over ``config.eval_episodes`` capped episodes."""
        env, greedy = self.eval_env, self.agent.act
        returns = []
        for _ in range(self.config.eval_episodes):
            obs, _ = env.reset(seed=None if self._eval_seeded else self.seed)
            self._eval_seeded = True
            total = 0.0
            for _ in range(self.config.eval_max_steps):
                obs, r, terminated, truncated, _ = env.step(greedy(obs))
                total += float(r)
                if terminated or truncated:
                    break
            returns.append(total)
        return float(np.mean(returns)), float(np.std(returns))

    def run_episode(self, step_limit: int | None = None) -> dict[str, Any]:
        """Train for one episode (and evaluate after it when due); return its ``episodes.csv`` row.

        Parameters
        ----------
        step_limit : int, optional
            Cut the episode (truncation, not termination) once the run has taken this many real steps.

        Returns
        -------
        dict
            The episode's row (columns :data:`EPISODE_COLUMNS`).
        """
        agent, env, cap = self.agent, self.env, self.config.max_episode_steps
        updates0, lookups0 = agent.value_updates, agent.model_lookups
        obs, _ = env.reset(seed=None if self._seeded else self.seed)
        self._seeded = True
        action = agent.start(obs)
        total, length, terminated = 0.0, 0, False
        while action is not None:
            obs, r, terminated, truncated, _ = env.step(action)
            length += 1
            self.total_steps += 1
            total += float(r)
            if cap is not None and length >= cap:
                truncated = True
            if step_limit is not None and self.total_steps >= step_limit:
                truncated = True
            action = agent.step(float(r), obs, bool(terminated), bool(truncated))
        self.episode += 1
        updates, lookups = agent.value_updates - updates0, agent.model_lookups - lookups0
        row = {
            "episode": self.episode, "step": self.total_steps, "return": total, "length": length,
            "terminated": bool(terminated), "value_updates": updates, "model_lookups": lookups,
            "value_updates_per_step": updates / length, "model_lookups_per_step": lookups / length,
            "cumulative_value_updates": agent.value_updates, "cumulative_model_lookups": agent.model_lookups,
            "eval_return": "",
        }
        if self.episode % self.config.eval_every == 0:
            mean, std = self.evaluate()
            row["eval_return"] = mean
            self.eval_rows.append({
                "step": self.total_steps, "episode": self.episode, "eval_return_mean": mean,
                "eval_return_std": std, "cumulative_value_updates": agent.value_updates,
                "cumulative_model_lookups": agent.model_lookups,
            })
        self.episode_rows.append(row)
        return row

    def done(self, episodes: int | None, steps: int | None) -> bool:
        """Whether the budget is spent.

        Parameters
        ----------
        episodes : int or None
            Budget in episodes (used when given).
        steps : int or None
            Budget in real steps (used when ``episodes`` is None).

        Returns
        -------
        bool
            True once the run has used its budget.
        """
        if episodes is not None:
            return self.episode >= episodes
        return self.total_steps >= steps

    def eval_returns(self) -> list[float]:
        """Greedy evaluation returns so far, in order."""
        return [row["eval_return_mean"] for row in self.eval_rows]

    def episodes_to_threshold(self, threshold: float = CLIFF_OPTIMAL_RETURN) -> int | None:
        """The training episode after which the greedy return holds at or above ``threshold``.

        Parameters
        ----------
        threshold : float, default -13
            The threshold.

        Returns
        -------
        int or None
            The episode number of the first evaluation from which the threshold holds to the end (see
            :func:`episodes_to_threshold`; with ``eval_every > 1`` evaluations fall every few episodes), or None.
        """
        index = episodes_to_threshold(self.eval_returns(), threshold)
        return None if index is None else int(self.eval_rows[index - 1]["episode"])

    # -- checkpoints ------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the run identically (taken between episodes)."""
        agent = self.agent
        return {
            "q": agent.q.copy(), "value_updates": agent.value_updates,
            "model": None if agent.model is None else agent.model.state_dict(),
            "rng": self.rng.bit_generator.state, "env_rng": _rng_state(self.env) if self._seeded else None,
            "eval_env_rng": _rng_state(self.eval_env) if self._eval_seeded else None,
            "episode": self.episode, "total_steps": self.total_steps,
            "episode_rows": [dict(r) for r in self.episode_rows], "eval_rows": [dict(r) for r in self.eval_rows],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state saved by :meth:`state_dict`.

        Parameters
        ----------
        state : dict
            A dict returned by :meth:`state_dict` (of a run with the same settings, env and seed).
        """
        agent = self.agent
        agent.q[...] = state["q"]
        agent.value_updates = int(state["value_updates"])
        if agent.model is not None:
            agent.model.load_state_dict(state["model"])
        self.rng.bit_generator.state = state["rng"]
        for env, key, flag in ((self.env, "env_rng", "_seeded"), (self.eval_env, "eval_env_rng", "_eval_seeded")):
            if state[key] is not None:
                env.reset(seed=self.seed)  # the order-enforcing wrapper wants a reset; the state is then replaced
                _set_rng_state(env, state[key])
                setattr(self, flag, True)
        self.episode = int(state["episode"])
        self.total_steps = int(state["total_steps"])
        self.episode_rows = [dict(r) for r in state["episode_rows"]]
        self.eval_rows = [dict(r) for r in state["eval_rows"]]

    def close(self) -> None:
        """Close the envs."""
        self.env.close()
        self.eval_env.close()


def _check_budget(episodes: int | None, steps: int | None) -> tuple[int | None, int | None]:
    if episodes is not None and steps is not None:
        raise ValueError("give at most one of episodes and steps")
    if episodes is not None:
        check_positive("episodes", episodes, integer=True)
    if steps is not None:
        check_positive("steps", steps, integer=True)
    if episodes is None and steps is None:
        episodes = DEFAULT_EPISODES["full"]
    return episodes, steps


def run_tabular(
    config: TabularConfig,
    env_id: str = "CliffWalking-v1",
    *,
    episodes: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    callback: Callable[[TabularRun, dict[str, Any]], None] | None = None,
) -> TabularRun:
    """Run one tabular training run in memory (no files).

    Parameters
    ----------
    config : TabularConfig
        The learner's settings.
    env_id : str, default "CliffWalking-v1"
        Gymnasium id (Discrete observation and action spaces).
    episodes : int, optional
        Budget in episodes (default 500 when neither budget is given).
    steps : int, optional
        Budget in real env steps (the last episode is truncated at the budget).
    seed : int, default 0
        The run's seed.
    callback : callable, optional
        Called as ``callback(run, row)`` after every episode; it may raise to interrupt the run.

    Returns
    -------
    TabularRun
        The finished run (rows, agent, counters).
    """
    episodes, steps = _check_budget(episodes, steps)
    run = TabularRun(config, env_id, seed)
    try:
        while not run.done(episodes, steps):
            row = run.run_episode(step_limit=steps)
            if callback is not None:
                callback(run, row)
    finally:
        run.close()
    return run


# -- run folders --------------------------------------------------------------------------------------------
def config_from_options(options: TrainOptions) -> TabularConfig:
    """The :class:`TabularConfig` that a :class:`~learned_mpc.run.TrainOptions` describes.

    Parameters
    ----------
    options : TrainOptions
        ``algo``, ``preset``, ``horizon`` (n or N), ``eval_every``, ``eval_episodes`` and ``overrides``
        (any :class:`TabularConfig` field, e.g. ``n_planning``, ``alpha``, ``epsilon``, ``sarsa``) are used;
        ``buffer_size`` and ``model="joint"`` do not apply to the tabular suite and raise ``ValueError``.

    Returns
    -------
    TabularConfig
        The validated settings.
    """
    if options.buffer_size is not None:
        raise ValueError(f"buffer_size does not apply to the tabular algo {options.algo!r} (it has no replay buffer)")
    if options.model != "separate":
        raise ValueError(f"model must be 'separate' for the tabular algo {options.algo!r} (a table of (r, s')), "
                         f"got {options.model!r}")
    overrides = dict(options.overrides)
    for name, value in (("horizon", options.horizon), ("eval_every", options.eval_every),
                        ("eval_episodes", options.eval_episodes)):
        if value is None:
            continue
        if name in overrides and overrides[name] != value:
            raise ValueError(f"{name} given twice with different values: {value!r} and overrides {overrides[name]!r}")
        overrides[name] = value
    return preset_config(options.algo, options.preset, **overrides)


def _canonical(obj: Any) -> str:
    return json.dumps(json.loads(json.dumps(obj, default=str)), sort_keys=True)


def train_tabular(options: TrainOptions, *, callback: Callable[[TabularRun, dict[str, Any]], None] | None = None
                  ) -> dict[str, Any]:
    """Run (or resume, or return) one tabular training run in the folder ``options.out``.

    Parameters
    ----------
    options : TrainOptions
        The run's options (see :func:`config_from_options` for how they map to the settings). The budget is
        ``options.episodes`` or ``options.steps``; without either, 500 episodes (150 with ``quick``).
    callback : callable, optional
        Called as ``callback(run, row)`` after every episode (after that episode's checkpoint, when one is
        due); it may raise to interrupt the run, which a later call resumes.

    Returns
    -------
    dict
        Summary: final greedy return, episodes to the Cliff Walking threshold (-13), budget, compute and
        wall time, and the output paths.
    """
    config = config_from_options(options)
    episodes, steps = options.episodes, options.steps
    if episodes is None and steps is None:
        episodes = DEFAULT_EPISODES["quick" if options.quick else "full"]
    out = Path(options.out)
    record = {
        "env_id": options.env_id, "algo": options.algo, "seed": options.seed, "preset": options.preset,
        "quick": options.quick, "episodes": episodes, "steps": steps, "config": config.to_dict(),
    }
    paths = {name: out / name for name in ("config.json", "eval.csv", "episodes.csv", "summary.json")}
    checkpoint = out / "checkpoint.pkl"
    if options.resume and paths["config.json"].exists():
        if _canonical(read_json(paths["config.json"])) != _canonical(record):
            raise ValueError(f"out folder {str(out)!r} holds a different run (config.json differs); "
                             "use a new folder or resume=False")
        if paths["summary.json"].exists():
            return read_json(paths["summary.json"])
    elif not options.resume:
        for path in (*paths.values(), checkpoint):
            path.unlink(missing_ok=True)
    write_json(paths["config.json"], record)

    run = TabularRun(config, options.env_id, options.seed)
    if options.resume and checkpoint.exists():
        with open(checkpoint, "rb") as fh:
            run.load_state_dict(pickle.load(fh))

    def save() -> None:
        """Write the CSVs so far and the checkpoint, each atomically."""
        write_csv(paths["eval.csv"], run.eval_rows, EVAL_COLUMNS)
        write_csv(paths["episodes.csv"], run.episode_rows, EPISODE_COLUMNS)
        data = pickle.dumps(run.state_dict(), protocol=pickle.HIGHEST_PROTOCOL)
        atomic_write(checkpoint, lambda fh: fh.write(data))

    start = time.perf_counter()
    try:
        from tqdm import tqdm

        total = episodes if episodes is not None else steps
        with tqdm(total=total, initial=run.episode if episodes is not None else run.total_steps,
                  disable=not options.progress, desc=f"{options.algo} seed {options.seed}", leave=False) as bar:
            while not run.done(episodes, steps):
                before = run.total_steps
                row = run.run_episode(step_limit=steps)
                bar.update(1 if episodes is not None else run.total_steps - before)
                if run.episode % config.checkpoint_every == 0:
                    save()
                if callback is not None:
                    callback(run, row)
        save()
    finally:
        run.close()
    returns = run.eval_returns()
    summary = {
        "env_id": options.env_id, "algo": options.algo, "seed": options.seed, "horizon": config.horizon,
        "episodes": run.episode, "steps": run.total_steps,
        "final_eval_return": returns[-1] if returns else None,
        "mean_eval_return": float(np.mean(returns)) if returns else None,
        "episodes_to_threshold": run.episodes_to_threshold() if options.env_id.startswith("CliffWalking") else None,
        "threshold": CLIFF_OPTIMAL_RETURN if options.env_id.startswith("CliffWalking") else None,
        "value_updates": run.agent.value_updates, "model_lookups": run.agent.model_lookups,
        "value_updates_per_step": run.agent.value_updates / max(run.total_steps, 1),
        "model_lookups_per_step": run.agent.model_lookups / max(run.total_steps, 1),
        "wall_time_s": time.perf_counter() - start,
        "out": str(out), "files": {k: str(v) for k, v in paths.items()},
    }
    write_json(paths["summary.json"], summary)
    checkpoint.unlink(missing_ok=True)
    return summary
