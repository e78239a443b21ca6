"""The training loop of the deep agents: ``train_deep(options)`` behind ``mpc-bridge train``.

The folder's lifecycle (record, checkpoints, resume, the done marker, wall time) is
:class:`mpc_bridge.runs.RunFolder`, shared with the tabular loop. A run folder holds:

- ``config.json``: the options (less the folder's path and the presentation fields), the agent config and
  the run settings: everything that sets the result;
- ``eval.csv``: ``step, episode, eval_return_mean, eval_return_std`` (deterministic evaluation through the
  harness :func:`mpc_bridge.evaluation.evaluate` at step 0, every ``eval_every`` env steps and at the end,
  over ``eval_episodes`` episodes whose reset seeds are the same at every evaluation point);
- ``episodes.csv``: ``episode, step, return, length`` and ``q_loss, actor_loss, model_loss`` (means over
  the episode's updates), ``model_val_error`` (the gate's held-out error), ``gate`` (0/1), ``weight`` (the
  ramp of the imagined terms), ``updates``;
- ``proxies.csv`` and ``proxy_buckets.csv`` (MPC variants only): the horizon bound's proxies at every
  evaluation point (:class:`learned_mpc.proxies.DeepProxyLog`: ``eps_m``, ``eps_pi``, the slope's bucket data,
  both argmins and the ``horizon`` in use); with ``horizon="auto"`` the log sets N at every evaluation point to
  the argmin of the Thm 4.3 form (``K`` = the updates of one evaluation interval, N in 1..6);
- with a :class:`mpc_bridge.action_filter.SafetyMonitor` (``train_deep(..., safety=)``, ``mpc-bridge train
  --safety-filter``): every action, in training and in evaluation, passes through the monitor's action filter
  before the env applies it and the buffer stores the *applied* action; ``episodes.csv`` gains
  :data:`SAFETY_EPISODE_COLUMNS` (``violations``: steps that broke the env's stated constraints, counted by the
  monitor's ``violation_fn``; ``interventions``: steps whose action the filter changed; ``uncertified``: steps
  where it could certify no action), ``eval.csv`` gains :data:`SAFETY_EVAL_COLUMNS` (totals over the
  evaluation's episodes), ``timing.csv`` gains ``filter_s`` (seconds spent in the training filter so far) and
  ``config.json`` records the monitor (``"safety"``). A run without a monitor writes exactly what it wrote before;
- ``timing.csv``: ``episode, step, wall_time`` (seconds of the run so far, over every session). Kept apart
  because it is the only output that differs between two runs with the same seed: ``eval.csv`` and
  ``episodes.csv`` are bit-for-bit identical on the same machine, and a resumed run writes the same bytes as
  an uninterrupted one;
- ``checkpoint.pt`` while it runs (every ``checkpoint_every`` env steps and at least once a minute, at an
  episode's end); ``agent.pt`` and ``summary.json`` (the one done marker, with
  ``wall_time_s``) at the end.

Checkpoint state (``torch.save``, inside the lifecycle's envelope): ``algo``, ``env_id``, ``agent`` (the
agent's ``state_dict``: networks, target networks, optimisers, model and its optimiser, gate state, its
generators), ``buffer`` (filled slots, pointers, sampler state), ``rng`` (the exploration generator's
state), ``torch_rng``, ``proxies`` (the proxy log's state, or ``None``), the counters (``step``, ``episode``,
``next_eval``, ``last_checkpoint``, ``evals``)
and the CSV rows so far. ``agent.pt`` holds ``format``, ``algo``, ``env_id``, ``config`` (the agent config
as a dict), ``obs_dim``, ``action`` (``n`` for discrete, ``low``/``high`` for boxes) and ``agent`` (the
state dict). :func:`load_agent` rebuilds the agent from either; the agent exposes ``model``
(``dynamics(s, a)``, ``reward(s, a)`` on batched torch tensors, or ``None`` for a baseline), ``critic`` and
``actor`` (``None`` for DQN).

Checkpoints are taken at episode ends, and every episode's reset seed is a function of (seed, episode),
so the env needs no state of its own in the checkpoint.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from learned_mpc.buffer import ReplayBuffer
from learned_mpc.options import TrainOptions, check_precision
from learned_mpc.presets import RunSettings, build_settings
from learned_mpc.proxies import BUCKET_COLUMNS, PROXY_COLUMNS, DeepProxyLog
from learned_mpc.termination import termination_for
from mpc_bridge.action_filter import FilteredController, SafetyMonitor
from mpc_bridge.adapters import PolicyController
from mpc_bridge.envs.registry import find_env_spec
from mpc_bridge.envs.registry import make_env as _registry_make_env
from mpc_bridge.evaluation import episode_seed
from mpc_bridge.evaluation import evaluate as harness_evaluate
from mpc_bridge.io import UnsafeFileError, atomic_write, read_json, write_csv
from mpc_bridge.runs import TORCH, RunFolder, eval_summary, load_torch, read_checkpoint

__all__ = ["train_deep", "load_agent", "make_env", "make_agent", "evaluate", "greedy_controller",
           "EPISODE_COLUMNS", "EVAL_COLUMNS", "TIMING_COLUMNS", "OUTPUTS", "SAFETY_EPISODE_COLUMNS",
           "SAFETY_EVAL_COLUMNS"]

EVAL_COLUMNS = ("step", "episode", "eval_return_mean", "eval_return_std")
EPISODE_COLUMNS = ("episode", "step", "return", "length", "q_loss", "actor_loss", "model_loss", "model_val_error",
                   "gate", "weight", "updates")
TIMING_COLUMNS = ("episode", "step", "wall_time")
SAFETY_EPISODE_COLUMNS = ("violations", "interventions", "uncertified")
"""Columns ``episodes.csv`` gains in a run with a :class:`~mpc_bridge.action_filter.SafetyMonitor`."""
SAFETY_EVAL_COLUMNS = ("eval_violations", "eval_interventions", "eval_uncertified", "eval_steps")
"""Columns ``eval.csv`` gains in a run with a monitor (totals over the evaluation's episodes)."""
OUTPUTS = ("eval.csv", "episodes.csv", "timing.csv", "agent.pt", "proxies.csv", "proxy_buckets.csv")
"""Files a deep run writes besides ``config.json``, its checkpoint and ``summary.json``."""
_FORMAT = 1


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def make_env(env_id: str, env_kwargs: dict[str, Any] | None = None) -> gym.Env:
    """``gymnasium.make`` with the project's envs registered and one clear line for an unknown id.

    Parameters
    ----------
    env_id : str
        Gymnasium id.
    env_kwargs : dict, optional
        Keyword arguments of the env.

    Returns
    -------
    gymnasium.Env
        The env (:func:`mpc_bridge.envs.registry.make_env`).
    """
    import mpc_bridge  # noqa: F401  (registers the mpc_bridge/ envs)

    return _registry_make_env(env_id, **(env_kwargs or {}))


def _check_spaces(algo: str, env_id: str, env: gym.Env) -> None:
    if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
        raise ValueError(f"env {env_id!r} must have a flat Box observation space, got {env.observation_space}")
    if algo.startswith("dqn") and not isinstance(env.action_space, gym.spaces.Discrete):
        raise ValueError(f"algo {algo!r} needs a discrete action space, env {env_id!r} has {env.action_space}; "
                         "use ddpg or ddpg-mpc")
    if algo.startswith("ddpg"):
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(f"algo {algo!r} needs a continuous (Box) action space, env {env_id!r} has {space}; "
                             "use dqn or dqn-mpc")
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"algo {algo!r} needs finite action bounds, env {env_id!r} has {space}")


