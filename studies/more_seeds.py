"""Study ``more-seeds``: the comparisons that more seeds can settle, grown to the seed count that settles them.

At 5 seeds most comparisons of the committed studies are inconclusive; resampling their per-seed values (SPEC 10,
facts of 2026-12-24) says which an affordable seed count would settle. This study runs exactly those rows on more
seeds, with the very options (and so the identities) of the studies they come from, so the first 5 seeds are the
committed runs, shared through the run store, and only the new seeds cost CPU:

- CartPole-v1, tuned preset (``paper-cartpole`` / ``sample-efficiency``): DQN against DQN-MPC N=2 P/R, 20 seeds;
- CartPole-v0, paper preset (``paper-cartpole``): DQN against DQN-MPC N=2 P/R with the paper's half buffer and with
  the equal buffer, 20 seeds;
- Pendulum-v1 (``horizon-bound``): DDPG-MPC N=6 against N=2, 30 seeds.

Seeds from 100 up (SPEC 8). The blocks run cheapest first, each block's arms seed by seed, so a stopped study has
whole comparisons (and, within a block, both arms at the same seed count) done.
"""

from __future__ import annotations

from studies import horizon_bound, paper_deep
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, register_study

__all__ = ["STUDY", "build", "BLOCKS"]

BLOCKS = (
    {"name": "CartPole-v1 tuned", "seeds": 20, "source": "paper-cartpole",
     "methods": ("DQN (tuned)", "DQN-MPC N=2 P/R (tuned)")},
    {"name": "CartPole-v0 paper", "seeds": 20, "source": "paper-cartpole",
     "methods": ("DQN (paper)", "DQN-MPC N=2 P/R (paper)", "DQN-MPC N=2 P/R equal buffer (paper)")},
    {"name": "Pendulum-v1 horizon", "seeds": 30, "source": "horizon-bound",
     "methods": ("DDPG-MPC N=2", "DDPG-MPC N=6")},
)
"""The comparisons, cheapest first: the methods (as their source study labels them; the first is the baseline of
the others) and the seed count that the observed effect needs (SPEC 10)."""

QUICK_SEEDS = 2


def _block_specs(block: dict, quick: bool, seeds: int, start: int) -> list[RunSpec]:
    """The block's runs on ``seeds`` seeds from ``start``, with their source study's options."""
    if block["source"] == "paper-cartpole":
        rows = {r.label: r for r in paper_deep._cartpole_rows(False)}
        if quick:  # the quick grid names only the paper rows: the quick path is a smoke test of the plumbing
            rows = {r.label: r for r in paper_deep._cartpole_rows(True)}
        methods = [m for m in block["methods"] if m in rows]
        return [paper_deep._spec(rows[m], seed, quick) for seed in range(start, start + seeds) for m in methods]
    specs = horizon_bound.build(quick, seeds, start)
    wanted = set(block["methods"]) if not quick else {"DDPG-MPC N=1", "DDPG-MPC N=2"}  # quick grid: N = 1, 2
    return [s for s in specs if s.options.get("env_id") == horizon_bound.PENDULUM and s.tags.get("method") in wanted]


def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's runs: every block on its own seed count (``seeds`` replaces each block's).

    Parameters
    ----------
    quick : bool
        Two seeds of each block's quick runs (the source studies' quick presets).
    seeds : int, optional
        Seeds per block (default: each block's own, 20 / 20 / 30).
    first_seed : int, optional
        First seed (default 100).

    Returns
    -------
    list of RunSpec
        The runs, block by block, seeds outermost within a block.
    """
    start = REPORT_SEED_MIN if first_seed is None else int(first_seed)
    specs: list[RunSpec] = []
    for block in BLOCKS:
        n = int(seeds or (QUICK_SEEDS if quick else block["seeds"]))
        specs += _block_specs(block, quick, n, start)
    return specs


STUDY = register_study(Study(
    name="more-seeds",
    description="The comparisons more seeds settle: CartPole-v1 tuned DQN vs DQN-MPC N=2 and CartPole-v0 paper "
                "DQN vs DQN-MPC N=2 (20 seeds), horizon-bound Pendulum N=6 vs N=2 (30 seeds).",
    build=build,
    x_axis="step",
    baselines={"DQN-MPC N=2 P/R (tuned)": "DQN (tuned)", "DQN-MPC N=2 P/R (paper)": "DQN (paper)",
               "DQN-MPC N=2 P/R equal buffer (paper)": "DQN (paper)", "DDPG-MPC N=6": "DDPG-MPC N=2"},
    cpu_hours="about 18 CPU h for the new seeds: CartPole-v1 30 runs x ~2 min, CartPole-v0 45 runs x ~3.5 min "
              "(the source runs' wall times), Pendulum 50 runs: N=2 8-21 min (median 11), N=6 19-26 min (median 23) "
              "a run, measured on seeds 105-110 (run wall time, 1-2 workers on a loaded 2-core AMD EPYC, "
              "2026-12-25; the first estimate, ~8 min, was the source runs' and left out the load); the first 5 "
              "seeds of every block are the source studies' committed runs",
))
