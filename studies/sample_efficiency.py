"""Study ``sample-efficiency``: env steps to a held evaluation threshold, our baselines against the MPC variants.

Pendulum-v1 (threshold -200): DDPG and DDPG-MPC N = 2, 3 (tuned preset: [400, 300], batch 256, noise 0.1,
learning from 1000, buffer 200k) and each with a 5k buffer (where the buffer binds: the paper's MPC buffer,
half of its 10k baseline one); CartPole-v1 (threshold 475): DQN and DQN-MPC N = 2, 3 (RL Zoo settings: [256,
256], lr 2.3e-3, 128 updates every 256 steps, exploration over 16% of the run) and each with a 5k buffer; the
Stable-Baselines3 peers (DDPG, TD3 / DQN) as job kind ``"train-sb3"`` when stable-baselines3 is installed.

Protocol (SPEC section 8): 5 seeds from 100, Pendulum 20k steps evaluated every 500, CartPole 50k evaluated
every 2000, each evaluation deterministic over 10 episodes; first hold is the headline, next to first reach
and the area under the curve, with rliable intervals and the probability of improvement over the baseline
with the same buffer (the Stable-Baselines3 peers against our DDPG / DQN with the preset buffer). ``--quick``:
4 runs of 600 steps with the quick networks (a smoke test of the path).
"""

from __future__ import annotations

from typing import Any

from studies.jobs import JOBS
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, dqn_exploration, register_study

__all__ = ["STUDY", "build", "grid", "FULL", "QUICK"]

FULL = {"seeds": 5, "Pendulum-v1": (20_000, 500), "CartPole-v1": (50_000, 2000), "eval_episodes": 10}
"""The full preset: seed count, per env (steps, eval_every), evaluation episodes."""
QUICK = {"seeds": 1, "Pendulum-v1": (600, 200), "CartPole-v1": (600, 200), "eval_episodes": 2}
"""The ``--quick`` preset (quick networks too)."""

PENDULUM = "Pendulum-v1"
CARTPOLE = "CartPole-v1"


def grid(quick: bool = False) -> list[tuple[str, str, dict[str, Any]]]:
    """The methods: ``(env, kind, options without seed and budget)``, the label in ``options["_method"]``."""
    rows: list[tuple[str, str, dict[str, Any]]] = []
    for env, base, mpc in ((PENDULUM, "ddpg", "ddpg-mpc"), (CARTPOLE, "dqn", "dqn-mpc")):
        horizons = (2,) if quick else (2, 3)
        buffers = (None,) if quick else (None, 5000)
        for buffer in buffers:
            rows.append((env, "train", {"algo": base, "buffer_size": buffer, "_method": base.upper()}))
            for n in horizons:
                rows.append((env, "train", {"algo": mpc, "horizon": n, "buffer_size": buffer,
                                            "_method": f"{mpc.upper()} N={n}"}))
        if not quick and "train-sb3" in JOBS:
            for algo in (("ddpg", "td3") if env == PENDULUM else ("dqn",)):
                rows.append((env, "train-sb3", {"algo": algo}))
    return rows


def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's runs, seeds outermost (so an interrupted study has whole seeds done).

    Parameters
    ----------
    quick : bool
        The quick preset (:data:`QUICK`) instead of the full one (:data:`FULL`).
    seeds : int, optional
        Number of seeds (default the preset's).
    first_seed : int, optional
        First seed (default 100; below 100 the report is marked as development).

    Returns
    -------
    list of RunSpec
        ``"train"`` runs (tuned preset) and ``"train-sb3"`` peers.
    """
    preset = QUICK if quick else FULL
    start = REPORT_SEED_MIN if first_seed is None else first_seed
    specs = []
    for seed in range(start, start + (seeds or preset["seeds"])):
        for env, kind, opts in grid(quick):
            steps, every = preset[env]
            opts = dict(opts)
            label = opts.pop("_method", None)
            if kind == "train":
                overrides = dqn_exploration(steps) if env == CARTPOLE else {}
                options = {"env_id": env, **{k: v for k, v in opts.items() if v is not None}, "steps": steps,
                           "seed": seed, "eval_every": every, "eval_episodes": preset["eval_episodes"],
                           "quick": quick, "overrides": overrides}
            else:
                options = {"env_id": env, **opts, "steps": steps, "seed": seed, "eval_every": every,
                           "eval_episodes": preset["eval_episodes"]}
            specs.append(RunSpec(kind, options, {"method": label} if label else {}))
    return specs


STUDY = register_study(Study(
    name="sample-efficiency",
    description="Env steps to a held evaluation threshold: DDPG / DDPG-MPC N=2,3 on Pendulum-v1 and DQN / DQN-MPC "
                "N=2,3 on CartPole-v1, preset and 5k buffers, with the SB3 peers.",
    build=build,
    x_axis="step",
    baselines={"DDPG-MPC N=2": "DDPG", "DDPG-MPC N=3": "DDPG", "DQN-MPC N=2": "DQN", "DQN-MPC N=3": "DQN",
               "SB3 DDPG": "DDPG", "SB3 TD3": "DDPG", "SB3 DQN": "DQN"},  # the peers against our baselines
    cpu_hours="5.0 h of run wall time summed over the 60 DDPG / DQN runs (two workers on a shared 2-core machine, "
              "2026-12-15; the 6 Pendulum-v1 runs of seeds 100-102 at the preset buffer recomputed here on "
              "2026-12-22, when their weights did not reproduce; the 15 SB3 runs are not timed)",
))