def make_agent(algo: str, env_id: str, env: gym.Env, config: Any, seed: int = 0) -> Any:
    """Build the agent of ``algo`` for ``env`` (checks that the action space fits the algorithm).

    Parameters
    ----------
    algo : {"dqn", "dqn-mpc", "ddpg", "ddpg-mpc"}
        Algorithm.
    env_id : str
        Gymnasium id (selects the known termination function).
    env : gymnasium.Env
        An instance of the env.
    config : DQNConfig or DDPGConfig
        Agent settings.
    seed : int, default 0
        Seed of the network initialisation.

    Returns
    -------
    DQNAgent or DDPGAgent
        The agent.
    """
    from learned_mpc.agents.ddpg import DDPGAgent
    from learned_mpc.agents.dqn import DQNAgent

    _check_spaces(algo, env_id, env)
    obs_dim = int(env.observation_space.shape[0])
    term = termination_for(env_id, env)
    if algo.startswith("dqn"):
        return DQNAgent(obs_dim, int(env.action_space.n), config, term, seed=seed)
    return DDPGAgent(obs_dim, env.action_space.low, env.action_space.high, config, term, seed=seed)


def _same(obs: Any) -> Any:
    return obs


def _no_episode_state(seed: int | None) -> None:
    """The greedy policy keeps nothing between episodes."""


