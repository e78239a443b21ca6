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

The UAV (``mpc_bridge/UAVObstacle-v0``), whose constraint is the moving obstacle and whose declaration leaves the
generic controllers out, gets its own filter, :class:`UAVKeepOutFilter`: the keep-out MPC's point mass on the
horizontal position, its keep-out half-planes linearised along the filter's stored plan and re-linearised each step
(:func:`linear_mpc.safety.keepout_halfspaces`), the obstacle predicted from the observations; its violations are the
steps inside the keep-out radius (``info["collision"]``). :func:`safety_monitor` builds it through the UAV's
declaration (``Plant.safety_monitor = "studies.safety:uav_safety_monitor"``), as any plant can name its own.

Imports no study module.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.action_filter import FilteredAction, SafetyMonitor
from mpc_bridge.checks import check_choice, reject_unknown
from mpc_bridge.envs import find_env_spec, make_env
from mpc_bridge.envs.uav_flow import ifds_velocities, limit_displacements

__all__ = ["safety_monitor", "train_with_safety_filter", "safety_filter_for", "stated_bounds", "PlantSafetyFilter",
           "SOLVERS", "UAVKeepOutFilter", "uav_safety_monitor", "UAV_HORIZON", "UAV_MARGIN", "UAV_GRID"]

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
                   env_kwargs: Mapping[str, Any] | None = None, **kwargs: Any) -> SafetyMonitor:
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
    env_kwargs : mapping, optional
        The run's ``gymnasium.make`` keywords (the UAV's ``action_mode``: which map from action to velocity the
        filter uses).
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
        declaration leaves the generic controllers out and names no ``safety_monitor``.

    Notes
    -----
    A declaration that names its own ``safety_monitor`` (``"module:function"``) gets what that function builds.
    The UAV's (:func:`uav_safety_monitor`; its declaration leaves the generic controllers out, its constraint
    being the moving obstacle) is :class:`UAVKeepOutFilter`, and its violations are the
    steps inside the keep-out radius (``info["collision"]``, the registry's count); ``horizon`` defaults to
    :data:`UAV_HORIZON`, ``tighten`` and ``e_scale`` do not apply.
    """
    reject_unknown("safety_monitor", kwargs)
    if not isinstance(filtered, bool):
        raise ValueError(f"filtered must be True or False, got {filtered!r}")
    if env_kwargs is not None and not isinstance(env_kwargs, Mapping):
        raise ValueError(f"env_kwargs must be a mapping of gymnasium.make keywords, got {type(env_kwargs).__name__}")
    spec = find_env_spec(env_id)
    declared = None if spec is None else spec.get_plant()
    if declared is not None and declared.safety_monitor:  # the declaration names its own monitor (the UAV's)
        module, _, name = declared.safety_monitor.partition(":")
        build = getattr(importlib.import_module(module), name)
        return build(env_id, env_kwargs, filtered=filtered, horizon=horizon, solver=solver, fallback=fallback,
                     tighten=tighten, e_scale=e_scale)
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


class _UAVFilterFactory:
    """``make_filter()`` of the UAV's monitor: a new :class:`UAVKeepOutFilter` each call (picklable)."""

    def __init__(self, config: Any, horizon: int, solver: str) -> None:
        self.config, self.horizon, self.solver = config, horizon, solver

    def __call__(self) -> UAVKeepOutFilter:
        return UAVKeepOutFilter(self.config, horizon=self.horizon, solver=self.solver)


def uav_safety_monitor(env_id: str, env_kwargs: Mapping[str, Any] | None, *, filtered: bool, horizon: int | None,
                       solver: str, fallback: str | None, tighten: float | None, e_scale: float) -> SafetyMonitor:
    """The UAV's :class:`SafetyMonitor`: :class:`UAVKeepOutFilter` (or none) and the collision count.

    Named by the UAV's declaration (``Plant.safety_monitor``); :func:`safety_monitor` calls it.

    Parameters
    ----------
    env_id : str
        A UAV env (its ``unwrapped.config`` a ``UAVConfig``).
    env_kwargs : mapping, optional
        Its keywords (``action_mode`` picks velocity or IFDS actions).
    filtered, horizon, solver, fallback, tighten, e_scale
        As :func:`safety_monitor` (``fallback`` must be ``"backup"``; ``tighten`` and ``e_scale`` unset).

    Returns
    -------
    SafetyMonitor
        ``identity`` records the keep-out rule and (when filtered) the filter's settings.

    Raises
    ------
    ValueError
        One line: an env that is not the UAV, or settings the UAV filter does not take.
    """
    config = _uav_config(env_id, env_kwargs)
    if config is None:
        raise ValueError(f"{env_id}: uav_safety_monitor needs an env whose unwrapped.config is a UAVConfig (the "
                         f"UAV); declare another safety_monitor for this plant")
    identity: dict[str, Any] = {"bounds": "keep-out: horizontal distance to the obstacle axis >= R",
                                "violations": "steps inside the keep-out radius (info['collision'])"}
    make = None
    if filtered:
        check_choice("solver", solver, SOLVERS)
        if fallback != "backup":
            raise ValueError(f"the UAV filter always falls back on its stored plan (fallback='backup'), got "
                             f"fallback={fallback!r}")
        if tighten is not None or float(e_scale) != 1.0:
            raise ValueError("tighten and e_scale shape a filter of state bounds; the UAV filter keeps the moving "
                             "obstacle out (its margin is UAV_MARGIN): leave them unset")
        N = int(UAV_HORIZON if horizon is None else horizon)
        identity["filter"] = {"kind": "UAVKeepOutFilter", "horizon": N, "solver": solver, "margin": UAV_MARGIN,
                              "action_mode": config.action_mode,
                              # which rule chose the action (the record of a run; IFDS mode changed rule on 12-25)
                              "rule": ("rollouts of the proposal and the held IFDS grid, speed scale fitted"
                                       if config.action_mode == "ifds" else "velocity QP on the keep-out rows")}
        make = _UAVFilterFactory(config, N, solver)
        make()  # a configuration the filter cannot take fails here, in one line
    return SafetyMonitor(make_filter=make, violation_fn=_CollisionViolations(), identity=identity)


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
    filter_options.setdefault("env_kwargs", (options.overrides or {}).get("env_kwargs"))
    monitor = safety_monitor(options.env_id, filtered=filtered, **filter_options)
    return train_deep(options, stop_after_checkpoints=stop_after_checkpoints, safety=monitor)


# ------------------------------------------------------------------------------------------------ the UAV
UAV_HORIZON = 8
"""The UAV filter's N (3.2 s at dt 0.4 s). Velocity mode, a proposal flying straight at the goal, on the 21 standard
starts (the 20 evaluation scenarios and the paper's test obstacle): N = 5, 6, 8, 10, 15, 20 left 3, 0, 0, 1, 2, 3 of
them with a collision (the longer plans' far stages, linearised along a worse stored plan, mislead)."""
UAV_MARGIN = 0.05
"""Clearance (m) the UAV filter adds to ``R = rho_o + rho_u`` (the keep-out MPC's margin)."""
UAV_GRID = (-1.0, -0.5, 0.0, 0.5, 1.0)
"""Values of each IFDS parameter (an action in [-1, 1]) whose combinations are the candidates of an intervention."""
_POLY_SIDES = 16  # the speed disc as a 16-gon (8 row pairs)
_MAX_TURN_RATE = 3.0  # rad/s: a larger estimated obstacle turn rate is taken as noise (scenarios: |w| <= 0.6, x3: 1.8)
_WEDGE_CAP = math.radians(85.0)  # a stage's heading cone stays convex (< 90 deg either side)
_HARD = 1e3  # the speed and yaw rows scaled: their slack costs 1e3 times a keep-out slack (effectively hard rows)
_SPEEDS = np.round(np.arange(0.05, 2.0001, 0.05), 2)  # candidate speed scales
_FILTER_ATTRS = ("_backup", "_xN", "last", "steps", "interventions", "backups", "retries")  # a SafetyFilter's state


def _finite_plan(res: Any) -> np.ndarray | None:
    """The predicted positions of a filter result, or None where the plan is partly unknown (a backup step)."""
    x = res.x
    return x.copy() if res.status == "optimal" and np.all(np.isfinite(x)) else None


class _CollisionViolations:
    """One violation per step inside the keep-out radius (``info["collision"]``, the env's own test; picklable)."""

    def __call__(self, obs: Any, info: Mapping[str, Any]) -> int:
        return int(bool(info.get("collision", False)))


def _uav_config(env_id: str, env_kwargs: Mapping[str, Any] | None) -> Any:
    """The env's ``UAVConfig`` (for these ``env_kwargs``), or None when the env is not the UAV."""
    from mpc_bridge.envs.uav_config import UAVConfig

    env = make_env(env_id, **dict(env_kwargs or {}))
    try:
        config = getattr(env.unwrapped, "config", None)
    finally:
        env.close()
    return config if isinstance(config, UAVConfig) else None


class UAVKeepOutFilter:
    """The safety filter of ``mpc_bridge/UAVObstacle-v0``: keep out of the moving obstacle (an
    :class:`~mpc_bridge.action_filter.ActionFilter`).

    **Model and input.** The filter works on the horizontal position ``p`` (the cylinder is infinitely tall: the
    altitude never decides a collision) with the point-mass model of the keep-out MPC, ``p_{k+1} = p_k + dt u_k``,
    whose input ``u`` is the horizontal velocity the UAV *realises*: the action is mapped to its commanded velocity
    by the env's own transition (velocity mode: ``v_max a``; IFDS mode: the flow field
    :func:`~mpc_bridge.envs.uav_flow.ifds_velocity` at the observed positions, exact), then to the displacement the
    kinematic limits let through (:func:`~mpc_bridge.envs.uav_flow.limit_displacement`, with the previous actual
    displacement tracked from the observations), so that the model's first step is the env's step.

    **The problem** (velocity mode; :class:`linear_mpc.SafetyFilter`, ``min ||u_0 - u_L||^2``, plans of ``N`` steps):
    per stage ``k = 1..N`` the keep-out half-plane ``n_k' p_k >= n_k' o_k + R + margin`` linearised along the stored
    plan shifted by one step (:func:`linear_mpc.safety.keepout_halfspaces`, as the keep-out MPC does; before the
    first plan, along the proposal held for N steps) about the obstacle's predicted centre ``o_k``; the speed disc
    as a 16-gon (stage 0: circumscribed, so that no realisable velocity is cut; later stages: inscribed); the
    yaw-rate limit as a cone: stage 0 within +-10 deg of the previous heading (exactly the env's set of velocities
    it realises unchanged), stage k within +-10 (k+1) deg (capped at 85 deg; a convex relaxation of the cumulative
    turn). The rows are soft (exact L1 penalty, 1e4; the speed and yaw rows scaled by 1e3, so effectively hard):
    the problem is always solvable, a plan that needs a keep-out slack is flagged ``uncertified``, and then the
    problem is solved once more with every stage's half-plane linearised at the UAV's position (where staying put
    is inside all of them: a stored plan that swings around the obstacle can leave no safe plan near it). No
    terminal set: the obstacle moves, and no invariant set of the point mass is known
    for it; the filter is as safe as its horizon and its prediction, which the study measures.

    **Obstacle prediction** from the observations alone: the observed centre and velocity and the turn rate of
    the velocity between the last two observations (constant turn rate: exact for the env's circles, crossings and
    static obstacles after the first step; constant velocity on the first).

    **Applied action.** Velocity mode: the filtered velocity, with the proposal's realised climb angle kept (so
    that the env realises it unchanged), ``a = (u, v_z) / v_max``. IFDS mode: the QP is not used: its plans stop
    or turn the UAV at will, which the flow field cannot do (it cannot stop the UAV; its slowest realised speed is
    about 5% of the field's), and flow-field parameters cannot be solved for from a velocity. Instead the proposal
    and the 125 points of the :data:`UAV_GRID` parameter grid are each held for ``N`` steps and flown through the
    env's own transition against the predicted obstacle (:meth:`rollout_clearance`, vectorised): the proposal is
    applied unchanged if its smallest predicted clearance exceeds ``margin``; else the grid point nearest the
    proposal (in parameters) whose clearance exceeds it; else, flagged ``uncertified``, the grid point of the
    largest smallest clearance (ties: the nearest), or the proposal itself when none beats it. On the scripted
    proposals of ``docs/guide/safety_filter.md`` this leaves no collision where the earlier rule (the grid point
    nearest the QP's safe velocity, else fleeing along its keep-out normal) made some flights worse than no filter.
    The rollouts fly at the speed scale (``v0`` and ``v_max`` times :attr:`speed`) that explains the last observed
    displacement among 0.05, 0.1, ..., 2 (kept while it does; 1 on the nominal env; reset each episode): under
    classical-vs-learned's "gain x0.5" the nominal rollouts overestimate how fast the UAV gets away. A certificate
    only as good as the prediction and the held-parameter rollouts (no terminal set here either).

    Parameters
    ----------
    config : UAVConfig
        The env's configuration (cylinder obstacle).
    horizon : int, default :data:`UAV_HORIZON`
        Filter horizon N.
    margin : float, default :data:`UAV_MARGIN`
        Clearance added to ``R`` (m); in IFDS mode, the predicted clearance a rollout must exceed.
    solver : {"daqp", "osqp", "casadi"}, default "daqp"
        Backend.
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Attributes
    ----------
    filter : linear_mpc.SafetyFilter
        The QP (2 states, 2 inputs, 11 rows per stage; velocity mode).
    failures : int
        Steps where the QP failed and no backup plan was left (the proposal applied, flagged uncertified).
    last : FilterResult or None
        The last step's QP outcome (velocity mode; None in IFDS mode).
    speed : float
        IFDS mode: the estimated speed scale of the flow field (1 until an observed step says otherwise).
    """

    def __init__(self, config: Any, *, horizon: int = UAV_HORIZON, margin: float = UAV_MARGIN, solver: str = "daqp",
                 **kwargs: Any) -> None:
        from linear_mpc import SafetyFilter
        from mpc_bridge.checks import check_positive
        from mpc_bridge.envs.uav_config import UAVConfig

        reject_unknown("UAVKeepOutFilter", kwargs)
        if not isinstance(config, UAVConfig):
            raise ValueError(f"config must be a UAVConfig, got {type(config).__name__}")
        if config.obstacle_shape != "cylinder":
            raise ValueError(f"the UAV safety filter keeps a cylinder obstacle (horizontal clearance), got "
                             f"obstacle_shape={config.obstacle_shape!r}")
        check_choice("solver", solver, SOLVERS)
        N = int(check_positive("horizon", horizon, integer=True))
        self.margin = float(check_positive("margin", margin, strict=False))
        c = self.config = config
        self.N, self.dt, self.v_max = N, c.dt, c.v_max
        self.radius = c.collision_radius + self.margin
        self.ifds = c.action_mode == "ifds"
        self._alpha = math.radians(c.max_yaw_change_deg)
        self._lim = {"max_yaw_change": self._alpha, "max_climb_change": math.radians(c.max_climb_change_deg),
                     "max_climb": math.radians(c.max_climb_deg), "min_factor": c.min_turn_speed_factor}
        half = _POLY_SIDES // 2
        ang = np.arange(half) * math.pi / half
        self._poly = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        p = 1 + half + 2
        self._C = np.zeros((N + 1, p, 2))
        self._D = np.zeros((N, p, 2))
        self._lb = np.full((N + 1, p), -np.inf)
        self._ub = np.full((N + 1, p), np.inf)
        self._D[:, 1 : 1 + half] = _HARD * self._poly
        vh = c.v_max * math.cos(math.pi / _POLY_SIDES)  # inscribed: a planned speed the env never clips
        self._lb[1:N, 1 : 1 + half], self._ub[1:N, 1 : 1 + half] = -_HARD * vh, _HARD * vh
        self._w = 1 + half  # first wedge row
        self.filter = SafetyFilter((np.eye(2), c.dt * np.eye(2)), N, u_min=-c.v_max, u_max=c.v_max,
                                   terminal_set=None, solver=solver, fallback="backup",
                                   constraints=(self._C, self._D, self._lb, self._ub), soft_constraints=True,
                                   slack_weights=(1e4, 1e3))
        self._pm, self._ph = 0.5 * (c.param_low + c.param_high), 0.5 * (c.param_high - c.param_low)
        if self.ifds:
            g = np.array(UAV_GRID)
            self._grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
        self.failures = 0
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the stored plan, the heading and the obstacle's last velocity (a new episode).

        Parameters
        ----------
        seed : int, optional
            Ignored (the filter is deterministic).
        """
        self.filter.reset()
        self._prev_p: np.ndarray | None = None
        self._ref: tuple[float, float] | None = None
        self._prev_vo: np.ndarray | None = None
        self._plan: np.ndarray | None = None
        self.last: Any = None
        self.speed = 1.0
        self._last_step: tuple | None = None

    # -- the env's own transition -----------------------------------------------------------------
    def _request(self, action: np.ndarray, q: np.ndarray, o: np.ndarray, v: np.ndarray) -> tuple[float, ...]:
        from mpc_bridge.envs.uav_flow import clip_speed, ifds_velocity

        a = np.clip(np.asarray(action, dtype=float).reshape(3), -1.0, 1.0)
        c = self.config
        if self.ifds:
            return ifds_velocity(tuple(q), tuple(c.goal), tuple(o), tuple(v), *self._flow_params(a),
                                 radius=c.collision_radius, v0=c.v0, v_max=c.v_max, flow_lambda=c.flow_lambda,
                                 sphere=False)
        return clip_speed(a[0] * c.v_max, a[1] * c.v_max, a[2] * c.v_max, c.v_max)

    def _flow_params(self, actions: Any) -> np.ndarray:
        """Flow-field parameters ``(rho0, sigma0, theta)`` of actions in [-1, 1] (clipped), as the env maps them."""
        return self._pm + self._ph * np.clip(np.asarray(actions, dtype=float), -1.0, 1.0)

    def _fly(self, Q: np.ndarray, o: np.ndarray, vo: np.ndarray, params: np.ndarray, ref: np.ndarray,
             has: np.ndarray, scale: Any) -> np.ndarray:
        """One env step's displacements of ``M`` UAVs at ``Q`` flying ``params`` (the flow field at speed ``scale``,
        then the kinematic limits from the references ``ref`` where ``has``; no altitude clip)."""
        c = self.config
        goal = np.asarray(c.goal, dtype=float)
        u = ifds_velocities(Q, goal, o, vo, params, radius=c.collision_radius, v0=scale * c.v0,
                            v_max=scale * c.v_max, flow_lambda=c.flow_lambda)
        bearing = np.arctan2(goal[1] - Q[:, 1], goal[0] - Q[:, 0])
        return limit_displacements(self.dt * u, ref, has, bearing, **self._lim)

    def realised(self, action: Any, q: np.ndarray, o: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The velocity ``(3,)`` the env realises for ``action`` now (commanded velocity, then kinematic limits).

        Parameters
        ----------
        action : array_like, shape (3,)
            The action.
        q, o, v : numpy.ndarray
            UAV position, obstacle centre and velocity (3-D), as observed.

        Returns
        -------
        numpy.ndarray
            Displacement / dt (before the altitude clip).
        """
        from mpc_bridge.envs.uav_flow import limit_displacement

        u = self._request(action, q, o, v)
        g = self.config.goal
        bearing = math.atan2(g[1] - q[1], g[0] - q[0])
        dt = self.dt
        d = limit_displacement((dt * u[0], dt * u[1], dt * u[2]), self._ref, bearing, **self._lim)
        return np.array(d) / dt

    # -- the problem's rows ------------------------------------------------------------------------
    def _turn_rate(self, v: np.ndarray) -> float:
        """The obstacle's turn rate (rad/s) from its last two observed velocities (0: straight or unknown)."""
        w = 0.0
        prev = self._prev_vo
        sp, sn = (0.0 if prev is None else math.hypot(prev[0], prev[1])), math.hypot(v[0], v[1])
        if prev is not None and sp > 1e-9 and sn > 1e-9 and abs(sp - sn) < 0.05 * sn:
            w = math.atan2(prev[0] * v[1] - prev[1] * v[0], prev[0] * v[0] + prev[1] * v[1]) / self.dt
            w = 0.0 if abs(w) > _MAX_TURN_RATE else w
        return w

    def _obstacle_path(self, o: np.ndarray, v: np.ndarray, w: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Predicted horizontal centres and velocities ``(steps+1, 2)`` at ``t + k dt``, turn rate ``w``."""
        s = self.dt * np.arange(steps + 1)
        if abs(w) < 1e-9:
            return o[:2] + s[:, None] * v[None, :2], np.repeat(v[None, :2], steps + 1, axis=0)
        a, b = np.sin(w * s) / w, (1.0 - np.cos(w * s)) / w
        cs, sn = np.cos(w * s), np.sin(w * s)
        return (o[:2] + np.stack([a * v[0] - b * v[1], b * v[0] + a * v[1]], axis=1),
                np.stack([cs * v[0] - sn * v[1], sn * v[0] + cs * v[1]], axis=1))

    def rollout_clearance(self, actions: Any, q: np.ndarray, o: np.ndarray, v: np.ndarray,
                          steps: int | None = None, turn_rate: float | None = None) -> np.ndarray:
        """IFDS mode: the smallest predicted clearance of each action held for ``steps`` steps.

        Each action (flow-field parameters) is flown through the env's own transition (the flow field at the
        estimated :attr:`speed` scale, then the kinematic limits from the current heading reference, then the
        altitude clip) against the predicted obstacle (constant turn rate, as the QP's rows); the clearance is the
        horizontal distance to the obstacle's axis minus ``R`` (the env's collision test: negative is a
        collision) after each step.

        Parameters
        ----------
        actions : array_like, shape (M, 3)
            Actions in [-1, 1] (clipped).
        q, o, v : numpy.ndarray
            UAV position, obstacle centre and velocity (3-D), as observed.
        steps : int, optional
            Rollout length; by default the filter's horizon ``N``.
        turn_rate : float, optional
            The obstacle's turn rate (rad/s); by default estimated from the filter's last observed obstacle
            velocity and ``v`` (as :meth:`filter_action` does before it stores ``v``).

        Returns
        -------
        numpy.ndarray, shape (M,)
            The minimum over the steps of the predicted clearance (m).
        """
        if not self.ifds:
            raise ValueError("rollout_clearance flies flow-field parameters: it needs action_mode='ifds'")
        c = self.config
        H = int(self.N if steps is None else steps)
        params = self._flow_params(np.asarray(actions, dtype=float).reshape(-1, 3))
        w = self._turn_rate(v) if turn_rate is None else float(turn_rate)
        cen, vel = self._obstacle_path(o, v, w, H)
        M = len(params)
        Q = np.repeat(np.asarray(q, dtype=float).reshape(1, 3), M, axis=0)
        ref = np.repeat(np.array([self._ref if self._ref is not None else (0.0, 0.0)], dtype=float), M, axis=0)
        has = np.full(M, self._ref is not None)
        zo = float(o[2])
        R = c.collision_radius
        clear = np.full(M, np.inf)
        for k in range(H):
            d = self._fly(Q, np.array([cen[k, 0], cen[k, 1], zo]), np.array([vel[k, 0], vel[k, 1], 0.0]), params,
                          ref, has, self.speed)
            d[:, 2] = np.clip(Q[:, 2] + d[:, 2], c.z_min, c.z_max) - Q[:, 2]
            Q = Q + d
            hh = np.hypot(d[:, 0], d[:, 1])
            moved = hh > 1e-12
            ref[moved] = np.stack([np.arctan2(d[:, 1], d[:, 0]), np.arctan2(d[:, 2], hh)], axis=1)[moved]
            has |= moved
            clear = np.minimum(clear, np.hypot(Q[:, 0] - cen[k + 1, 0], Q[:, 1] - cen[k + 1, 1]) - R)
        return clear

    def _rows(self, p: np.ndarray, r: np.ndarray, centres: np.ndarray, climb: float, hold: bool = False) -> tuple:
        from linear_mpc.safety import keepout_halfspaces

        N, dt = self.N, self.dt
        if hold:  # every stage at the measured position: the half-planes tangent toward the UAV, staying is in them
            pbar = np.repeat(p[None, :], N + 1, axis=0)
        elif self._plan is not None:  # the stored plan shifted by one step, from the measured position
            pbar = np.vstack([self._plan[1:], 2 * self._plan[-1:] - self._plan[-2:-1]])
            pbar = pbar + (p - pbar[0])
        else:
            pbar = p + dt * np.arange(N + 1)[:, None] * r[None, :]
        away = np.array([-r[1], r[0]]) if np.hypot(r[0], r[1]) > 1e-12 else None
        n, b = keepout_halfspaces(pbar, centres, self.radius, away=away)
        C, lb, ub, w = self._C, self._lb, self._ub, self._w
        C[1:, 0] = n[1:]
        lb[1:, 0] = b[1:]  # stage 0 is the measurement
        half = _POLY_SIDES // 2
        v0 = self.v_max * math.cos(climb)  # 3-D speed within v_max at the kept climb angle
        lb[0, 1 : 1 + half], ub[0, 1 : 1 + half] = -_HARD * v0, _HARD * v0
        D = self._D
        if self._ref is None:  # the first step: no yaw limit
            D[:, w:] = 0.0
            lb[:N, w:] = -np.inf
        else:
            psi = self._ref[0]
            for k in range(N):
                al = min(self._alpha * (k + 1), _WEDGE_CAP)
                D[k, w] = (-_HARD * math.sin(psi - al), _HARD * math.cos(psi - al))
                D[k, w + 1] = (_HARD * math.sin(psi + al), -_HARD * math.cos(psi + al))
            lb[:N, w:] = 0.0
        return (C, D, lb, ub)

    def _certified(self, res: Any, rows: tuple) -> bool:
        """Whether the plan meets the keep-out rows without slack (to 1e-6 m)."""
        C, _, lb, _ = rows
        x = res.x
        if not np.all(np.isfinite(x)):
            return False
        return bool(np.all(np.einsum("kj,kj->k", C[1:, 0], x[1:]) - lb[1:, 0] >= -1e-6))

    def _applied_velocity_action(self, u: np.ndarray, climb: float) -> np.ndarray:
        """The velocity-mode action that realises the horizontal velocity ``u`` at climb angle ``climb``."""
        if self._ref is not None:  # project onto the yaw cone (the QP's rows are soft)
            psi = self._ref[0]
            ang = math.atan2(u[1], u[0])
            d = (ang - psi + math.pi) % (2 * math.pi) - math.pi
            if abs(d) > self._alpha:
                e = psi + math.copysign(self._alpha, d)
                e = np.array([math.cos(e), math.sin(e)])
                u = max(0.0, float(e @ u)) * e
        cap = self.v_max * math.cos(climb)
        s = float(np.hypot(u[0], u[1]))
        if s > cap:
            u = u * (cap / s)
            s = cap
        vz = s * math.tan(climb)
        return np.clip(np.array([u[0], u[1], vz]) / self.v_max, -1.0, 1.0)

    def _climb_range(self) -> tuple[float, float]:
        cap = self._lim["max_climb"]
        if self._ref is None:
            return -cap, cap
        dc = self._lim["max_climb_change"]
        return max(-cap, self._ref[1] - dc), min(cap, self._ref[1] + dc)

    # -- the hook ----------------------------------------------------------------------------------
    def filter_action(self, obs: Any, action: Any) -> FilteredAction:
        """The action to apply for the proposed ``action`` at observation ``obs``.

        Parameters
        ----------
        obs : array_like
            The env's observation (9-D or 12-D).
        action : array_like, shape (3,)
            The proposal.

        Returns
        -------
        FilteredAction
            ``(action, intervened, uncertified)``.
        """
        from linear_mpc.errors import MPCError
        from mpc_bridge.envs.uav import positions_from_obs

        q, o, v = positions_from_obs(np.asarray(obs, dtype=float), self.config)
        if self._prev_p is not None:  # the env's heading reference: the last actual displacement with a horizontal part
            d = q - self._prev_p
            h = math.hypot(d[0], d[1])
            if h > 1e-12:
                self._ref = (math.atan2(d[1], d[0]), math.atan2(d[2], h))
        self._prev_p = q
        w = self._turn_rate(v)
        self._prev_vo = v
        if self.ifds:  # the flow field cannot realise the QP's plans (it cannot stop): choose by rollouts
            self._estimate_speed(q)
            out = self._rollout_choice(action, q, o, v, w)
            self._last_step = (q, o, v, self._ref, np.asarray(out.action, dtype=float).reshape(3))
            return out
        centres = self._obstacle_path(o, v, w, self.N)[0]  # the obstacle's predicted centres at t + k dt
        prop = np.asarray(action, dtype=float).reshape(3)
        r = self.realised(prop, q, o, v)
        lo, hi = self._climb_range()
        h = math.hypot(r[0], r[1])
        climb = min(max(math.atan2(r[2], h) if h > 1e-12 else 0.0, lo), hi)
        rows = self._rows(q[:2], r[:2], centres, climb)
        p2 = q[:2].copy()
        try:
            saved = {a: getattr(self.filter, a) for a in _FILTER_ATTRS}
            res = self.filter.filter(p2, r[:2], constraints=rows)
            if not (res.status == "optimal" and self._certified(res, rows)) and self._plan is not None:
                # the stored plan leads nowhere safe (its half-planes need a slack): linearise at the UAV instead
                for a, val in saved.items():
                    setattr(self.filter, a, val)
                rows = self._rows(q[:2], r[:2], centres, climb, hold=True)
                res = self.filter.filter(p2, r[:2], constraints=rows)
        except MPCError:
            self.failures += 1
            self._plan = None
            return FilteredAction(action, False, True)
        self._plan = _finite_plan(res)
        self.last = res
        ok = res.status == "optimal" and self._certified(res, rows)
        if not res.intervened:
            return FilteredAction(action, False, not ok)
        return FilteredAction(self._applied_velocity_action(res.u, climb).astype(np.float32), True, not ok)

    def _rollout_choice(self, action: Any, q: np.ndarray, o: np.ndarray, v: np.ndarray,
                        w: float) -> FilteredAction:
        """IFDS mode: the proposal if its rollout stays clear, else the nearest clear grid point, else the clearest."""
        prop = np.clip(np.asarray(action, dtype=float).reshape(3), -1.0, 1.0)
        clear = self.rollout_clearance(np.vstack([self._grid, prop[None, :]]), q, o, v, turn_rate=w)
        cp, cg = clear[-1], clear[:-1]
        self.last = None
        if cp > self.margin:
            return FilteredAction(action, False, False)
        dist = np.linalg.norm(self._grid - prop, axis=1)
        ok = cg > self.margin
        if ok.any():
            j = int(np.argmin(np.where(ok, dist, np.inf)))
            return FilteredAction(self._grid[j].astype(np.float32), True, False)
        j = int(np.lexsort((dist, -cg))[0])  # none stays clear: the largest minimum clearance, then the nearest
        if cg[j] <= cp:
            return FilteredAction(action, False, True)
        return FilteredAction(self._grid[j].astype(np.float32), True, True)

    def _estimate_speed(self, q: np.ndarray) -> None:
        """IFDS mode: the speed scale (``v0`` and ``v_max`` times it) that explains the last observed displacement."""
        if self._last_step is None:
            return
        q0, o0, w0, ref0, a0 = self._last_step  # the last step's UAV, obstacle centre and velocity, heading, action
        g = _SPEEDS
        M = len(g)
        params = np.repeat(self._flow_params(a0).reshape(1, 3), M, axis=0)
        ref = np.repeat(np.array([ref0 if ref0 is not None else (0.0, 0.0)], dtype=float), M, axis=0)
        d = self._fly(np.repeat(q0.reshape(1, 3), M, axis=0), o0, w0, params, ref, np.full(M, ref0 is not None), g)
        err = np.hypot(d[:, 0] - (q[0] - q0[0]), d[:, 1] - (q[1] - q0[1]))
        fit = err < 1e-6  # the scales that explain the step: keep the current one if it does, else the nearest
        if fit.any() and not fit[np.argmin(np.abs(g - self.speed))]:
            self.speed = float(g[fit][np.argmin(np.abs(g[fit] - self.speed))])
