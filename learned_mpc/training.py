"""The training loop of the deep agents: ``train_deep(options)`` behind ``mpc-bridge train``.

A run folder holds:

- ``config.json``: the options, the agent config and the run settings (everything that sets the result);
- ``eval.csv``: ``step, episode, eval_return_mean, eval_return_std`` (deterministic evaluation at step 0,
  every ``eval_every`` env steps and at the end, over ``eval_episodes`` episodes with fixed reset seeds);
- ``episodes.csv``: ``episode, step, return, length`` and ``q_loss, actor_loss, model_loss`` (means over
  the episode's updates), ``model_val_error`` (the gate's held-out error), ``gate`` (0/1), ``weight`` (the
  ramp of the imagined terms), ``updates``;
- ``timing.csv``: ``episode, step, wall_time`` (seconds). Kept apart because it is the only output that
  differs between two runs with the same seed: ``eval.csv`` and ``episodes.csv`` are bit-for-bit
  identical on the same machine, and a resumed run writes the same bytes as an uninterrupted one;
- ``checkpoint.pt`` while it runs, ``agent.pt`` and ``summary.json`` (the "done" marker) at the end.

Checkpoint format (``torch.save`` of a dict, written atomically): ``format`` (1), ``algo``, ``env_id``,
``agent`` (the agent's ``state_dict``: networks, target networks, optimisers, model and its optimiser,
gate state, smoothing-noise generator), ``buffer`` (filled slots, pointers, sampler state), ``rng`` (the
exploration generator's state), ``torch_rng``, the counters (``step``, ``episode``, ``next_eval``,
``last_checkpoint``, ``evals``, ``wall_time``) and the CSV rows so far. ``agent.pt`` holds ``format``,
``algo``, ``env_id``, ``config`` (the agent config as a dict), ``obs_dim``, ``action`` (``n`` for discrete,
``low``/``high`` for boxes) and ``agent`` (the state dict). :func:`load_agent` rebuilds the agent from
either; the agent exposes ``model`` (``dynamics(s, a)``, ``reward(s, a)`` on batched torch tensors, or
``None`` for a baseline), ``critic`` and ``actor`` (``None`` for DQN).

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
from learned_mpc.presets import RunSettings, build_settings
from learned_mpc.run import TrainOptions
from learned_mpc.termination import termination_for
from mpc_bridge.io import atomic_write, read_json, write_csv, write_json

__all__ = ["train_deep", "load_agent", "make_env", "make_agent", "evaluate", "EPISODE_COLUMNS", "EVAL_COLUMNS"]

EVAL_COLUMNS = ("step", "episode", "eval_return_mean", "eval_return_std")
EPISODE_COLUMNS = ("episode", "step", "return", "length", "q_loss", "actor_loss", "model_loss", "model_val_error",
                   "gate", "weight", "updates")
TIMING_COLUMNS = ("episode", "step", "wall_time")
_FORMAT = 1


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def make_env(env_id: str, env_kwargs: dict[str, Any] | None = None) -> gym.Env:
    """``gymnasium.make`` with the project's envs registered and a clear error for an unknown id.

    Parameters
    ----------
    env_id : str
        Gymnasium id.
    env_kwargs : dict, optional
        Keyword arguments of the env.
    """
    import mpc_bridge  # noqa: F401  (registers the mpc_bridge/ envs)

    try:
        return gym.make(env_id, **(env_kwargs or {}))
    except gym.error.Error as exc:
        raise ValueError(f"env {env_id!r} cannot be made: {exc}") from exc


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
    """
    from learned_mpc.agents.ddpg import DDPGAgent
    from learned_mpc.agents.dqn import DQNAgent

    _check_spaces(algo, env_id, env)
    obs_dim = int(env.observation_space.shape[0])
    term = termination_for(env_id, env)
    if algo.startswith("dqn"):
        return DQNAgent(obs_dim, int(env.action_space.n), config, term, seed=seed)
    return DDPGAgent(obs_dim, env.action_space.low, env.action_space.high, config, term, seed=seed)


def evaluate(agent: Any, env: gym.Env, episodes: int, seed: int) -> tuple[float, float]:
    """Mean and std of the return of the greedy policy over ``episodes`` episodes with fixed reset seeds.

    Parameters
    ----------
    agent : DQNAgent or DDPGAgent
        The agent (its ``act`` is used).
    env : gymnasium.Env
        Evaluation env (with its time limit).
    episodes : int
        Number of episodes.
    seed : int
        Run seed; episode ``i`` is reset with a seed derived from ``(seed, i)``, the same at every evaluation.
    """
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=_seed(seed, 1, i))
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = env.step(agent.act(obs))
            total += float(r)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns)), float(np.std(returns))