def greedy_controller(agent: Any) -> PolicyController:
    """The agent's greedy ``act`` as a :class:`~mpc_bridge.controller.Controller` for the harness.

    Parameters
    ----------
    agent : object
        Anything with ``act(obs)`` (observations are passed through unchanged; ``reset`` does nothing).

    Returns
    -------
    PolicyController
        The controller.
    """
    return PolicyController(agent.act, obs_to_state=_same, reset_fn=_no_episode_state)


def evaluate(agent: Any, env: gym.Env, episodes: int, seed: int, *, max_steps: int | None = None
             ) -> tuple[float, float]:
    """Mean and std of the greedy return over ``episodes`` episodes, through the harness.

    Parameters
    ----------
    agent : DQNAgent or DDPGAgent
        The agent (its greedy ``act`` is used, see :func:`greedy_controller`).
    env : gymnasium.Env
        Evaluation env (with its time limit).
    episodes : int
        Number of episodes.
    seed : int
        Run seed; the harness runs with the evaluation seed ``episode_seed(seed, 1)``, so episode ``i``
        resets with ``episode_seed(episode_seed(seed, 1), i)``, the same at every evaluation point.
    max_steps : int, optional
        Step cap of an episode (default the harness's: the registered cap of an env with no time limit).

    Returns
    -------
    tuple of float
        ``(mean, std)`` of the returns.
    """
    result = harness_evaluate(greedy_controller(agent), env, episodes, episode_seed(seed, 1), max_steps=max_steps)
    returns = result.returns
    return float(np.mean(returns)), float(np.std(returns))


def _config_record(options: TrainOptions, config: Any, run: RunSettings,
                   safety: SafetyMonitor | None = None) -> dict[str, Any]:
    # resolved settings first: a difference is reported by its resolved value (steps=4000, not steps=null)
    record = {"run": dataclasses.asdict(run), "agent_class": type(config).__name__, "agent": config.to_dict(),
              "options": options.identity()}
    if safety is not None:  # only then: the record (and so the identity) of every other run is unchanged
        record["safety"] = safety.record()
    return record


def _check_eval_interval(run: RunSettings) -> None:
    if run.steps is not None and run.eval_every > run.steps:
        raise ValueError(f"eval_every={run.eval_every} is longer than the run (steps={run.steps}): give "
                         f"--eval-every {run.steps} or less, or more --steps")


