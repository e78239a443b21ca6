"""The action-filter hook: something that may change an action before the env applies it (a safety filter).

A training loop (:func:`learned_mpc.training.train_deep`) and the evaluation harness take the hook without
knowing what is behind it, so ``learned_mpc`` never imports ``linear_mpc``: ``studies`` builds a
:class:`linear_mpc.SafetyFilter` from an env's plant declaration and hands it in as an :class:`ActionFilter`
(:func:`studies.safety.safety_monitor`).

- :class:`ActionFilter`: the protocol. ``filter_action(obs, action) -> FilteredAction(action, intervened)``
  (the action to apply, in the env's action space, whether it differs from the proposal, and whether the filter
  could not certify it) and
  ``reset(seed=None)`` at every episode's start (the filter's stored plan belongs to one episode).
- :class:`SafetyMonitor`: what a training run is given: a factory of filters (training and evaluation each get
  their own, since an evaluation runs in the middle of a training episode), the per-step violation count of the
  env's stated constraints, and the JSON-able description of both that enters the run's recorded identity.
- :class:`FilteredController`: any :class:`~mpc_bridge.controller.Controller` with its every ``act`` filtered,
  for the harness (:func:`mpc_bridge.evaluation.evaluate`), counting interventions per episode.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, runtime_checkable

__all__ = ["ActionFilter", "FilteredAction", "SafetyMonitor", "FilteredController"]


class FilteredAction(NamedTuple):
    """What an :class:`ActionFilter` returns."""

    action: Any
    """The action to apply, in the env's action space (an ``int`` for a discrete space)."""
    intervened: bool
    """Whether ``action`` differs from the proposal."""
    uncertified: bool = False
    """Whether the filter could not certify ``action`` as safe (no safe input existed: a state outside the filter's
    feasible set, or no safe discrete action); the filter's best effort is applied."""


@runtime_checkable
class ActionFilter(Protocol):
    """A hook between a policy and the env: ``filter_action(obs, proposal) -> FilteredAction``.

    Methods
    -------
    reset(seed=None)
        Forget episode state (a safety filter's stored backup plan); called at every episode's start.
    filter_action(obs, action)
        The action to apply for the proposed ``action`` at observation ``obs`` and whether it was changed.
    """

    def reset(self, seed: int | None = None) -> None:  # pragma: no cover - protocol
        ...

    def filter_action(self, obs: Any, action: Any) -> FilteredAction:  # pragma: no cover - protocol
        ...


def _check_filter(value: Any, where: str) -> Any:
    if not (callable(getattr(value, "filter_action", None)) and callable(getattr(value, "reset", None))):
        raise ValueError(f"{where} must be an ActionFilter (filter_action(obs, action) -> (action, intervened) and "
                         f"reset(seed=None)), got {type(value).__name__}")
    return value


@dataclass(frozen=True)
class SafetyMonitor:
    """The safety side of a training run: the action filter (if any), the violation count, their description.

    Parameters
    ----------
    make_filter : callable, optional
        ``make_filter() -> ActionFilter``: a new filter each call (the training loop makes one for its episodes
        and one for its evaluations). ``None``: actions are not filtered, violations are still counted.
    violation_fn : callable, optional
        ``violation_fn(obs, info) -> int``: violations of the env's stated constraints on a step (``obs`` the new
        observation), the count the harness takes as its ``violation_fn``. ``None``: none counted (0).
    identity : mapping, default {}
        JSON-able description of both (the filter's horizon, bounds, solver, ...): it enters the run's recorded
        configuration, so a run with another filter is another run.
    """

    make_filter: Callable[[], ActionFilter] | None = None
    violation_fn: Callable[[Any, Mapping[str, Any]], int] | None = None
    identity: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.make_filter is not None and not callable(self.make_filter):
            raise ValueError(f"make_filter must be callable as make_filter() -> ActionFilter, got "
                             f"{type(self.make_filter).__name__}")
        if self.violation_fn is not None and not callable(self.violation_fn):
            raise ValueError(f"violation_fn must be callable as violation_fn(obs, info) -> int, got "
                             f"{type(self.violation_fn).__name__}")
        if not isinstance(self.identity, Mapping):
            raise ValueError(f"identity must be a mapping (JSON-able), got {type(self.identity).__name__}")
        try:
            json.dumps(dict(self.identity), sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"identity must be JSON-able (it enters the run's config.json): {exc}") from exc

    @property
    def filtered(self) -> bool:
        """Whether actions are filtered."""
        return self.make_filter is not None

    def new_filter(self) -> ActionFilter | None:
        """A new filter from :attr:`make_filter` (checked), or ``None`` when actions are not filtered.

        Returns
        -------
        ActionFilter or None
        """
        if self.make_filter is None:
            return None
        return _check_filter(self.make_filter(), "make_filter()")

    def violations(self, obs: Any, info: Mapping[str, Any]) -> int:
        """Violations on one step (0 without a :attr:`violation_fn`).

        Parameters
        ----------
        obs : array_like
            The observation after the step.
        info : mapping
            The step's info.

        Returns
        -------
        int
        """
        return 0 if self.violation_fn is None else int(self.violation_fn(obs, info))

    def record(self) -> dict[str, Any]:
        """The description that enters a run's configuration: ``{"filtered": bool, **identity}``.

        Returns
        -------
        dict
        """
        return {"filtered": self.filtered, **dict(self.identity)}


class FilteredController:
    """A :class:`~mpc_bridge.controller.Controller` whose every action passes through an :class:`ActionFilter`.

    Parameters
    ----------
    controller : Controller
        The proposing controller (``act(obs)``; ``reset(seed=None)`` called when it has one).
    action_filter : ActionFilter
        The filter (reset with the controller at every episode's start).

    Attributes
    ----------
    episode_steps, episode_interventions, episode_uncertified : int
        Steps, changed actions and uncertified actions since the last :meth:`reset`.
    steps, interventions, uncertified : int
        The same since construction.
    """

    def __init__(self, controller: Any, action_filter: ActionFilter) -> None:
        if not callable(getattr(controller, "act", None)):
            raise ValueError(f"controller must have an act(obs) method (the Controller protocol), got "
                             f"{type(controller).__name__}")
        self.controller = controller
        self.filter = _check_filter(action_filter, "action_filter")
        self.episode_steps = self.episode_interventions = self.episode_uncertified = 0
        self.steps = self.interventions = self.uncertified = 0

    def reset(self, seed: int | None = None) -> None:
        """Reset the proposing controller (with ``seed``), the filter and the episode counts.

        Parameters
        ----------
        seed : int, optional
            Passed to both.
        """
        fn = getattr(self.controller, "reset", None)
        if callable(fn):
            fn(seed=seed)
        self.filter.reset(seed)
        self.episode_steps = self.episode_interventions = self.episode_uncertified = 0

    def act(self, obs: Any) -> Any:
        """The filtered action for ``obs``.

        Parameters
        ----------
        obs : array_like
            Observation.

        Returns
        -------
        numpy.ndarray or int
            The action to apply.
        """
        out = self.filter.filter_action(obs, self.controller.act(obs))
        changed, uncertified = int(bool(out.intervened)), int(bool(out.uncertified))
        self.episode_steps += 1
        self.episode_interventions += changed
        self.episode_uncertified += uncertified
        self.steps += 1
        self.interventions += changed
        self.uncertified += uncertified
        return out.action
