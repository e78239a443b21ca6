"""Training runs of the tabular suite: in memory (:func:`run_tabular`) or in a run folder (:func:`train_tabular`).

A run has one ``numpy.random.Generator``, made from its seed once (exploration, tie-breaking, planning
samples); the training env is reset with the seed once, at its first episode. The greedy policy is evaluated
after every episode (``eval_every``) on its own env instance through the harness
(:func:`mpc_bridge.evaluation.evaluate`, the one evaluation code path): episode ``i`` of every evaluation
resets with ``episode_seed(episode_seed(seed, 1), i)``, and an episode stops at the harness's step cap (the
registered cap of an env with no time limit: 100 for CliffWalking-v1) unless ``eval_max_steps`` sets one.
Same seed, same rows.

A run folder (lifecycle: :class:`mpc_bridge.runs.RunFolder`, shared with the deep loop) holds
``config.json``, ``eval.csv`` (``step, episode, eval_return_mean, eval_return_std`` and the cumulative
compute), ``episodes.csv`` (``episode, step, return, length`` and the compute columns), ``checkpoint.npz``
(data only: :data:`mpc_bridge.runs.NPZ`, read with ``allow_pickle=False``; every ``checkpoint_every`` episodes
and at least once a minute) while it runs and ``summary.json`` (the done marker, with ``wall_time_s`` over every
session) once finished.
All writes are atomic; a finished folder is not rerun, and a killed run resumes from its last checkpoint with
identical results.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from learned_mpc.options import TrainOptions
from learned_mpc.tabular.agents import TabularAgent, make_agent
from learned_mpc.tabular.config import TabularConfig, preset_config
from mpc_bridge.adapters import PolicyController
from mpc_bridge.checks import check_positive
from mpc_bridge.envs.registry import env_spec, find_env_spec, make_env
from mpc_bridge.evaluation import episode_seed
from mpc_bridge.evaluation import evaluate as harness_evaluate
from mpc_bridge.io import write_csv
from mpc_bridge.metrics import first_hold
from mpc_bridge.runs import NPZ, RunFolder, eval_summary

__all__ = [
    "TabularRun",
    "run_tabular",
    "train_tabular",
    "episodes_to_threshold",
    "config_from_options",
    "EPISODE_COLUMNS",
    "EVAL_COLUMNS",
    "CLIFF_OPTIMAL_RETURN",
    "OUTPUTS",
]

CLIFF_OPTIMAL_RETURN = float(env_spec("CliffWalking-v1").threshold)
"""Optimal undiscounted return of CliffWalking-v1 (13 steps of -1): its registered greedy-evaluation threshold."""

EPISODE_COLUMNS = (
    "episode", "step", "return", "length", "terminated", "value_updates", "model_lookups",
    "value_updates_per_step", "model_lookups_per_step", "cumulative_value_updates",
    "cumulative_model_lookups", "eval_return",
)
"""Columns of ``episodes.csv``: per-episode compute (Q-table writes, model outcome reads) next to returns."""

EVAL_COLUMNS = ("step", "episode", "eval_return_mean", "eval_return_std", "cumulative_value_updates",
                "cumulative_model_lookups")
"""Columns of ``eval.csv``."""

OUTPUTS = ("eval.csv", "episodes.csv")
"""Files a tabular run writes besides ``config.json``, its checkpoint and ``summary.json``."""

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
        count) over at least SPEC 8's span (the last 3, or 10% of the returns), or ``None`` if the last return is
        below it, the final stretch is shorter (reached at the end) or there are none:
        :func:`mpc_bridge.metrics.first_hold` over the episode numbers.
    """
    values = np.asarray(returns, dtype=float)
    if values.ndim != 1:
        raise ValueError(f"returns must be 1-D, got shape {values.shape}")
    hold = first_hold(np.arange(1, values.size + 1), values, threshold - 1e-9)
    return None if np.isnan(hold) else int(hold)


def _discrete_size(space: gym.Space, name: str) -> int:
    if not isinstance(space, gym.spaces.Discrete) or int(space.start) != 0:
        raise ValueError(f"the tabular suite needs a Discrete {name} space starting at 0, got {space}")
    return int(space.n)