def train_deep(options: TrainOptions, *, stop_after_checkpoints: int | None = None,
               safety: SafetyMonitor | None = None) -> dict[str, Any]:
    """Run (or resume, or return) a deep-agent training run in the folder ``options.out``.

    Parameters
    ----------
    options : TrainOptions
        The run's options (``algo`` one of dqn, dqn-mpc, ddpg, ddpg-mpc).
    stop_after_checkpoints : int, optional
        Testing hook: raise :class:`mpc_bridge.runs.RunKilled` right after this many checkpoints of this call,
        as if the process had been killed there.
    safety : mpc_bridge.action_filter.SafetyMonitor, optional
        Filter every action (training and evaluation) through the monitor's action filter, store the applied
        action, and count violations and interventions (see the module's description of the outputs). The
        monitor's record enters ``config.json``: resuming a folder with another monitor is refused.

    Returns
    -------
    dict
        Summary: ``final_eval_return``, ``best_eval_return``, ``mean_eval_return``, ``first_reach``,
        ``first_hold`` (env steps; ``None`` for never) and ``threshold`` (the registered SPEC 8 threshold, or
        ``None``), ``steps``, ``episodes``, ``wall_time_s`` (over every session), the output paths.
    """
    if not isinstance(options, TrainOptions):
        raise ValueError(f"options must be a TrainOptions, got {type(options).__name__}")
    if safety is not None and not isinstance(safety, SafetyMonitor):
        raise ValueError(f"safety must be a mpc_bridge.action_filter.SafetyMonitor or None, got "
                         f"{type(safety).__name__}")
    algo, env_id = options.algo, options.env_id
    config, run = build_settings(
        algo, env_id, preset=options.preset, quick=options.quick, horizon=options.horizon, model=options.model,
        buffer_size=options.buffer_size, steps=options.steps, episodes=options.episodes,
        eval_every=options.eval_every, eval_episodes=options.eval_episodes, overrides=options.overrides)
    folder = RunFolder(options.out, _config_record(options, config, run, safety), resume=options.resume,
                       serializer=TORCH,
                       outputs=OUTPUTS, stop_after_checkpoints=stop_after_checkpoints)
    if folder.state() == "done":
        return folder.summary()
    check_precision(config.precision)  # a done run reads back on any CPU; a new one refuses emulated bf16

    seed = int(options.seed)
    env = make_env(env_id, run.env_kwargs)
    eval_env = None
    try:
        eval_env = make_env(env_id, run.env_kwargs)
        torch.set_num_threads(config.torch_threads)
        agent = make_agent(algo, env_id, env, config, seed=_seed(seed, 2))
        _check_eval_interval(run)
        with folder:
            return _train(folder, options, config, run, env, eval_env, agent, safety)
    finally:
        env.close()
        if eval_env is not None:
            eval_env.close()


