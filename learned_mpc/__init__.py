"""learned_mpc: MPC-RL with learned models (equ7-equ12, equ17, equ71), the deep agents and the tabular suite.

Public names are loaded lazily, so ``import learned_mpc`` stays light (no torch until a name is used):
``multistep_targets``, ``multistep_loss`` (:mod:`learned_mpc.targets`), ``DynamicsModel``
(:mod:`learned_mpc.models`), ``ReplayBuffer`` (:mod:`learned_mpc.buffer`), ``DQNAgent``/``DQNConfig``
(:mod:`learned_mpc.agents.dqn`), ``DDPGAgent``/``DDPGConfig`` (:mod:`learned_mpc.agents.ddpg`),
``train_deep``, ``load_agent`` (:mod:`learned_mpc.training`), ``TrainOptions``, ``train``
(:mod:`learned_mpc.run`).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "multistep_targets": "learned_mpc.targets",
    "multistep_loss": "learned_mpc.targets",
    "DynamicsModel": "learned_mpc.models",
    "ReplayBuffer": "learned_mpc.buffer",
    "DQNAgent": "learned_mpc.agents.dqn",
    "DQNConfig": "learned_mpc.agents.dqn",
    "DDPGAgent": "learned_mpc.agents.ddpg",
    "DDPGConfig": "learned_mpc.agents.ddpg",
    "train_deep": "learned_mpc.training",
    "load_agent": "learned_mpc.training",
    "TrainOptions": "learned_mpc.run",
    "train": "learned_mpc.run",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'learned_mpc' has no attribute {name!r}")