def _config_record(options: TrainOptions, config: Any, run: RunSettings) -> dict[str, Any]:
    opts = {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}
    opts.pop("progress")
    opts.pop("resume")
    return {"options": opts, "agent": config.to_dict(), "run": dataclasses.asdict(run),
            "agent_class": type(config).__name__}


def _save(path: Path, obj: Any) -> None:
    atomic_write(path, lambda fh: torch.save(obj, fh))


def _write_csvs(out: Path, state: dict[str, Any]) -> None:
    write_csv(out / "eval.csv", state["eval_rows"], EVAL_COLUMNS)
    write_csv(out / "episodes.csv", state["episode_rows"], EPISODE_COLUMNS)
    write_csv(out / "timing.csv", state["timing_rows"], TIMING_COLUMNS)


def train_deep(options: TrainOptions, *, _stop_after_checkpoints: int | None = None) -> dict[str, Any]:
    """Run (or resume) a deep-agent training run.

    Parameters
    ----------
    options : TrainOptions
        The run's options (``algo`` one of dqn, dqn-mpc, ddpg, ddpg-mpc).
    _stop_after_checkpoints : int, optional
        Testing hook: return after this many checkpoints were written in this call, without finishing,
        as if the process had been killed right after the last one.

    Returns
    -------
    dict
        Summary: ``final_eval_return``, ``best_eval_return``, ``steps``, ``episodes``, ``wall_time``, the
        output paths; ``{"interrupted": True, ...}`` when stopped by the hook.
    """
    if not isinstance(options, TrainOptions):
        raise ValueError(f"options must be a TrainOptions, got {type(options).__name__}")
    algo, env_id, out = options.algo, options.env_id, Path(options.out)
    config, run = build_settings(
        algo, env_id, preset=options.preset, quick=options.quick, horizon=options.horizon, model=options.model,
        buffer_size=options.buffer_size, steps=options.steps, episodes=options.episodes,
        eval_every=options.eval_every, eval_episodes=options.eval_episodes, overrides=options.overrides)
    record = _config_record(options, config, run)
    summary_path, ckpt_path = out / "summary.json", out / "checkpoint.pt"
    if options.resume and summary_path.exists():
        done = read_json(summary_path)
        if read_json(out / "config.json") == read_json_roundtrip(record):
            return done
        raise ValueError(f"out folder {out} holds a finished run with another configuration; "
                         "use another folder or resume=False")
    if not options.resume and out.exists():
        for name in ("summary.json", "checkpoint.pt", "agent.pt", "eval.csv", "episodes.csv", "timing.csv"):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)

    torch.set_num_threads(config.torch_threads)
    seed = int(options.seed)
    env = make_env(env_id, run.env_kwargs)
    eval_env = make_env(env_id, run.env_kwargs)
    agent = make_agent(algo, env_id, env, config, seed=_seed(seed, 2))
    obs_dim = int(env.observation_space.shape[0])
    discrete = agent.discrete
    act_dim = 1 if discrete else int(env.action_space.shape[0])
    buffer = ReplayBuffer(config.buffer_size, obs_dim, act_dim, discrete, config.validation_fraction,
                          seed=_seed(seed, 3))
    rng = np.random.default_rng(_seed(seed, 4))
    state: dict[str, Any] = {"step": 0, "episode": 0, "next_eval": 0, "last_checkpoint": 0, "evals": 0,
                             "wall_time": 0.0, "eval_rows": [], "episode_rows": [], "timing_rows": []}
    if options.resume and ckpt_path.exists():
        if read_json(out / "config.json") != read_json_roundtrip(record):
            raise ValueError(f"out folder {out} holds a checkpoint of another configuration; "
                             "use another folder or resume=False")
        ckpt = torch.load(ckpt_path, weights_only=False)
        agent.load_state_dict(ckpt["agent"])
        buffer.load_state_dict(ckpt["buffer"])
        rng.bit_generator.state = ckpt["rng"]
        torch.set_rng_state(ckpt["torch_rng"])
        state = ckpt["state"]
    else:
        write_json(out / "config.json", record)

    low = None if discrete else env.action_space.low.astype(np.float64)
    high = None if discrete else env.action_space.high.astype(np.float64)
    n_actions = int(env.action_space.n) if discrete else 0
    learn_starts, train_freq, grad_steps = config.learning_starts, config.train_freq, config.gradient_steps
    start_wall = time.perf_counter() - state["wall_time"]
    checkpoints = 0

    def finished() -> bool:
        return state["step"] >= run.steps if run.steps is not None else state["episode"] >= run.episodes

    def do_eval() -> None:
        mean, std = evaluate(agent, eval_env, run.eval_episodes, seed)
        state["eval_rows"].append({"step": state["step"], "episode": state["episode"], "eval_return_mean": mean,
                                   "eval_return_std": std})
        state["evals"] += 1

    def checkpoint() -> None:
        state["wall_time"] = time.perf_counter() - start_wall
        state["last_checkpoint"] = state["step"]
        _write_csvs(out, state)
        _save(ckpt_path, {"format": _FORMAT, "algo": algo, "env_id": env_id, "agent": agent.state_dict(),
                          "buffer": buffer.state_dict(), "rng": rng.bit_generator.state,
                          "torch_rng": torch.get_rng_state(), "state": state})

    total = run.steps if run.steps is not None else run.episodes
    from tqdm import tqdm

    bar = tqdm(total=total, initial=state["step"] if run.steps is not None else state["episode"],
               disable=not options.progress, desc=f"{algo} {env_id} seed {seed}", leave=False, mininterval=1.0)
    try:
        while not finished():
            if state["step"] == 0 and state["evals"] == 0:
                do_eval()
                state["next_eval"] = run.eval_every
            obs, _ = env.reset(seed=_seed(seed, 0, state["episode"]))
            ep_return, ep_len, done = 0.0, 0, False
            sums = {"q_loss": 0.0, "actor_loss": 0.0, "model_loss": 0.0}
            counts = {"q_loss": 0, "actor_loss": 0, "model_loss": 0}
            ep_updates = 0
            while not done:
                step = state["step"]
                if step < learn_starts:
                    action = int(rng.integers(n_actions)) if discrete else rng.uniform(low, high)
                else:
                    action = agent.explore(obs, step, rng)
                next_obs, reward, terminated, truncated, _ = env.step(action)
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
            })
            state["timing_rows"].append({"episode": state["episode"], "step": state["step"],
                                         "wall_time": time.perf_counter() - start_wall})
            if run.episodes is not None:
                bar.update(1)
            if state["step"] - state["last_checkpoint"] >= run.checkpoint_every and not finished():
                checkpoint()
                checkpoints += 1
                if _stop_after_checkpoints is not None and checkpoints >= _stop_after_checkpoints:
                    return {"interrupted": True, "steps": state["step"], "episodes": state["episode"]}
    finally:
        bar.close()
        env.close()
    if not state["eval_rows"] or state["eval_rows"][-1]["step"] != state["step"]:
        do_eval()
    state["wall_time"] = time.perf_counter() - start_wall
    _write_csvs(out, state)
    action_info = {"n": n_actions} if discrete else {"low": low.tolist(), "high": high.tolist()}
    _save(out / "agent.pt", {"format": _FORMAT, "algo": algo, "env_id": env_id, "config": config.to_dict(),
                             "obs_dim": obs_dim, "action": action_info, "env_kwargs": run.env_kwargs,
                             "agent": agent.state_dict()})
    evals = [r["eval_return_mean"] for r in state["eval_rows"]]
    summary = {"algo": algo, "env_id": env_id, "seed": seed, "steps": state["step"], "episodes": state["episode"],
               "final_eval_return": evals[-1], "best_eval_return": max(evals), "wall_time": state["wall_time"],
               "eval_csv": str(out / "eval.csv"), "episodes_csv": str(out / "episodes.csv"),
               "config_json": str(out / "config.json"), "agent": str(out / "agent.pt")}
    write_json(summary_path, summary)
    ckpt_path.unlink(missing_ok=True)
    return summary


def read_json_roundtrip(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples become lists, paths strings), to compare configs.

    Parameters
    ----------
    obj : object
        A JSON-able object.
    """
    import json

    from mpc_bridge.io import _jsonable

    return json.loads(json.dumps(_jsonable(obj), sort_keys=True))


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
    """
    from learned_mpc.agents.ddpg import DDPGConfig
    from learned_mpc.agents.dqn import DQNConfig

    run_dir = Path(run_dir)
    path = run_dir / "agent.pt"
    if not path.exists():
        path = run_dir / "checkpoint.pt"
    if not path.exists():
        raise ValueError(f"run_dir {run_dir} has neither agent.pt nor checkpoint.pt")
    blob = torch.load(path, weights_only=False)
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