def _train(folder: RunFolder, options: TrainOptions, config: Any, run: RunSettings, env: gym.Env,
           eval_env: gym.Env, agent: Any, safety: SafetyMonitor | None = None) -> dict[str, Any]:
    algo, env_id, seed = options.algo, options.env_id, int(options.seed)
    train_filter = eval_filter = None
    if safety is not None:  # two filters: an evaluation runs in the middle of a training episode
        train_filter, eval_filter = safety.new_filter(), safety.new_filter()
    episode_columns = EPISODE_COLUMNS + (SAFETY_EPISODE_COLUMNS if safety is not None else ())
    eval_columns = EVAL_COLUMNS + (SAFETY_EVAL_COLUMNS if safety is not None else ())
    timing_columns = TIMING_COLUMNS + (("filter_s",) if safety is not None else ())
    obs_dim = int(env.observation_space.shape[0])
    discrete = agent.discrete
    act_dim = 1 if discrete else int(env.action_space.shape[0])
    buffer = ReplayBuffer(config.buffer_size, obs_dim, act_dim, discrete, config.validation_fraction,
                          seed=_seed(seed, 3))
    rng = np.random.default_rng(_seed(seed, 4))
    proxies = _proxy_log(agent, buffer, env, options, seed)
    state: dict[str, Any] = {"step": 0, "episode": 0, "next_eval": 0, "last_checkpoint": 0, "evals": 0,
                             "eval_rows": [], "episode_rows": [], "timing_rows": []}
    if safety is not None:
        state["filter_s"] = 0.0
    if folder.state() == "partial":
        def restore(ckpt: dict[str, Any]) -> None:
            agent.load_state_dict(ckpt["agent"])
            buffer.load_state_dict(ckpt["buffer"])
            rng.bit_generator.state = ckpt["rng"]
            torch.set_rng_state(ckpt["torch_rng"])
            if proxies is not None and ckpt.get("proxies") is not None:
                proxies.load_state_dict(ckpt["proxies"])
            state.clear()
            state.update(ckpt["state"])

        folder.load_checkpoint(restore)

    low = None if discrete else env.action_space.low.astype(np.float64)
    high = None if discrete else env.action_space.high.astype(np.float64)
    n_actions = int(env.action_space.n) if discrete else 0
    learn_starts, train_freq, grad_steps = config.learning_starts, config.train_freq, config.gradient_steps

    def finished() -> bool:
        return state["step"] >= run.steps if run.steps is not None else state["episode"] >= run.episodes

    def do_eval() -> None:
        if safety is None:
            mean, std = evaluate(agent, eval_env, run.eval_episodes, seed)
            extra: dict[str, Any] = {}
        else:
            mean, std, extra = _evaluate_monitored(agent, eval_env, run.eval_episodes, seed, safety, eval_filter)
        state["eval_rows"].append({"step": state["step"], "episode": state["episode"], "eval_return_mean": mean,
                                   "eval_return_std": std, **extra})
        state["evals"] += 1
        if proxies is not None:
            learner = agent.learner
            proxies.measure(state["step"], episode=state["episode"], updates=agent.updates,
                            gate=int(learner.gate_open))

    def write_csvs() -> None:
        write_csv(folder.output("eval.csv"), state["eval_rows"], eval_columns)
        write_csv(folder.output("episodes.csv"), state["episode_rows"], episode_columns)
        write_csv(folder.output("timing.csv"), state["timing_rows"], timing_columns)
        if proxies is not None:
            write_csv(folder.output("proxies.csv"), proxies.rows, PROXY_COLUMNS)
            write_csv(folder.output("proxy_buckets.csv"), proxies.bucket_rows, BUCKET_COLUMNS)

    def checkpoint() -> None:
        state["last_checkpoint"] = state["step"]
        write_csvs()
        folder.save_checkpoint({"algo": algo, "env_id": env_id, "agent": agent.state_dict(),
                                "buffer": buffer.state_dict(), "rng": rng.bit_generator.state,
                                "torch_rng": torch.get_rng_state(), "state": state,
                                "proxies": None if proxies is None else proxies.state_dict()})

    total = run.steps if run.steps is not None else run.episodes
    from tqdm import tqdm

    bar = tqdm(total=total, initial=state["step"] if run.steps is not None else state["episode"],
               disable=not options.progress, desc=f"{algo} {env_id} seed {seed}", leave=False, mininterval=1.0)
    try:
        while not finished():
            if state["step"] == 0 and state["evals"] == 0:
                do_eval()
                state["next_eval"] = run.eval_every
            reset_seed = _seed(seed, 0, state["episode"])
            obs, _ = env.reset(seed=reset_seed)
            if train_filter is not None:
                train_filter.reset(reset_seed)
            ep_return, ep_len, done = 0.0, 0, False
            ep_safety = {"violations": 0, "interventions": 0, "uncertified": 0}
            sums = {"q_loss": 0.0, "actor_loss": 0.0, "model_loss": 0.0}
            counts = {"q_loss": 0, "actor_loss": 0, "model_loss": 0}
            ep_updates = 0
            while not done:
                step = state["step"]
                if step < learn_starts:
                    action = int(rng.integers(n_actions)) if discrete else rng.uniform(low, high)
                else:
                    action = agent.explore(obs, step, rng)
                if train_filter is not None:  # the agent learns from the action the env applies
                    t0 = time.perf_counter()
                    out = train_filter.filter_action(obs, action)
                    state["filter_s"] += time.perf_counter() - t0
                    action = out.action
                    ep_safety["interventions"] += int(bool(out.intervened))
                    ep_safety["uncertified"] += int(bool(out.uncertified))
                next_obs, reward, terminated, truncated, info = env.step(action)
                if safety is not None:
                    ep_safety["violations"] += safety.violations(next_obs, info)
                buffer.add(obs, action, reward, next_obs, terminated, truncated)
                obs = next_obs
                ep_return += float(reward)
                ep_len += 1
                done = terminated or truncated
                state["step"] = step = step + 1
                if step > learn_starts and step % train_freq == 0:
                    for _ in range(grad_steps):
                        losses = agent.update(buffer)
                        ep_updates += 1
                        for k, v in losses.items():
                            sums[k] += v
                            counts[k] += 1
                if step >= state["next_eval"]:
                    do_eval()
                    state["next_eval"] += run.eval_every
                if run.steps is not None:
                    if step % 100 == 0:
                        bar.update(100)
                    if step >= run.steps:
                        break
            if not done:
                break  # the step budget ended mid-episode: the partial episode is not logged
            state["episode"] += 1
            learner = agent.learner
            state["episode_rows"].append({
                "episode": state["episode"], "step": state["step"], "return": ep_return, "length": ep_len,
                **{k: (sums[k] / counts[k] if counts[k] else float("nan")) for k in sums},
                "model_val_error": learner.val_error if learner else float("nan"),
                "gate": int(learner.gate_open) if learner else 0,
                "weight": learner.weight() if learner else 0.0,
                "updates": ep_updates,
                **(ep_safety if safety is not None else {}),
            })
            state["timing_rows"].append({"episode": state["episode"], "step": state["step"],
                                         "wall_time": folder.wall_time(),
                                         **({"filter_s": state["filter_s"]} if safety is not None else {})})
            if run.episodes is not None:
                bar.update(1)
            due = state["step"] - state["last_checkpoint"] >= run.checkpoint_every or folder.checkpoint_due()
            if due and not finished():
                checkpoint()
    finally:
        bar.close()
    if not state["eval_rows"] or state["eval_rows"][-1]["step"] != state["step"]:
        do_eval()
    write_csvs()
    action_info = {"n": n_actions} if discrete else {"low": low.tolist(), "high": high.tolist()}
    agent_path = folder.output("agent.pt")
    blob = {"format": _FORMAT, "algo": algo, "env_id": env_id, "config": config.to_dict(), "obs_dim": obs_dim,
            "action": action_info, "env_kwargs": run.env_kwargs, "agent": agent.state_dict()}
    atomic_write(agent_path, lambda fh: torch.save(blob, fh))
    spec = find_env_spec(env_id)
    summary = {"algo": algo, "env_id": env_id, "seed": seed, "steps": state["step"], "episodes": state["episode"],
               **eval_summary(state["eval_rows"], None if spec is None else spec.threshold),
               "eval_csv": str(folder.path / "eval.csv"), "episodes_csv": str(folder.path / "episodes.csv"),
               "config_json": str(folder.config_path), "agent": str(agent_path)}
    if safety is not None:
        rows = state["episode_rows"]
        summary.update({f"train_{k}": int(sum(r[k] for r in rows)) for k in SAFETY_EPISODE_COLUMNS})
        summary["filter_ms_per_step"] = 1e3 * state["filter_s"] / max(1, state["step"])
    return folder.finish(summary)


