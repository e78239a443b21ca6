"""Tabular suite on Cliff Walking: Q-learning, n-step TD, Dyna-Q and Dyna-MPC (the tabular form of equ12).

The paper's first result (Fig. 4a) is tabular. This package runs the four methods on one grid, with one
random generator per run, a model that is never read at unvisited pairs, greedy evaluation after every
episode and compute accounting (Q-table writes and model look-ups per real step) next to the returns.
"""

from learned_mpc.tabular.agents import DynaMPC, DynaQ, NStepTD, QLearning, TabularAgent, make_agent, model_target
from learned_mpc.tabular.config import TABULAR_ALGOS, TabularConfig, preset_config
from learned_mpc.tabular.model import TabularModel, UnvisitedPairError
from learned_mpc.tabular.training import (
    CLIFF_OPTIMAL_RETURN,
    TabularRun,
    config_from_options,
    episodes_to_threshold,
    run_tabular,
    train_tabular,
)

__all__ = [
    "TABULAR_ALGOS",
    "TabularConfig",
    "preset_config",
    "TabularModel",
    "UnvisitedPairError",
    "TabularAgent",
    "QLearning",
    "NStepTD",
    "DynaQ",
    "DynaMPC",
    "make_agent",
    "model_target",
    "TabularRun",
    "run_tabular",
    "train_tabular",
    "episodes_to_threshold",
    "config_from_options",
    "CLIFF_OPTIMAL_RETURN",
]