def _same(obs: Any) -> Any:
    return obs


def _no_episode_state(seed: int | None) -> None:
    """The greedy policy keeps nothing between episodes."""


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
        Seed of the run's generator and of the training env's first reset; the greedy evaluations run with the
        harness seed ``episode_seed(seed, 1)``.
    """

    def __init__(self, config: TabularConfig, env_id: str = "CliffWalking-v1", seed: int = 0) -> None:
        if not isinstance(config, TabularConfig):
            raise ValueError(f"config must be a TabularConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.config = config
        self.env_id = env_id
        self.seed = int(seed)
        self.env = make_env(env_id, **config.env_kwargs)
        self.eval_env = make_env(env_id, **config.env_kwargs)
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
        self._controller = PolicyController(self.agent.act, obs_to_state=_same, reset_fn=_no_episode_state)

    # -- running ----------------------------------------------------------------------------------------
    def evaluate(self) -> tuple[float, float]:
        """Greedy return of the current Q table through the harness: mean and std over ``config.eval_episodes``.

        Episode ``i`` resets with ``episode_seed(episode_seed(seed, 1), i)`` (the same at every evaluation) and
        is capped at ``config.eval_max_steps`` steps, or the harness's cap when that is None.

        Returns
        -------
        tuple of float
            ``(mean, std)`` of the greedy returns.
        """
        result = harness_evaluate(self._controller, self.eval_env, self.config.eval_episodes,
                                  episode_seed(self.seed, 1), max_steps=self.config.eval_max_steps)
        returns = result.returns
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

    def episodes_to_threshold(self, threshold: float | None = None) -> int | None:
        """The training episode after which the greedy return holds at or above ``threshold``.

        Parameters
        ----------
        threshold : float, optional
            The threshold; default the env's registered one (``env_spec(env_id).threshold``, -13 on Cliff Walking).

        Returns
        -------
        int or None
            The episode number of the first evaluation from which the threshold holds to the end (see
            :func:`episodes_to_threshold`; with ``eval_every > 1`` evaluations fall every few episodes), or None.
        """
        if threshold is None:
            threshold = env_spec(self.env_id).threshold
            if threshold is None:
                raise ValueError(f"env {self.env_id!r} has no registered threshold; pass threshold=")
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
        if state["env_rng"] is not None:
            self.env.reset(seed=self.seed)  # the order-enforcing wrapper wants a reset; the state is then replaced
            _set_rng_state(self.env, state["env_rng"])
            self._seeded = True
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
    """The :class:`TabularConfig` that a :class:`~learned_mpc.options.TrainOptions` describes.

    Parameters
    ----------
    options : TrainOptions
        ``algo``, ``preset``, ``horizon`` (n or N), ``eval_every``, ``eval_episodes`` and ``overrides``
        (any :class:`TabularConfig` field, e.g. ``n_planning``, ``alpha``, ``epsilon``, ``sarsa``) are used;
        ``buffer_size`` and ``model="joint"`` do not apply to the tabular suite and raise ``ValueError``.
        (:class:`TrainOptions` already refuses a field given both by name and in ``overrides`` with two values.)

    Returns
    -------
    TabularConfig
        The validated settings.
    """
    if not isinstance(options, TrainOptions):
        raise ValueError(f"options must be a TrainOptions, got {type(options).__name__}")
    if options.buffer_size is not None:
        raise ValueError(f"buffer_size does not apply to the tabular algo {options.algo!r} (it has no replay buffer)")
    if options.model != "separate":
        raise ValueError(f"model must be 'separate' for the tabular algo {options.algo!r} (a table of (r, s')), "
                         f"got {options.model!r}")
    overrides = {k: v for k, v in options.overrides.items() if k not in ("steps", "episodes")}
    for name in ("horizon", "eval_every", "eval_episodes"):
        if getattr(options, name) is not None:
            overrides[name] = getattr(options, name)
    return preset_config(options.algo, options.preset, **overrides)


def _budget(options: TrainOptions) -> tuple[int | None, int | None]:
    episodes = options.episodes if options.episodes is not None else options.overrides.get("episodes")
    steps = options.steps if options.steps is not None else options.overrides.get("steps")
    if episodes is None and steps is None:
        episodes = DEFAULT_EPISODES["quick" if options.quick else "full"]
    return _check_budget(episodes, steps)


def train_tabular(options: TrainOptions, *, callback: Callable[[TabularRun, dict[str, Any]], None] | None = None,
                  stop_after_checkpoints: int | None = None) -> dict[str, Any]:
    """Run (or resume, or return) one tabular training run in the folder ``options.out``.

    Parameters
    ----------
    options : TrainOptions
        The run's options (see :func:`config_from_options` for how they map to the settings). The budget is
        ``options.episodes`` or ``options.steps``; without either, 500 episodes (150 with ``quick``).
    callback : callable, optional
        Called as ``callback(run, row)`` after every episode (after that episode's checkpoint, when one is
        due); it may raise to interrupt the run, which a later call resumes.
    stop_after_checkpoints : int, optional
        Test hook: raise :class:`mpc_bridge.runs.RunKilled` right after this many checkpoints of this call.

    Returns
    -------
    dict
        Summary: final, best and mean greedy return, ``first_reach`` / ``first_hold`` (env steps) and
        ``episodes_to_threshold`` (episodes) of the env's registered threshold (-13 on Cliff Walking;
        ``None`` for never or an env without one), budget, compute, ``wall_time_s`` over every session, and
        the output paths.
    """
    config = config_from_options(options)
    episodes, steps = _budget(options)
    if episodes is not None and config.eval_every > episodes:
        raise ValueError(f"eval_every={config.eval_every} is longer than the run (episodes={episodes}): give "
                         f"--eval-every {episodes} or less, or more --episodes")
    # resolved settings first: a difference is reported by its resolved value (episodes=500, not episodes=null)
    record = {"episodes": episodes, "steps": steps, "config": config.to_dict(), "options": options.identity()}
    folder = RunFolder(options.out, record, resume=options.resume, serializer=NPZ, outputs=OUTPUTS,
                       stop_after_checkpoints=stop_after_checkpoints)
    if folder.state() == "done":
        return folder.summary()
    run = TabularRun(config, options.env_id, options.seed)
    try:
        with folder:
            return _train(folder, run, options, episodes, steps, callback)
    finally:
        run.close()


def _train(folder: RunFolder, run: TabularRun, options: TrainOptions, episodes: int | None, steps: int | None,
           callback: Callable[[TabularRun, dict[str, Any]], None] | None) -> dict[str, Any]:
    if folder.state() == "partial":
        folder.load_checkpoint(run.load_state_dict)

    def write_csvs() -> None:
        write_csv(folder.output("eval.csv"), run.eval_rows, EVAL_COLUMNS)
        write_csv(folder.output("episodes.csv"), run.episode_rows, EPISODE_COLUMNS)

    from tqdm import tqdm

    total = episodes if episodes is not None else steps
    with tqdm(total=total, initial=run.episode if episodes is not None else run.total_steps,
              disable=not options.progress, desc=f"{options.algo} seed {options.seed}", leave=False) as bar:
        while not run.done(episodes, steps):
            before = run.total_steps
            row = run.run_episode(step_limit=steps)
            bar.update(1 if episodes is not None else run.total_steps - before)
            due = run.episode % run.config.checkpoint_every == 0 or folder.checkpoint_due()
            if due and not run.done(episodes, steps):
                write_csvs()
                folder.save_checkpoint(run.state_dict())
            if callback is not None:
                callback(run, row)
    write_csvs()
    spec = find_env_spec(options.env_id)
    threshold = None if spec is None else spec.threshold
    agent = run.agent
    summary = {
        "env_id": options.env_id, "algo": options.algo, "seed": options.seed, "horizon": run.config.horizon,
        "episodes": run.episode, "steps": run.total_steps,
        **eval_summary(run.eval_rows, threshold),
        "episodes_to_threshold": None if threshold is None else run.episodes_to_threshold(threshold),
        "value_updates": agent.value_updates, "model_lookups": agent.model_lookups,
        "value_updates_per_step": agent.value_updates / max(run.total_steps, 1),
        "model_lookups_per_step": agent.model_lookups / max(run.total_steps, 1),
    }
    return folder.finish(summary)