def _evaluate_monitored(agent: Any, env: gym.Env, episodes: int, seed: int, safety: SafetyMonitor,
                        action_filter: Any) -> tuple[float, float, dict[str, int]]:
    """:func:`evaluate` with the greedy actions filtered (when the monitor filters) and the violations counted."""
    ctrl: Any = greedy_controller(agent)
    if action_filter is not None:
        ctrl = FilteredController(ctrl, action_filter)
    result = harness_evaluate(ctrl, env, episodes, episode_seed(seed, 1), violation_fn=safety.violation_fn)
    filtered = action_filter is not None
    extra = {"eval_violations": int(result.violations.sum()),
             "eval_interventions": ctrl.interventions if filtered else 0,
             "eval_uncertified": ctrl.uncertified if filtered else 0,
             "eval_steps": int(sum(e.length for e in result.episodes))}
    return float(np.mean(result.returns)), float(np.std(result.returns)), extra


def _proxy_log(agent: Any, buffer: ReplayBuffer, env: gym.Env, options: TrainOptions, seed: int
               ) -> DeepProxyLog | None:
    """The proxy log of an MPC variant (``None`` for a baseline); with ``horizon="auto"`` it sets the agent's N."""
    if agent.learner is None or not 0.0 < agent.config.gamma < 1.0:
        return None
    space = env.action_space
    action_range = None if agent.discrete else (space.high - space.low).astype(np.float64)

    def set_horizon(n: int) -> None:
        agent.config.horizon = int(n)  # the agents read config.horizon at every update (model_targets)

    if agent.discrete:
        def policy(s: torch.Tensor) -> torch.Tensor:
            return agent.critic(s).argmax(1)
    else:
        policy = agent.actor
    return DeepProxyLog(buffer, agent.model.dynamics, policy, agent.config.gamma, action_range, _seed(seed, 5),
                        auto=options.horizon == "auto", set_horizon=set_horizon, horizon=agent.config.horizon)


