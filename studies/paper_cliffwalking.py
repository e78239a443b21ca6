"""Study ``paper-cliffwalking``: the paper's Fig. 4a on one grid (SPEC section 8, study 1).

n-step TD (n = 1..6), Dyna-Q and Dyna-MPC (N in {2, 3, 6}) on ``CliffWalking-v1`` with the paper's settings
(α 0.1, γ 0.9, ε 0.01, 0.1 for n-step TD, 20 planning updates per real step), greedy evaluation after every
episode, and Dyna-Q at 40 planning updates as the compute-matched peer of Dyna-MPC N = 2 (the same model
look-ups per real step). ``--quick``: 2 seeds, 60 episodes.
"""

from __future__ import annotations

from learned_mpc.run import TrainOptions
from studies.runner import RunSpec, Study, register_study

__all__ = ["STUDY", "build"]

ENV = "CliffWalking-v1"

# (method label, algo, horizon, extra config fields)
GRID: tuple[tuple[str, str, int, dict], ...] = (
    *((f"n-step-td n={n}", "n-step-td", n, {}) for n in range(1, 7)),
    ("dyna-q", "dyna-q", 1, {}),
    ("dyna-q 40 planning", "dyna-q", 1, {"n_planning": 40}),
    *((f"dyna-mpc N={N}", "dyna-mpc", N, {}) for N in (2, 3, 6)),
)


def build(quick: bool, seeds: int | None) -> list[RunSpec]:
    """The study's runs.

    Parameters
    ----------
    quick : bool
        2 seeds and 60 episodes instead of 10 seeds and 500 episodes.
    seeds : int, optional
        Number of seeds (overrides the preset's).

    Returns
    -------
    list of RunSpec
        One run per (method, seed).
    """
    n_seeds = seeds or (2 if quick else 10)
    episodes = 60 if quick else 500
    specs = []
    for label, algo, horizon, extra in GRID:
        for seed in range(n_seeds):
            options = TrainOptions(env_id=ENV, algo=algo, out=".", horizon=horizon, episodes=episodes, seed=seed,
                                   preset="paper", overrides=dict(extra), progress=False)
            run_id = f"{label.replace(' ', '_')}-s{seed}"
            specs.append(RunSpec(run_id, options, {"env": ENV, "method": label, "horizon": horizon,
                                                    "model": "tabular", "buffer_size": "", "seed": seed}))
    return specs


STUDY = register_study(Study(
    name="paper-cliffwalking",
    description="Paper Fig. 4a: n-step TD (n = 1..6), Dyna-Q and Dyna-MPC (N = 2, 3, 6) on CliffWalking-v1, paper "
                "settings; thresholds count greedy-evaluation episodes to the optimal return -13.",
    build=build,
    thresholds={ENV: -13.0},
    x_axis="episode",
))
