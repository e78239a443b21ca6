"""Study ``paper-cliffwalking``: the paper's Fig. 4a on one grid (SPEC section 8, study 1).

n-step TD (n = 1..6), Dyna-Q and Dyna-MPC (N in {2, 3, 6}) on ``CliffWalking-v1`` with the paper's settings
(α 0.1, γ 0.9, ε 0.01, 0.1 for n-step TD, 20 planning updates per real step), greedy evaluation after every
episode, and Dyna-Q at 40 planning updates as the compute-matched peer of Dyna-MPC N = 2 (the same model
look-ups per real step). Full preset: 10 seeds from 100, 500 episodes; ``--quick``: 2 seeds, 60 episodes.
"""

from __future__ import annotations

from studies.spec import REPORT_SEED_MIN, RunSpec, Study, register_study

__all__ = ["STUDY", "build", "GRID", "ENV"]

ENV = "CliffWalking-v1"

# (method label, algo, horizon, extra config fields)
GRID: tuple[tuple[str, str, int, dict], ...] = (
    *((f"n-step-td n={n}", "n-step-td", n, {}) for n in range(1, 7)),
    ("dyna-q", "dyna-q", 1, {}),
    ("dyna-q 40 planning", "dyna-q", 1, {"n_planning": 40}),
    *((f"dyna-mpc N={N}", "dyna-mpc", N, {}) for N in (2, 3, 6)),
)


def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's runs.

    Parameters
    ----------
    quick : bool
        2 seeds and 60 episodes instead of 10 seeds and 500 episodes.
    seeds : int, optional
        Number of seeds (overrides the preset's).
    first_seed : int, optional
        First seed (default 100: reporting seeds).

    Returns
    -------
    list of RunSpec
        One ``"train"`` run per (method, seed); the tag columns come from the options, the label from ``GRID``.
    """
    n_seeds = seeds or (2 if quick else 10)
    start = REPORT_SEED_MIN if first_seed is None else first_seed
    episodes = 60 if quick else 500
    return [RunSpec("train", {"env_id": ENV, "algo": algo, "horizon": horizon, "episodes": episodes, "seed": seed,
                              "preset": "paper", "overrides": dict(extra)}, {"method": label})
            for label, algo, horizon, extra in GRID for seed in range(start, start + n_seeds)]


STUDY = register_study(Study(
    name="paper-cliffwalking",
    description="Paper Fig. 4a: n-step TD (n = 1..6), Dyna-Q and Dyna-MPC (N = 2, 3, 6) on CliffWalking-v1, "
                "paper settings; first hold counts greedy-evaluation episodes to the optimal return -13.",
    build=build,
    x_axis="episode",
    baselines={"dyna-mpc N=2": "dyna-q", "dyna-mpc N=3": "dyna-q", "dyna-mpc N=6": "dyna-q"},
))
