"""Hyper-parameter presets of the deep agents.

- ``"paper"``: the settings of the authors' released code (SPEC section 9, the paper's Table 1) for
  CartPole, Pendulum, Humanoid and the UAV, with the MPC variants' halved / tenth buffer.
- ``"tuned"``: RL-Zoo-like settings for CartPole-v1 (DQN) and Pendulum-v1 (DDPG), and generic ones for the
  rest; the baseline and its MPC variant get the same settings (equal buffers), so a comparison changes one
  thing at a time. Halve the MPC buffer with ``buffer_size`` to test the paper's claim.
- ``quick=True`` shrinks networks and budget (tests, smoke runs).

:func:`build_settings` turns (algo, env, preset, overrides) into a validated agent config and
:class:`RunSettings`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.envs.registry import find_env_spec

__all__ = ["RunSettings", "build_settings", "env_family", "DEFAULT_HORIZON"]

DEFAULT_HORIZON = 2
"""N of the MPC variants when none is given (the paper's N* for CartPole, Pendulum and the UAV)."""


@dataclass
class RunSettings:
    """Settings of the training loop (not of the agent)."""

    steps: int | None = None
    """Budget in env steps (exclusive with ``episodes``)."""
    episodes: int | None = None
    """Budget in episodes (exclusive with ``steps``)."""
    eval_every: int = 1000
    """Deterministic evaluation every this many env steps (and at step 0 and at the end)."""
    eval_episodes: int = 5
    """Episodes per evaluation."""
    checkpoint_every: int = 5000
    """Checkpoint at the first episode end at least this many env steps after the last checkpoint."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of ``gymnasium.make`` (e.g. ``max_steps`` of the LQ env)."""

    def __post_init__(self) -> None:
        if (self.steps is None) == (self.episodes is None):
            raise ValueError("give exactly one of steps and episodes")
        for name in ("steps", "episodes"):
            if getattr(self, name) is not None:
                check_positive(name, getattr(self, name), integer=True)
        for name in ("eval_every", "eval_episodes", "checkpoint_every"):
            check_positive(name, getattr(self, name), integer=True)
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(f"env_kwargs must be a dict, got {type(self.env_kwargs).__name__}")


def env_family(env_id: str) -> str:
    """Which preset family an env id belongs to: its registered spec's family, ``"generic"`` for an unregistered id.

    Parameters
    ----------
    env_id : str
        Gymnasium id (see :func:`mpc_bridge.envs.env_spec`).

    Returns
    -------
    str
        One of :data:`mpc_bridge.envs.registry.FAMILIES`.
    """
    spec = find_env_spec(env_id)
    return "generic" if spec is None else spec.family


# (family, preset) -> (agent fields, MPC buffer factor, run fields). Missing families use "generic".
_DQN = {
    ("cartpole", "paper"): (dict(hidden=(128,), model_hidden=(128,), lr=2e-3, model_lr=2e-3, gamma=0.98,
                                 tau=1.0, target_update_interval=10, batch_size=64, learning_starts=500,
                                 buffer_size=10_000, eps_start=0.01, eps_end=0.01, eps_decay_steps=0),
                            0.5, dict(episodes=500, eval_every=2000, eval_episodes=10)),
    # RL Zoo's CartPole-v1 DQN (the peer of the benchmarks).
    ("cartpole", "tuned"): (dict(hidden=(256, 256), model_hidden=(128, 128), lr=2.3e-3, gamma=0.99,
                                 tau=1.0, target_update_interval=10, batch_size=64, learning_starts=1000,
                                 buffer_size=100_000, train_freq=256, gradient_steps=128, eps_start=1.0,
                                 eps_end=0.04, eps_decay_steps=8000),
                            1.0, dict(steps=50_000, eval_every=2000, eval_episodes=10)),
    ("generic", "tuned"): (dict(hidden=(256, 256), model_hidden=(128, 128), lr=1e-3, gamma=0.99,
                                target_update_interval=500, batch_size=64, learning_starts=1000,
                                buffer_size=100_000, eps_end=0.05, eps_decay_steps=10_000),
                           1.0, dict(steps=100_000, eval_every=5000, eval_episodes=10)),
}
_DQN[("generic", "paper")] = _DQN[("generic", "tuned")]

_DDPG = {
    ("pendulum", "paper"): (dict(actor_hidden=(64,), hidden=(64, 64), model_hidden=(64, 64), actor_lr=3e-4,
                                 critic_lr=3e-3, model_lr=3e-3, gamma=0.98, tau=0.005, batch_size=64,
                                 learning_starts=1000, buffer_size=10_000, exploration_noise=0.005),
                            0.5, dict(episodes=200, eval_every=1000, eval_episodes=10)),
    # SB3 / RL Zoo DDPG on Pendulum-v1, learning starts 1000, noise 0.1 (the peer of the benchmarks). The
    # model is accurate (validation error ~2e-3) at the first gate check, so the imagined terms ramp in over
    # 500 updates, not 3000: over seeds 0-4 and 10-14 (6000 steps) DDPG-MPC N=2 then reaches -200 at a
    # median 4000 steps instead of 6000 (benchmarks/RESULTS.md); a ramp of 0 collapsed one seed of five.
    ("pendulum", "tuned"): (dict(hidden=(400, 300), model_hidden=(128, 128), actor_lr=1e-3, critic_lr=1e-3,
                                 gamma=0.98, tau=0.005, batch_size=256, learning_starts=1000,
                                 buffer_size=200_000, exploration_noise=0.1, ramp_updates=500),
                            1.0, dict(steps=20_000, eval_every=1000, eval_episodes=10)),
    ("humanoid", "paper"): (dict(actor_hidden=(256,), hidden=(256, 256, 128), model_hidden=(256, 256),
                                 actor_lr=1e-4, critic_lr=1e-3, gamma=0.99, tau=0.01, batch_size=128,
                                 learning_starts=10_000, buffer_size=1_000_000, horizon=3),
                            0.1, dict(steps=1_000_000, eval_every=10_000, eval_episodes=10)),
    ("uav", "paper"): (dict(hidden=(256, 256), model_hidden=(256, 256), actor_lr=1e-3, critic_lr=1e-3,
                            model_lr=1e-3, gamma=0.99, tau=0.005, batch_size=128, learning_starts=1000,
                            train_freq=50, gradient_steps=50, buffer_size=1_000_000, exploration_noise=0.3,
                            noise_final=0.05, noise_decay_steps=10_000),
                       0.1, dict(episodes=30, eval_every=2000, eval_episodes=10)),
    ("generic", "tuned"): (dict(hidden=(256, 256), model_hidden=(200, 200), actor_lr=1e-3, critic_lr=1e-3,
                                gamma=0.99, tau=0.005, batch_size=256, learning_starts=1000,
                                buffer_size=1_000_000, exploration_noise=0.1),
                           1.0, dict(steps=100_000, eval_every=5000, eval_episodes=10)),
}
_DDPG[("generic", "paper")] = _DDPG[("generic", "tuned")]

# The quick nets keep the default 3000-update ramp: with 64-64 nets and batch 64 the 500-update ramp of the
# tuned Pendulum preset collapsed seed 1 of tests/test_training.py's three (eval -1379 at 5000 steps).
_QUICK_AGENT = dict(hidden=(64, 64), model_hidden=(64, 64), actor_hidden=None, batch_size=64, gate_every=100,
                    ramp_updates=3000)
_QUICK_RUN = dict(steps=4000, eval_every=1000, eval_episodes=3, checkpoint_every=1000)


def build_settings(
    algo: str,
    env_id: str,
    *,
    preset: str = "tuned",
    quick: bool = False,
    horizon: int | str | None = None,
    model: str = "separate",
    buffer_size: int | None = None,
    steps: int | None = None,
    episodes: int | None = None,
    eval_every: int | None = None,
    eval_episodes: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> tuple[Any, RunSettings]:
    """The validated agent config and run settings of a deep run.

    Parameters
    ----------
    algo : {"dqn", "dqn-mpc", "ddpg", "ddpg-mpc"}
        Algorithm.
    env_id : str
        Gymnasium id (selects the preset family).
    preset : {"paper", "tuned"}, default "tuned"
        Preset.
    quick : bool, default False
        Small networks and budget.
    horizon : int or "auto", optional
        N of the MPC variants (default :data:`DEFAULT_HORIZON`, or the preset's); must be 1 or ``None``
        for the baselines. ``"auto"`` (MPC variants): start at 1, the training loop sets N.
    model : {"separate", "joint"}, default "separate"
        Learned model kind.
    buffer_size : int, optional
        Replay capacity (default: the preset's, scaled for the MPC variants in the paper preset).
    steps, episodes : int, optional
        Budget (at most one; default the preset's).
    eval_every, eval_episodes : int, optional
        Evaluation schedule (default the preset's).
    overrides : dict, optional
        Field overrides for the agent config or the run settings (unknown names raise ``TypeError``).

    Returns
    -------
    config : DQNConfig or DDPGConfig
    run : RunSettings
    """
    from learned_mpc.agents.ddpg import DDPGConfig
    from learned_mpc.agents.dqn import DQNConfig

    check_choice("algo", algo, ("dqn", "dqn-mpc", "ddpg", "ddpg-mpc"))
    check_choice("preset", preset, ("paper", "tuned"))
    mpc = algo.endswith("-mpc")
    table, cls = (_DQN, DQNConfig) if algo.startswith("dqn") else (_DDPG, DDPGConfig)
    family = env_family(env_id)
    key = (family, preset) if (family, preset) in table else ((family, "tuned") if (family, "tuned") in table
                                                               else ("generic", preset))
    agent_fields, mpc_buffer_factor, run_fields = table[key]
    agent_fields, run_fields = dict(agent_fields), dict(run_fields)
    if quick:
        agent_fields.update({k: v for k, v in _QUICK_AGENT.items() if k in {f.name for f in dataclasses.fields(cls)}})
        run_fields = {**{k: v for k, v in run_fields.items() if k not in ("steps", "episodes")}, **_QUICK_RUN}
    if horizon is not None and not mpc and horizon != 1:
        raise ValueError(f"horizon must be 1 (or not given) for {algo!r}, got {horizon}; use {algo}-mpc")
    if horizon == "auto":  # chosen during training by learned_mpc.proxies; starts at N = 1
        horizon = 1
    agent_fields["use_model"] = mpc
    agent_fields["horizon"] = (horizon if horizon is not None else agent_fields.get("horizon", DEFAULT_HORIZON)) \
        if mpc else 1
    agent_fields["model"] = model
    if mpc and preset == "paper":
        agent_fields["buffer_size"] = max(1000, int(agent_fields["buffer_size"] * mpc_buffer_factor))
    if buffer_size is not None:
        agent_fields["buffer_size"] = buffer_size
    if steps is not None or episodes is not None:
        run_fields.pop("steps", None)
        run_fields.pop("episodes", None)
        run_fields.update({"steps": steps} if steps is not None else {"episodes": episodes})
    if eval_every is not None:
        run_fields["eval_every"] = eval_every
    if eval_episodes is not None:
        run_fields["eval_episodes"] = eval_episodes
    overrides = dict(overrides or {})
    agent_names = {f.name for f in dataclasses.fields(cls)}
    run_names = {f.name for f in dataclasses.fields(RunSettings)}
    unknown = sorted(set(overrides) - agent_names - run_names)
    if unknown:
        raise TypeError(f"unknown {algo} setting(s) {', '.join(unknown)}; valid: "
                        f"{', '.join(sorted(agent_names | run_names))}")
    for k, v in overrides.items():
        if k in run_names:
            if k in ("steps", "episodes"):
                run_fields.pop("steps", None)
                run_fields.pop("episodes", None)
            run_fields[k] = v
        else:
            agent_fields[k] = v
    if agent_fields.get("use_model") != mpc:
        raise ValueError(f"use_model is set by the algorithm ({algo!r}), it cannot be overridden")
    for k in ("hidden", "model_hidden", "actor_hidden"):
        if isinstance(agent_fields.get(k), list):
            agent_fields[k] = tuple(agent_fields[k])
    return cls(**agent_fields), RunSettings(**run_fields)
