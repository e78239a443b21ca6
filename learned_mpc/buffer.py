"""Replay buffer: a numpy ring buffer that keeps termination and truncation apart.

Storage is pre-allocated numpy arrays with torch views on the same memory, so a minibatch is one
``index_select`` per field and no per-sample Python. Sampling draws indices from a seeded
``numpy.random.Generator``. A fixed fraction of the slots (every ``k``-th) is a held-out validation split:
the learned model never trains on it, and the gate ``epsilon_m`` is measured on it. The critic and the actor
sample every slot.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mpc_bridge.checks import check_choice, check_positive

__all__ = ["ReplayBuffer"]

_FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")


class ReplayBuffer:
    """Fixed-capacity ring buffer of transitions ``(s, a, r, s', terminated, truncated)``.

    Parameters
    ----------
    capacity : int
        Number of transitions kept; the oldest are overwritten. A first-class setting: the paper claims
        the MPC variants need a smaller one.
    obs_dim : int
        Observation size.
    action_dim : int
        Action size for continuous actions; ignored (actions are integers) when ``discrete``.
    discrete : bool
        Store actions as ``int64`` indices instead of float vectors.
    validation_fraction : float, default 0.1
        Fraction of slots held out for model validation (every ``round(1/f)``-th slot); 0 disables it
        (then the validation split is the training split).
    seed : int, default 0
        Seed of the sampling generator.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        action_dim: int,
        discrete: bool,
        validation_fraction: float = 0.1,
        seed: int = 0,
    ) -> None:
        check_positive("capacity", capacity, integer=True)
        check_positive("obs_dim", obs_dim, integer=True)
        if not 0.0 <= validation_fraction < 0.5:
            raise ValueError(f"validation_fraction must be in [0, 0.5), got {validation_fraction!r}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.discrete = bool(discrete)
        self.action_dim = 1 if discrete else int(action_dim)
        self.k = int(round(1.0 / validation_fraction)) if validation_fraction > 0 else 0
        if self.k and self.capacity < 2 * self.k:
            raise ValueError(f"capacity must be at least {2 * self.k} with validation_fraction {validation_fraction}")
        self.rng = np.random.default_rng(seed)
        cap = self.capacity
        self.obs = np.zeros((cap, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((cap, obs_dim), dtype=np.float32)
        self.actions = np.zeros(cap, dtype=np.int64) if discrete else np.zeros((cap, action_dim), dtype=np.float32)
        self.rewards = np.zeros(cap, dtype=np.float32)
        self.terminated = np.zeros(cap, dtype=np.bool_)
        self.truncated = np.zeros(cap, dtype=np.bool_)
        self._t = {name: torch.from_numpy(getattr(self, name)) for name in _FIELDS}
        self.ptr = 0
        self.size = 0
        self.added = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs: Any, action: Any, reward: float, next_obs: Any, terminated: bool, truncated: bool) -> None:
        """Store one transition.

        Parameters
        ----------
        obs, next_obs : array_like
            Observation before and after the step (``next_obs`` is the real final observation at the end of
            an episode, never the next episode's reset observation).
        action : array_like or int
            The action taken.
        reward : float
            The reward of the step.
        terminated : bool
            ``next_obs`` is a terminal state (no bootstrap).
        truncated : bool
            The episode was cut by a time limit (bootstrap through it).
        """
        i = self.ptr
        self.obs[i] = obs
        self.actions[i] = action
        self.rewards[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = terminated
        self.truncated[i] = truncated
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.added += 1

    def split_sizes(self) -> tuple[int, int]:
        """Numbers of filled ``(training, validation)`` slots."""
        if not self.k:
            return self.size, self.size
        n_val = self.size // self.k
        return self.size - n_val, n_val

    def sample_indices(self, batch_size: int, split: str = "all") -> np.ndarray:
        """Draw ``batch_size`` slot indices uniformly (with replacement) from a split.

        Parameters
        ----------
        batch_size : int
            Number of indices.
        split : {"all", "train", "validation"}
            ``"all"``: every filled slot (critic and actor); ``"train"``: the model's training slots;
            ``"validation"``: the held-out slots.

        Returns
        -------
        numpy.ndarray
            ``(batch_size,)`` int64 indices.
        """
        check_choice("split", split, ("all", "train", "validation"))
        n_train, n_val = self.split_sizes()
        if self.size == 0 or (split == "validation" and n_val == 0):
            raise ValueError(f"cannot sample split {split!r} from a buffer with {self.size} transitions")
        if split == "all" or not self.k:
            return self.rng.integers(0, self.size, size=batch_size)
        if split == "train":
            j = self.rng.integers(0, n_train, size=batch_size)
            return (j // (self.k - 1)) * self.k + j % (self.k - 1)
        return self.rng.integers(0, n_val, size=batch_size) * self.k + (self.k - 1)

    def sample(self, batch_size: int, split: str = "all") -> dict[str, torch.Tensor]:
        """A minibatch as a dict of torch tensors (``obs``, ``actions``, ``rewards``, ``next_obs``,
        ``terminated``, ``truncated``).

        Parameters
        ----------
        batch_size : int
            Rows in the minibatch.
        split : {"all", "train", "validation"}
            Which slots to draw from; see :meth:`sample_indices`.
        """
        return self.gather(self.sample_indices(batch_size, split))

    def gather(self, indices: np.ndarray) -> dict[str, torch.Tensor]:
        """The transitions at ``indices`` as a dict of torch tensors.

        Parameters
        ----------
        indices : numpy.ndarray
            Slot indices.
        """
        idx = torch.from_numpy(np.asarray(indices, dtype=np.int64))
        return {name: t.index_select(0, idx) for name, t in self._t.items()}

    def statistics(self) -> dict[str, np.ndarray]:
        """Mean and standard deviation of observations, actions, state changes and rewards over the filled slots
        (at most the first 100 000).

        Used to refresh the learned model's input and output normalisation.
        """
        n = min(self.size, 100_000)  # a fixed prefix of slots bounds the cost on big buffers
        obs, nxt = self.obs[:n].astype(np.float64), self.next_obs[:n].astype(np.float64)
        delta = nxt - obs
        out = {
            "obs_mean": obs.mean(0), "obs_std": obs.std(0),
            "delta_mean": delta.mean(0), "delta_std": delta.std(0),
            "reward_mean": np.array([self.rewards[:n].mean()]), "reward_std": np.array([self.rewards[:n].std()]),
        }
        if not self.discrete:
            act = self.actions[:n].astype(np.float64)
            out["action_mean"], out["action_std"] = act.mean(0), act.std(0)
        return out

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the buffer exactly (filled slots, pointers, sampler state)."""
        n = self.size
        state: dict[str, Any] = {name: getattr(self, name)[:n].copy() for name in _FIELDS}
        state.update(ptr=self.ptr, size=self.size, added=self.added, capacity=self.capacity,
                     rng=self.rng.bit_generator.state)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict`.

        Parameters
        ----------
        state : dict
            A buffer state of the same capacity.
        """
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"state has capacity {state['capacity']}, buffer has {self.capacity}")
        n = int(state["size"])
        for name in _FIELDS:
            getattr(self, name)[:n] = state[name]
        self.ptr, self.size, self.added = int(state["ptr"]), n, int(state["added"])
        self.rng.bit_generator.state = state["rng"]