def load_agent(run_dir: str | Path) -> Any:
    """Rebuild a trained agent from a run folder (``agent.pt``, or the ``checkpoint.pt`` of an unfinished run).

    Parameters
    ----------
    run_dir : str or path-like
        The run folder.

    Returns
    -------
    DQNAgent or DDPGAgent
        The agent, with ``model`` (``dynamics(s, a)`` and ``reward(s, a)`` on batched torch tensors;
        ``None`` for a baseline), ``critic`` and ``actor`` (``None`` for DQN).

    Raises
    ------
    mpc_bridge.io.UnsafeFileError
        If the file would run code when read (``torch.load(weights_only=True)`` refuses it; nothing in it runs).
    ValueError
        If it is missing, truncated or corrupt (one line naming it).
    """
    from learned_mpc.agents.ddpg import DDPGConfig
    from learned_mpc.agents.dqn import DQNConfig

    run_dir = Path(run_dir)
    path = run_dir / "agent.pt"
    if not path.exists():
        path = run_dir / "checkpoint.pt"
    if not path.exists():
        raise ValueError(f"run_dir {run_dir} has neither agent.pt nor checkpoint.pt")
    if path.name == "agent.pt":
        try:
            blob = load_torch(path, name=f"agent file {path}")
        except UnsafeFileError:
            raise
        except ValueError as exc:
            raise ValueError(f"{' '.join(str(exc).split())}: delete it and rerun (a study recomputes it, checked "
                             "against the run's CSVs; `mpc-bridge train` needs --no-resume)") from exc
        if not isinstance(blob, dict) or not {"algo", "env_id", "agent"} <= set(blob):
            raise ValueError(f"agent file {path} is not an agent of mpc-bridge (no algo, env_id, agent); delete it")
    else:
        blob = read_checkpoint(path, TORCH)["state"]
    record = read_json(run_dir / "config.json")
    fields = dict(record["agent"])
    cls = DQNConfig if record["agent_class"] == "DQNConfig" else DDPGConfig
    for k in ("hidden", "model_hidden", "actor_hidden"):
        if isinstance(fields.get(k), list):
            fields[k] = tuple(fields[k])
    config = cls(**fields)
    env = make_env(blob["env_id"], record["run"].get("env_kwargs"))
    try:
        agent = make_agent(blob["algo"], blob["env_id"], env, config)
    finally:
        env.close()
    agent.load_state_dict(blob["agent"])
    return agent
