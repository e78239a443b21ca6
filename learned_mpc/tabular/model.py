"""The tabular environment model of Dyna-Q and Dyna-MPC: the last observed outcome of each (s, a)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["TabularModel", "UnvisitedPairError"]


class UnvisitedPairError(KeyError):
    """A model look-up of a state-action pair that was never observed."""


class TabularModel:
    """Deterministic table model ``(s, a) -> (r, s', terminated)`` of the last real outcome of each pair.

    On a deterministic env (Cliff Walking) it is exact for every pair it has seen; it knows nothing of the
    others, and :meth:`lookup` of an unvisited pair raises :class:`UnvisitedPairError` rather than inventing
    an outcome. Every outcome read (:meth:`lookup`) is counted in :attr:`lookups`, the model's share of the
    compute accounting; :meth:`is_visited` reads only the visit table and is not counted.

    Parameters
    ----------
    n_states : int
        Number of states (``observation_space.n``).
    n_actions : int
        Number of actions (``action_space.n``).
    """

    def __init__(self, n_states: int, n_actions: int) -> None:
        if n_states < 1 or n_actions < 1:
            raise ValueError(f"n_states and n_actions must be >= 1, got {n_states}, {n_actions}")
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.reward = np.zeros((n_states, n_actions))
        self.next_state = np.full((n_states, n_actions), -1, dtype=np.int64)
        self.terminated = np.zeros((n_states, n_actions), dtype=bool)
        self.visited = np.zeros((n_states, n_actions), dtype=bool)
        self.pairs: list[tuple[int, int]] = []
        """Visited pairs in order of first visit (planning samples uniformly from them)."""
        self.lookups = 0
        """Outcome reads so far (:meth:`lookup` calls)."""

    def update(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        """Record the real transition ``(s, a, r, s_next, terminated)`` (overwrites an older outcome).

        Parameters
        ----------
        s, a : int
            The state and action.
        r : float
            The reward observed.
        s_next : int
            The next state observed.
        terminated : bool
            Whether ``s_next`` is terminal (a time-limit truncation is not: pass ``False`` for it).
        """
        if not self.visited[s, a]:
            self.visited[s, a] = True
            self.pairs.append((int(s), int(a)))
        self.reward[s, a] = r
        self.next_state[s, a] = s_next
        self.terminated[s, a] = terminated

    def is_visited(self, s: int, a: int) -> bool:
        """Whether ``(s, a)`` has been observed (a visit-table check, not counted as a look-up).

        Parameters
        ----------
        s, a : int
            The state and action.

        Returns
        -------
        bool
            True once :meth:`update` has recorded the pair.
        """
        return bool(self.visited[s, a])

    def lookup(self, s: int, a: int) -> tuple[float, int, bool]:
        """The recorded outcome of a visited pair.

        Parameters
        ----------
        s, a : int
            The state and action.

        Returns
        -------
        tuple
            ``(reward, next_state, terminated)``.

        Raises
        ------
        UnvisitedPairError
            If ``(s, a)`` was never observed.
        """
        self.lookups += 1
        if not self.visited[s, a]:
            raise UnvisitedPairError(f"model has no outcome for unvisited pair (s={s}, a={a})")
        return float(self.reward[s, a]), int(self.next_state[s, a]), bool(self.terminated[s, a])

    def state_dict(self) -> dict[str, Any]:
        """The model's contents, for a checkpoint."""
        return {"reward": self.reward.copy(), "next_state": self.next_state.copy(),
                "terminated": self.terminated.copy(), "visited": self.visited.copy(),
                "pairs": list(self.pairs), "lookups": self.lookups}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore the contents saved by :meth:`state_dict`.

        Parameters
        ----------
        state : dict
            A dict returned by :meth:`state_dict`.
        """
        self.reward = np.array(state["reward"], dtype=float)
        self.next_state = np.array(state["next_state"], dtype=np.int64)
        self.terminated = np.array(state["terminated"], dtype=bool)
        self.visited = np.array(state["visited"], dtype=bool)
        self.pairs = [(int(s), int(a)) for s, a in state["pairs"]]
        self.lookups = int(state["lookups"])
