"""The safety filter of an env, as the action-filter hook of training and evaluation (SPEC 13, issue 28).

:func:`safety_monitor` is the one place that turns an env id into what ``train_deep(..., safety=)`` takes: a
:class:`linear_mpc.SafetyFilter` built from the env's plant declaration (:meth:`SafetyFilter.from_plant`: the
linearisation at the equilibrium, the declared bounds), wrapped as an :class:`mpc_bridge.action_filter.ActionFilter`
(:class:`PlantSafetyFilter`: observation to state, action to input and back, the closest safe discrete action
for a discrete env through :func:`linear_mpc.safety.select_discrete`), and the violation count of the same stated
bounds. ``mpc-bridge train --safety-filter``, the ``safety-filter`` study and ``compare`` all call it.

Which bounds: the plant declaration's ``safe_min`` / ``safe_max`` (default its ``x_min`` / ``x_max``), scaled by
its ``safe_tighten``. The CartPoles declare no controller state bounds (their track and angle limits end the
episode: the env's termination rule, not a controller constraint) but state those limits as their safe bounds
(|x| <= 2.4 m, |theta| <= 12 deg), 0.9 of them kept. The count is one violation per step whose new state is
outside the stated bounds: for a ``from_control`` env the env's own ``info["violation"]`` (the harness's count);
for a CartPole it counts the angle limit too, where the registry's count (``env_spec(id).constraints``) counts the
track only.

Imports no study module.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.action_filter import FilteredAction, SafetyMonitor
from mpc_bridge.checks import check_choice, reject_unknown
from mpc_bridge.envs import find_env_spec, make_env

__all__ = ["safety_monitor", "train_with_safety_filter", "safety_filter_for", "stated_bounds", "PlantSafetyFilter",
           "SOLVERS"]

SOLVERS = ("daqp", "osqp", "casadi")
"""Backends of the filter (DAQP by default: 0.14-0.19 ms a solve in ``benchmarks/RESULTS.md``, ``safety_filter``)."""


def _plant(env_id: str) -> Any:
    spec = find_env_spec(env_id)
    plant = None if spec is None else spec.get_plant()
    if plant is None:
        raise ValueError(f"--safety-filter needs a plant declaration, and env {env_id!r} has none: declare one "
                         "(README 'Your own plant': EnvSpec(plant=...) or mpc_bridge.envs.from_control), or train "
                         "without --safety-filter")
    if not plant.generic:
        raise ValueError(f"--safety-filter cannot guard env {env_id!r}: its declaration leaves the generic "
                         f"controllers out ({plant.notes or 'generic=False'}); the filter of a fixed linearisation "
                         "cannot state that constraint, train without --safety-filter")
    return plant


def stated_bounds(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    """The state bounds the filter keeps and the violations count: the declaration's ``safe_min`` / ``safe_max``
    (its ``x_min`` / ``x_max`` unless it states others, as the CartPoles do for their track and angle limits).

    Parameters
    ----------
    env_id : str
        An env with a plant declaration.

    Returns
    -------
    x_min, x_max : numpy.ndarray
        ``(n,)`` each (``-inf`` / ``inf`` where a state is not bounded).

    Raises
    ------
    ValueError
        No plant declaration, or a plant with no state bounds (nothing for a filter to keep).
    """
    plant = _plant(env_id)
    n = plant.n
    stated = plant.safe_min is not None or plant.safe_max is not None
    lo_d, hi_d = (plant.safe_min, plant.safe_max) if stated else (plant.x_min, plant.x_max)
    lo = np.full(n, -np.inf) if lo_d is None else np.asarray(lo_d, dtype=float).copy()
    hi = np.full(n, np.inf) if hi_d is None else np.asarray(hi_d, dtype=float).copy()
    if not (np.any(np.isfinite(lo)) or np.any(np.isfinite(hi))):
        raise ValueError(f"--safety-filter needs state bounds to keep, and the plant of env {env_id!r} declares none "
                         "(x_min= / x_max= of its declaration or of from_control); train without --safety-filter")
    return lo, hi


def _json_bounds(v: np.ndarray) -> list[float | None]:
    return [float(x) if math.isfinite(x) else None for x in v]


class _BoundViolations:
    """One violation per step whose new state (``plant.to_state(obs)``) is outside ``[lo, hi]`` (picklable)."""

    def __init__(self, plant: Any, lo: np.ndarray, hi: np.ndarray) -> None:
        self.plant, self.lo, self.hi = plant, lo, hi

    def __call__(self, obs: Any, info: Mapping[str, Any]) -> int:
        x = self.plant.to_state(obs)
        return int(bool(np.any(x < self.lo) or np.any(x > self.hi)))


class PlantSafetyFilter:
    """A :class:`linear_mpc.SafetyFilter` on an env's plant as an :class:`~mpc_bridge.action_filter.ActionFilter`.

    Continuous actions: the proposal's input (``plant.input_of_action``) is filtered and the filtered input is
    mapped back to the action (``u / action_scale``). Discrete actions: :func:`linear_mpc.safety.select_discrete`
    over the declaration's ``action_inputs`` (the proposal if it is safe, else the nearest safe action, else the
    action nearest the continuous filtered input, flagged ``uncertified``). When no plan from the state meets the
    constraints (a state outside the filter's feasible set, reachable under model mismatch) and the backup plan is
    used up, the filter's backup controller is applied instead, the terminal LQR input ``clip(-K x)`` (its nearest
    action for a discrete env), flagged ``uncertified``; counted in :attr:`failures`.

    Parameters
    ----------
    safety_filter : linear_mpc.SafetyFilter
        The filter (on the plant's state and input).
    plant : mpc_bridge.plant.Plant
        The declaration (observation to state, action to input).
    action_space : gymnasium.spaces.Box or Discrete
        The env's action space.

    Attributes
    ----------
    failures : int
        Steps where the filter had no plan and its backup controller acted (since construction).
    """

    def __init__(self, safety_filter: Any, plant: Any, action_space: gym.spaces.Space) -> None:
        from linear_mpc.errors import MPCError
        from linear_mpc.safety import select_discrete

        self.filter, self.plant, self.space = safety_filter, plant, action_space
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        if self.discrete and plant.action_inputs is None:
            raise ValueError("a discrete action space needs the plant's action_inputs (the input each action applies) "
                             "for the safety filter to choose among them")
        self._select, self._errors = select_discrete, MPCError
        self.failures = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the filter's stored plan (a new episode).

        Parameters
        ----------
        seed : int, optional
            Ignored (the filter is deterministic).
        """
        self.filter.reset()

    def _action_of_input(self, u: np.ndarray) -> Any:
        a = np.clip(u / self.plant.action_scale, self.space.low, self.space.high)
        return a.astype(self.space.dtype)

    def _nearest_action(self, u: np.ndarray) -> int:
        d = self.plant.action_inputs - u
        return int(np.argmin(np.einsum("ij,jk,ik->i", d, self.filter.R, d)))

    def _backup_input(self, x: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        K = self.filter.terminal_gain
        u = fallback if K is None else -K @ x
        return np.minimum(np.maximum(u, self.filter.u_min), self.filter.u_max)

    def filter_action(self, obs: Any, action: Any) -> FilteredAction:
        """The action to apply for the proposed ``action`` at observation ``obs``.

        Parameters
        ----------
        obs : array_like
            Observation.
        action : int or array_like
            The proposal, in the env's action space.

        Returns
        -------
        FilteredAction
            ``(action, intervened, uncertified)``.
        """
        x = self.plant.to_state(obs)
        if self.discrete:
            a = int(action)
            try:
                choice = self._select(self.filter, x, self.plant.action_inputs, a)
            except self._errors:
                self.failures += 1
                b = self._nearest_action(self._backup_input(x, self.plant.action_inputs[a]))
                return FilteredAction(b, b != a, True)
            return FilteredAction(choice.index, choice.intervened, not choice.safe)
        u = self.plant.input_of_action(action, self.space)
        try:
            res = self.filter.filter(x, u)
        except self._errors:
            self.failures += 1
            applied = self._action_of_input(self._backup_input(x, u))
            return FilteredAction(applied, bool(np.any(applied != np.asarray(action))), True)
        if not res.intervened:
            return FilteredAction(action, False, False)
        return FilteredAction(self._action_of_input(res.u), True, False)


def _tighten(env_id: str, tighten: float | None) -> float:
    if tighten is None:
        return _plant(env_id).safe_tighten
    if isinstance(tighten, bool) or not isinstance(tighten, int | float) or not 0 < float(tighten) <= 1:
        raise ValueError(f"tighten must be a fraction in (0, 1] of the stated bounds, got {tighten!r}")
    return float(tighten)


def safety_filter_for(env_id: str, *, horizon: int | None = None, solver: str = "daqp", fallback: str | None = "backup",
                      terminal_set: Any = "invariant", tighten: float | None = None, e_scale: float = 1.0,
                      **options: Any) -> Any:
    """The :class:`linear_mpc.SafetyFilter` of an env's plant declaration and its :func:`stated_bounds`.

    Parameters
    ----------
    env_id : str
        An env with a plant declaration whose equilibrium is the origin.
    horizon : int, optional
        Default the plant's.
    solver : {"daqp", "osqp", "casadi"}, default "daqp"
        Backend.
    fallback : {"backup", None}, default "backup"
        As :class:`linear_mpc.SafetyFilter`.
    terminal_set : default "invariant"
        As :class:`linear_mpc.SafetyFilter`.
    tighten : float, optional
        The filter keeps ``tighten * [x_min, x_max]`` (the bounds scaled toward the origin, the equilibrium), a
        margin for the linearisation's error on a nonlinear plant; default the declaration's ``safe_tighten``
        (0.9 for the CartPoles, 1 otherwise).
    e_scale : float, default 1
        The invariant terminal set is that of the LQR of ``(G, e_scale * E)`` (the plant's weights): a larger
        ``e_scale`` is a gentler backup controller, whose set under the input bounds is larger, so that the
        filter problem is feasible farther from the equilibrium within its horizon. On ``safety/BoundedMass-v0``
        (E = 0.01, starts at |position| <= 2, N = 10): ``e_scale`` 1 left starts infeasible (65 violations in 10
        episodes of 100 steps), 1000 none.
    **options
        Other :class:`linear_mpc.SafetyFilter` keywords (``R``, ``margin``, ...).

    Returns
    -------
    linear_mpc.SafetyFilter
    """
    from linear_mpc import SafetyFilter

    check_choice("solver", solver, SOLVERS)
    plant = _plant(env_id)
    lo, hi = stated_bounds(env_id)
    t = _tighten(env_id, tighten)
    if isinstance(e_scale, bool) or not isinstance(e_scale, int | float) or not 0 < float(e_scale) < math.inf:
        raise ValueError(f"e_scale must be a positive finite number (the terminal LQR's input weight is e_scale * E), "
                         f"got {e_scale!r}")
    if float(e_scale) != 1.0:
        options.setdefault("E", float(e_scale) * plant.E)
    return SafetyFilter.from_plant(plant, horizon, x_min=t * lo, x_max=t * hi, solver=solver, fallback=fallback,
                                   terminal_set=terminal_set, **options)


class _FilterFactory:
    """``make_filter()`` of :func:`safety_monitor`: a new :class:`PlantSafetyFilter` each call."""

    def __init__(self, env_id: str, kwargs: dict[str, Any]) -> None:
        self.env_id, self.kwargs = env_id, kwargs
        self._space: gym.spaces.Space | None = None
        self._spare: PlantSafetyFilter | None = None

    def check(self) -> None:
        """Build one filter now (a declaration the filter cannot take fails here); the next call returns it."""
        self._spare = self()

    def __call__(self) -> PlantSafetyFilter:
        if self._spare is not None:
            out, self._spare = self._spare, None
            return out
        if self._space is None:
            env = make_env(self.env_id)
            try:
                self._space = env.action_space
            finally:
                env.close()
        return PlantSafetyFilter(safety_filter_for(self.env_id, **self.kwargs), _plant(self.env_id), self._space)


def safety_monitor(env_id: str, *, filtered: bool = True, horizon: int | None = None, solver: str = "daqp",
                   fallback: str | None = "backup", tighten: float | None = None, e_scale: float = 1.0,
                   **kwargs: Any) -> SafetyMonitor:
    """What ``train_deep(..., safety=)`` takes for ``env_id``: its safety filter (or none) and the violation count.

    Parameters
    ----------
    env_id : str
        An env with a plant declaration and state bounds (see :func:`stated_bounds`); a mismatch setting's env id
        (``cvl/...``) keeps its base env's nominal declaration, so the filter is built on the nominal model.
    filtered : bool, default True
        Filter the actions; ``False``: count violations only (the unfiltered arm of a study).
    horizon : int, optional
        Filter horizon (default the plant's).
    solver : {"daqp", "osqp", "casadi"}, default "daqp"
        Filter backend.
    fallback : {"backup", None}, default "backup"
        As :class:`linear_mpc.SafetyFilter`.
    tighten : float, optional
        Fraction of the stated bounds the filter keeps (see :func:`safety_filter_for`); violations are always
        counted on the stated bounds.
    e_scale : float, default 1
        Input-weight scale of the terminal LQR (see :func:`safety_filter_for`).
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    mpc_bridge.action_filter.SafetyMonitor
        ``identity`` records the env, the bounds and (when filtered) the filter's settings.

    Raises
    ------
    ValueError
        One line: an env without a plant declaration (and the way out), without state bounds, or whose
        declaration leaves the generic controllers out (the UAV).
    """
    reject_unknown("safety_monitor", kwargs)
    if not isinstance(filtered, bool):
        raise ValueError(f"filtered must be True or False, got {filtered!r}")
    plant = _plant(env_id)
    lo, hi = stated_bounds(env_id)
    identity: dict[str, Any] = {"bounds": {"x_min": _json_bounds(lo), "x_max": _json_bounds(hi)},
                                "violations": "steps whose new state is outside [x_min, x_max]"}
    make = None
    if filtered:
        check_choice("solver", solver, SOLVERS)
        check_choice("fallback", fallback, ("backup", None))
        N = int(plant.horizon if horizon is None else horizon)
        t = _tighten(env_id, tighten)
        identity["filter"] = {"kind": "SafetyFilter.from_plant", "horizon": N, "solver": solver,
                              "fallback": fallback, "terminal_set": "invariant", "tighten": t,
                              "e_scale": float(e_scale)}
        make = _FilterFactory(env_id, {"horizon": N, "solver": solver, "fallback": fallback, "tighten": t,
                                       "e_scale": float(e_scale)})
        make.check()  # a declaration the filter cannot take fails here, in one line, not in the first episode
    return SafetyMonitor(make_filter=make, violation_fn=_BoundViolations(plant, lo, hi), identity=identity)


def train_with_safety_filter(options: Any, *, filtered: bool = True, stop_after_checkpoints: int | None = None,
                             **filter_options: Any) -> dict[str, Any]:
    """``mpc-bridge train ... --safety-filter``: a deep training run with every action filtered.

    Parameters
    ----------
    options : learned_mpc.options.TrainOptions
        The run (``algo`` one of dqn, dqn-mpc, ddpg, ddpg-mpc).
    filtered : bool, default True
        ``False``: no filter, violations counted only (the unfiltered arm of the ``safety-filter`` study).
    stop_after_checkpoints : int, optional
        Test hook of :func:`learned_mpc.training.train_deep`.
    **filter_options
        :func:`safety_monitor` keywords (``horizon``, ``solver``, ``fallback``, ``tighten``).

    Returns
    -------
    dict
        The run's summary, with ``train_violations``, ``train_interventions``, ``train_uncertified`` and
        ``filter_ms_per_step``.

    Raises
    ------
    ValueError
        A tabular algorithm, or an env the filter cannot guard (one line naming it and the way out).
    """
    from learned_mpc.options import DEEP_ALGOS, TrainOptions
    from learned_mpc.training import train_deep

    if not isinstance(options, TrainOptions):
        raise ValueError(f"options must be a learned_mpc.options.TrainOptions, got {type(options).__name__}")
    if options.algo not in DEEP_ALGOS:
        raise ValueError(f"--safety-filter applies to the deep agents ({', '.join(DEEP_ALGOS)}), got algo "
                         f"{options.algo!r}; train it without --safety-filter")
    monitor = safety_monitor(options.env_id, filtered=filtered, **filter_options)
    return train_deep(options, stop_after_checkpoints=stop_after_checkpoints, safety=monitor)
