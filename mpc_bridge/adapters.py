"""Adapters that turn any policy into a :class:`mpc_bridge.controller.Controller`.

A classical controller computes an input ``u`` from a state ``x``; an env takes an observation and wants an
action in its own space. :class:`PolicyController` closes that gap with an observation-to-state map before the
policy and an action map after it. Action maps here: :class:`BangBang` (CartPole's discrete action from the sign
of a force), :class:`ClipToBox` (clip to a ``Box``), :class:`Affine` (scale and shift). Nothing here imports
``linear_mpc`` or ``learned_mpc``: any object with ``control(x)``, ``act(x)`` or ``__call__(x)`` works.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import numpy as np

from mpc_bridge.checks import as_vector, check_choice, reject_unknown

__all__ = ["PolicyController", "BangBang", "ClipToBox", "Affine", "Compose"]


class BangBang:
    """Map a scalar force to a two-action discrete space: ``u > threshold`` -> ``high_action``, else ``low_action``.

    CartPole-v1's action 1 pushes right (+10 N) and 0 pushes left (-10 N), so ``BangBang()`` applies the sign of
    an MPC's force. A force exactly at the threshold goes to ``low_action`` unless ``tie="high"``.

    Parameters
    ----------
    threshold : float, default 0.0
        Switching force.
    low_action : int, default 0
        Action for forces at or below ``threshold``.
    high_action : int, default 1
        Action for forces above ``threshold``.
    tie : {"low", "high"}, default "high"
        Which action a force equal to ``threshold`` gets.
    """

    def __init__(self, threshold: float = 0.0, low_action: int = 0, high_action: int = 1, tie: str = "high") -> None:
        self.threshold = float(as_vector("threshold", threshold, 1)[0])
        self.low_action = int(low_action)
        self.high_action = int(high_action)
        self.tie = check_choice("tie", tie, ["low", "high"])

    def __call__(self, u: Any) -> int:
        """Return the discrete action for force ``u`` (a scalar or a 1-element array)."""
        arr = np.asarray(u, dtype=float).reshape(-1)
        if arr.size != 1 or not np.isfinite(arr[0]):
            raise ValueError(f"u must be one finite force, got {u!r}")
        val = arr[0]
        if val == self.threshold:
            return self.high_action if self.tie == "high" else self.low_action
        return self.high_action if val > self.threshold else self.low_action


class ClipToBox:
    """Clip an input to ``[low, high]`` and cast it to the action dtype.

    Parameters
    ----------
    low : array_like
        Lower bounds (or a gymnasium ``Box`` passed as ``low``, then ``high`` must be None).
    high : array_like, optional
        Upper bounds.
    dtype : numpy dtype, optional
        Output dtype; default the Box's dtype, else float64.
    """

    def __init__(self, low: Any, high: Any = None, dtype: Any = None) -> None:
        if high is None and hasattr(low, "low") and hasattr(low, "high"):
            space = low
            low, high = space.low, space.high
            dtype = space.dtype if dtype is None else dtype
        if high is None:
            raise ValueError("high must be given unless low is a gymnasium Box")
        self.low = np.asarray(as_vector("low", np.reshape(low, -1), finite=False), dtype=float)
        self.high = np.asarray(as_vector("high", np.reshape(high, -1), self.low.size, finite=False), dtype=float)
        if np.any(self.low > self.high):
            raise ValueError("low must be <= high elementwise")
        self.dtype = np.dtype(np.float64 if dtype is None else dtype)

    def __call__(self, u: Any) -> np.ndarray:
        """Return ``clip(u, low, high)`` with shape ``(dim,)``."""
        arr = np.asarray(u, dtype=float).reshape(-1)
        if arr.size != self.low.size:
            raise ValueError(f"u must have {self.low.size} entries, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("u must have finite entries")
        return np.clip(arr, self.low, self.high).astype(self.dtype)


class Affine:
    """``a = scale * u + offset`` (e.g. a torque to a normalised action).

    Parameters
    ----------
    scale : array_like
        Multiplier (scalar or per entry).
    offset : array_like, default 0.0
        Offset (scalar or per entry).
    """

    def __init__(self, scale: Any, offset: Any = 0.0) -> None:
        self.scale = np.asarray(scale, dtype=float)
        self.offset = np.asarray(offset, dtype=float)
        if not (np.all(np.isfinite(self.scale)) and np.all(np.isfinite(self.offset))):
            raise ValueError("scale and offset must be finite")

    def __call__(self, u: Any) -> np.ndarray:
        """Return ``scale * u + offset``."""
        return self.scale * np.asarray(u, dtype=float) + self.offset


class Compose:
    """Apply maps left to right: ``Compose(f, g)(u) == g(f(u))``.

    Parameters
    ----------
    *maps : callable
        The maps.
    """

    def __init__(self, *maps: Callable[[Any], Any]) -> None:
        for i, f in enumerate(maps):
            if not callable(f):
                raise ValueError(f"maps[{i}] must be callable, got {type(f).__name__}")
        self.maps = maps

    def __call__(self, u: Any) -> Any:
        """Apply every map in turn."""
        for f in self.maps:
            u = f(u)
        return u


def _policy_call(policy: Any) -> Callable[[np.ndarray], Any]:
    for name in ("control", "act"):
        fn = getattr(policy, name, None)
        if callable(fn):
            return fn
    if callable(policy):
        return policy
    raise ValueError(f"policy must be callable or have a control(x) or act(x) method, got {type(policy).__name__}")


class PolicyController:
    """Wrap a state-feedback policy as a :class:`~mpc_bridge.controller.Controller`.

    ``act(obs)`` returns ``action_map(policy(obs_to_state(obs)))``.

    Parameters
    ----------
    policy : object
        ``policy.control(x)`` (e.g. ``linear_mpc.LinearMPC``), ``policy.act(x)`` or ``policy(x)``.
    obs_to_state : callable, optional
        Observation to the policy's state; default a float64 copy.
    action_map : callable, optional
        Policy output to env action (e.g. :class:`BangBang`, :class:`ClipToBox`); default identity.
    reset_fn : callable, optional
        Called as ``reset_fn(seed)`` on :meth:`reset`. Default: ``policy.reset`` when it exists (called with
        ``seed=`` if it takes one, else with no argument).
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.
    """

    def __init__(
        self,
        policy: Any,
        obs_to_state: Callable[[Any], np.ndarray] | None = None,
        action_map: Callable[[Any], Any] | None = None,
        reset_fn: Callable[[int | None], None] | None = None,
        **kwargs: Any,
    ) -> None:
        reject_unknown("PolicyController", kwargs)
        self.policy = policy
        self._call = _policy_call(policy)
        for name, fn in (("obs_to_state", obs_to_state), ("action_map", action_map), ("reset_fn", reset_fn)):
            if fn is not None and not callable(fn):
                raise ValueError(f"{name} must be callable, got {type(fn).__name__}")
        self.obs_to_state = obs_to_state
        self.action_map = action_map
        self.reset_fn = reset_fn
        self.last_input: Any = None

    def reset(self, seed: int | None = None) -> None:
        """Forget episode state: call ``reset_fn(seed)`` or the policy's own ``reset``.

        Parameters
        ----------
        seed : int, optional
            Passed on.
        """
        self.last_input = None
        if self.reset_fn is not None:
            self.reset_fn(seed)
            return
        fn = getattr(self.policy, "reset", None)
        if callable(fn):
            try:
                params = inspect.signature(fn).parameters
            except (TypeError, ValueError):  # pragma: no cover - builtins
                params = {}
            if "seed" in params:
                fn(seed=seed)
            else:
                fn()

    def act(self, obs: Any) -> Any:
        """Return the env action for ``obs``.

        Parameters
        ----------
        obs : array_like
            Env observation.

        Returns
        -------
        numpy.ndarray or int
            The action.
        """
        x = np.array(obs, dtype=float) if self.obs_to_state is None else self.obs_to_state(obs)
        u = self._call(x)
        self.last_input = u
        return u if self.action_map is None else self.action_map(u)
