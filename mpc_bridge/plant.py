"""The declaration of a plant: everything a classical controller, an identifier or a report needs to know about a
system, stated once (SPEC 12).

A :class:`Plant` holds the dynamics written once (one array-agnostic ``step(x, u, params)``: numpy for a state
``(n,)``, CasADi symbols for NMPC), and everything else is derived from it:

- the numpy step and the CasADi function of NMPC (:meth:`Plant.numpy_step`, :meth:`Plant.casadi_step`; a
  ``step`` that CasADi cannot trace leaves the plant without NMPC, and :meth:`Plant.casadi_error` says why);
- the linearisation at the stated equilibrium (:meth:`Plant.linearize`: CasADi's automatic differentiation, or
  central differences when the step cannot be traced);
- the model in observation coordinates (:meth:`Plant.obs_model`: ``state_to_obs . step . obs_to_state`` unless
  the plant states it directly) and its cost (:meth:`Plant.obs_cost`) for plants planned in those coordinates
  (a swing-up, where an angle's ``(cos, sin)`` embedding makes the cost smooth and periodic);
- the input each action applies (:meth:`Plant.input_of_action`), for discrete actions from ``action_inputs``;
- the parameters a mismatch scales (:meth:`Plant.scaled_params`, unknown names refused with the declared ones);
- the dimension checks against an env's spaces (:meth:`Plant.check_spaces`, run when the env is registered).

An env declares its plant in its :class:`mpc_bridge.envs.EnvSpec` (``plant=``); the built-in envs declare theirs
beside their dynamics (``mpc_bridge.dynamics.cartpole.PLANT``, ...) and :func:`mpc_bridge.envs.from_control`
builds one from a python-control system. What a declaration supports (true-model MPC needs a model, NMPC a
traceable one, LinearMPC on a discrete-action env needs ``action_inputs``) is :meth:`Plant.support`.

This module imports CasADi only when a CasADi function or a linearisation is asked for.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.checks import as_matrix, as_vector, check_choice, check_positive

__all__ = ["Plant", "PLAN_COORDINATES", "wrap_angles"]

PLAN_COORDINATES = ("state", "obs")
"""Where the nonlinear MPCs of a plant plan: on its state, or on its observation (an embedding of the state)."""

StepFn = Callable[[Any, Any, Mapping[str, float]], Any]
"""``step(x, u, params) -> x_next``: numpy ``(n,)``/``(m,)`` in, ``(n,)`` out; CasADi symbols in, symbols out."""


def wrap_angles(d: np.ndarray, index: Sequence[int]) -> np.ndarray:
    """A copy of ``d`` with the components ``index`` wrapped to ``[-pi, pi)`` (the change of a periodic state).

    Parameters
    ----------
    d : numpy.ndarray
        Differences of states, ``(..., n)``.
    index : sequence of int
        The periodic components.

    Returns
    -------
    numpy.ndarray
    """
    d = np.array(d, dtype=float)
    for i in index:
        d[..., i] = ((d[..., i] + np.pi) % (2 * np.pi)) - np.pi
    return d


def _vector_or_none(name: str, value: Any, size: int) -> np.ndarray | None:
    if value is None:
        return None
    v = np.asarray(value, dtype=float)
    v = np.full(size, float(v)) if v.ndim == 0 else v.reshape(-1)
    if v.shape != (size,) or np.any(np.isnan(v)):
        raise ValueError(f"{name} must be a scalar or {size} numbers (not NaN), got shape {np.shape(value)}")
    return v


def _column(value: Any) -> Any:
    """The output of a step traced with CasADi symbols as one CasADi column (object arrays of symbols included)."""
    import casadi as ca

    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        return ca.reshape(value, -1, 1)
    if isinstance(value, (list, tuple, np.ndarray)):
        return ca.vertcat(*[_column(v) for v in np.asarray(value, dtype=object).reshape(-1)])
    return ca.SX(value) if isinstance(value, (int, float, np.floating)) else value


@dataclasses.dataclass(frozen=True, eq=False)
class Plant:
    """The declaration of a plant (validated on construction; every other view of the system derives from it).

    Parameters
    ----------
    n, m : int
        State and input dimensions.
    step : callable
        ``step(x, u, params) -> x_next``, the exact discrete-time model (the env's own rule): numpy for a state
        ``(n,)`` and an input ``(m,)``; written with operations CasADi can trace (``casadi.sin`` or numpy ufuncs on
        symbols, indexing, arithmetic), it also gives the NMPC model and the exact linearisation.
    params : mapping of str to float, optional
        The physical parameters ``step`` reads (nominal values); a mismatch setting scales them by name.
    smooth_step : callable, optional
        The differentiable model the MPCs linearise and optimise, when the exact step clips or switches (Pendulum:
        the step without the speed clip); default ``step``.
    obs_to_state, state_to_obs : callable, optional
        The maps between the env's observation and the state (array-agnostic for CasADi planning in observation
        coordinates); default identity (the observation is the state).
    obs_step, smooth_obs_step : callable, optional
        The exact and the smooth model in observation coordinates, where written directly (Pendulum's rotation of
        ``(cos, sin)``); default derived: ``state_to_obs(step(obs_to_state(z), u))``.
    x_eq, u_eq : array_like, optional
        The equilibrium the linearisation is taken at (default zeros); checked: ``step(x_eq, u_eq) = x_eq``.
    G, E : array_like
        Stage cost ``x'Gx + u'Eu`` on the state's and input's deviations from ``x_ref`` / ``u_eq`` (``G`` PSD
        ``(n, n)``, ``E`` PD ``(m, m)``).
    x_ref : array_like, optional
        The state reference (default ``x_eq``).
    horizon : int, default 20
        Horizon of the linear MPCs.
    nonlinear_horizon, sl_horizon : int, optional
        Horizons of the NMPC and of the successive-linearisation MPC (default ``horizon``; ``sl_horizon`` defaults
        to ``nonlinear_horizon``).
    u_min, u_max : array_like, optional
        Input bounds (scalars broadcast; default unbounded), used by every controller.
    x_min, x_max : array_like, optional
        State bounds: constraints of every controller and the violations an env counts.
    safe_min, safe_max : array_like, optional
        State bounds a safety filter keeps and counts violations of, where they are not constraints of the
        controllers (default ``x_min`` / ``x_max``): e.g. the limits at which an env ends its episode (the
        CartPoles' track and angle).
    safe_tighten : float, default 1.0
        The fraction of the safe bounds (scaled toward the equilibrium) a safety filter on this plant's
        linearisation keeps: a margin for the linearisation's error on a nonlinear plant.
    polytope : tuple, optional
        ``(C, D, lb, ub)``: ``lb <= C x + D u <= ub``, a constraint of the linear MPCs.
    action_inputs : array_like, optional
        For a discrete action space: the input each action applies, ``(n_actions, m)`` (CartPole-v1:
        ``[[-10], [10]]``). Without it a discrete-action plant has no classical controller.
    action_scale : float or array_like, default 1.0
        For a continuous action space: the input an action applies is ``action_scale * action``.
    periodic : sequence of int, default ()
        Periodic (angle) states: their changes are wrapped, and planning in observation coordinates embeds them.
    plan_in : {"state", "obs"}, default "state"
        Coordinates of the nonlinear MPCs (``"obs"`` needs ``state_to_obs``).
    guesses : sequence of float, default ()
        Constant-input initial guesses of a multi-start nonlinear MPC (empty: one start from the solver's default).
    restart_every : int, optional
        A multi-start MPC re-runs its candidates every this many steps (``None``: only at an episode's start).
    sindy : mapping, optional
        Keyword arguments of :func:`linear_mpc.identification.fit_sindy` (``degree``, ``angles``, ``threshold``);
        default ``{"angles": periodic}``.
    noise_index : sequence of int, default ()
        The states process noise perturbs (the velocities).
    env_kwargs : mapping, optional
        Keyword arguments of the env that the classical controllers run on (the UAV's ``action_mode="velocity"``).
    episode_options : callable, optional
        ``episode_options(episodes) -> list of reset options or None``: fixed evaluation episodes (the UAV's
        scenarios); ``None``: the env's own resets.
    controllers : mapping of str to str, optional
        Controllers the generic ones cannot express, by label: ``"module:function"``, called as
        ``function(plant, env)`` (true model) or ``function(plant, env, model)`` (labels ending ``"(LS id.)"``:
        ``model`` the identified :class:`linear_mpc.identification.AffineModel`). The UAV's keep-out MPC.
    safety_monitor : str, optional
        ``"module:function"`` building this plant's safety monitor where the generic filter of state bounds
        cannot (``generic=False``): called as ``function(env_id, env_kwargs, *, filtered, horizon, solver,
        fallback, tighten, e_scale)`` and returning a :class:`mpc_bridge.action_filter.SafetyMonitor`. The UAV's
        keep-out filter (``studies.safety:uav_safety_monitor``). Empty: the generic one, from the bounds.
    generic : bool, default True
        Whether the generic controllers (LinearMPC, SL-MPC, NMPC, their identified twins) apply; ``False`` when
        only ``controllers`` make sense (the UAV, whose constraint is the moving obstacle).
    learner_preset : {"tuned", "paper"}, default "tuned"
        The presets of the learners the comparison trains.
    name : str, optional
        For messages.
    notes : str, optional
        What a user of the declaration must know.
    """

    n: int
    m: int
    step: StepFn
    G: Any
    E: Any
    params: Mapping[str, float] = dataclasses.field(default_factory=dict)
    smooth_step: StepFn | None = None
    obs_to_state: Callable[[Any], Any] | None = None
    state_to_obs: Callable[[Any], Any] | None = None
    obs_step: StepFn | None = None
    smooth_obs_step: StepFn | None = None
    x_eq: Any = None
    u_eq: Any = None
    x_ref: Any = None
    horizon: int = 20
    nonlinear_horizon: int | None = None
    sl_horizon: int | None = None
    u_min: Any = None
    u_max: Any = None
    x_min: Any = None
    x_max: Any = None
    safe_min: Any = None
    safe_max: Any = None
    safe_tighten: float = 1.0
    polytope: tuple[Any, Any, Any, Any] | None = None
    action_inputs: Any = None
    action_scale: Any = 1.0
    periodic: tuple[int, ...] = ()
    plan_in: str = "state"
    guesses: tuple[float, ...] = ()
    restart_every: int | None = None
    sindy: Mapping[str, Any] | None = None
    noise_index: tuple[int, ...] = ()
    env_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    episode_options: Callable[[int], Any] | None = None
    controllers: Mapping[str, str] = dataclasses.field(default_factory=dict)
    safety_monitor: str = ""
    generic: bool = True
    learner_preset: str = "tuned"
    name: str = ""
    notes: str = ""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        n = int(check_positive("n", self.n, integer=True))
        m = int(check_positive("m", self.m, integer=True))
        set_(self, "n", n)
        set_(self, "m", m)
        for fn in ("step", "smooth_step", "obs_to_state", "state_to_obs", "obs_step", "smooth_obs_step",
                   "episode_options"):
            v = getattr(self, fn)
            if v is not None and not callable(v):
                raise ValueError(f"{fn} of plant {self.name or '?'} must be callable, got {type(v).__name__}")
        if self.step is None:
            raise ValueError("step is required: step(x, u, params) -> x_next")
        params = {}
        for k, v in dict(self.params).items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v):
                raise ValueError(f"params[{k!r}] must be a finite number, got {v!r}")
            params[str(k)] = float(v)
        set_(self, "params", params)
        set_(self, "x_eq", np.zeros(n) if self.x_eq is None else as_vector("x_eq", self.x_eq, n))
        set_(self, "u_eq", np.zeros(m) if self.u_eq is None else as_vector("u_eq", self.u_eq, m))
        set_(self, "x_ref", self.x_eq.copy() if self.x_ref is None else as_vector("x_ref", self.x_ref, n))
        G = as_matrix("G", self.G, n, n)
        E = as_matrix("E", self.E, m, m)
        if not np.allclose(G, G.T) or np.linalg.eigvalsh((G + G.T) / 2).min() < -1e-9:
            raise ValueError(f"G must be symmetric positive semidefinite ({n}x{n})")
        if not np.allclose(E, E.T) or np.linalg.eigvalsh((E + E.T) / 2).min() <= 0:
            raise ValueError(f"E must be symmetric positive definite ({m}x{m})")
        set_(self, "G", G)
        set_(self, "E", E)
        check_positive("horizon", self.horizon, integer=True)
        set_(self, "nonlinear_horizon", int(check_positive("nonlinear_horizon", self.nonlinear_horizon or self.horizon,
                                                           integer=True)))
        set_(self, "sl_horizon", int(check_positive("sl_horizon", self.sl_horizon or self.nonlinear_horizon,
                                                    integer=True)))
        for a, b, size in (("u_min", "u_max", m), ("x_min", "x_max", n), ("safe_min", "safe_max", n)):
            lo, hi = _vector_or_none(a, getattr(self, a), size), _vector_or_none(b, getattr(self, b), size)
            if lo is not None and hi is not None and np.any(lo > hi):
                raise ValueError(f"{a} must not exceed {b}, got {lo} > {hi}")
            set_(self, a, lo)
            set_(self, b, hi)
        t = self.safe_tighten
        if isinstance(t, bool) or not isinstance(t, int | float | np.number) or not 0 < float(t) <= 1:
            raise ValueError(f"safe_tighten of plant {self.name or '?'} must be a fraction in (0, 1], got {t!r}")
        set_(self, "safe_tighten", float(t))
        if self.polytope is not None:
            if len(self.polytope) != 4:
                raise ValueError("polytope must be (C, D, lb, ub) with lb <= C x + D u <= ub")
            C = as_matrix("polytope C", self.polytope[0], None, n)
            D = as_matrix("polytope D", self.polytope[1], C.shape[0], m)
            lb = as_vector("polytope lb", self.polytope[2], C.shape[0], finite=False)
            ub = as_vector("polytope ub", self.polytope[3], C.shape[0], finite=False)
            set_(self, "polytope", (C, D, lb, ub))
        if self.action_inputs is not None:
            inputs = np.asarray(self.action_inputs, dtype=float)
            inputs = inputs.reshape(-1, 1) if inputs.ndim == 1 and m == 1 else inputs
            if inputs.ndim != 2 or inputs.shape[1] != m or inputs.shape[0] < 2 or not np.all(np.isfinite(inputs)):
                raise ValueError(f"action_inputs must be (n_actions >= 2, m={m}) finite inputs, got shape "
                                 f"{np.shape(self.action_inputs)}")
            set_(self, "action_inputs", inputs)
        scale = np.asarray(self.action_scale, dtype=float)
        scale = np.full(m, float(scale)) if scale.ndim == 0 else scale.reshape(-1)
        if scale.shape != (m,) or np.any(scale <= 0) or not np.all(np.isfinite(scale)):
            raise ValueError(f"action_scale must be a positive scalar or {m} positive numbers, got "
                             f"{self.action_scale!r}")
        set_(self, "action_scale", scale)
        for name in ("periodic", "noise_index"):
            idx = tuple(int(i) for i in getattr(self, name))
            if any(not 0 <= i < n for i in idx) or len(set(idx)) != len(idx):
                raise ValueError(f"{name} must be distinct state indices in [0, {n}), got {getattr(self, name)!r}")
            set_(self, name, idx)
        check_choice("plan_in", self.plan_in, PLAN_COORDINATES)
        if self.plan_in == "obs" and self.state_to_obs is None:
            raise ValueError("plan_in='obs' needs state_to_obs (the observation as a function of the state)")
        for i in self.periodic:
            if np.any(G[i, np.arange(n) != i] != 0):
                raise ValueError(f"G must be diagonal in the periodic state {i} (its weight goes on cos and sin)")
        g = np.asarray(self.guesses, dtype=float).reshape(-1)
        if self.guesses and (m != 1 or not np.all(np.isfinite(g))):
            raise ValueError("guesses are constant scalar inputs (single-input plants), got "
                             f"{self.guesses!r} for m={m}")
        set_(self, "guesses", tuple(float(v) for v in g))
        if self.restart_every is not None:
            check_positive("restart_every", self.restart_every, integer=True)
        if self.sindy is not None and not isinstance(self.sindy, Mapping):
            raise ValueError(f"sindy must be a mapping of fit_sindy keyword arguments, got {self.sindy!r}")
        for label, entry in dict(self.controllers).items():
            if not isinstance(entry, str) or entry.count(":") != 1:
                raise ValueError(f"controllers[{label!r}] must be a 'module:function' string, got {entry!r}")
        if not isinstance(self.safety_monitor, str) or (self.safety_monitor and self.safety_monitor.count(":") != 1):
            raise ValueError(f"safety_monitor of plant {self.name or '?'} must be a 'module:function' string or "
                             f"empty, got {self.safety_monitor!r}")
        check_choice("learner_preset", self.learner_preset, ("tuned", "paper"))
        x_next = self.numpy_step()(self.x_eq, self.u_eq)
        if x_next.shape != (n,):
            raise ValueError(f"step(x, u, params) must return {n} states for x of shape ({n},) and u of shape "
                             f"({m},), got shape {x_next.shape}")
        if not np.all(np.isfinite(x_next)):
            raise ValueError(f"step returned {x_next} (not finite) at the equilibrium x_eq={self.x_eq}, "
                             f"u_eq={self.u_eq}")
        if not np.allclose(x_next, self.x_eq, atol=1e-8, rtol=1e-8):
            raise ValueError(f"(x_eq, u_eq) = ({self.x_eq}, {self.u_eq}) is not an equilibrium: step gives {x_next}; "
                             "state the plant's equilibrium with x_eq= and u_eq=")

    # ------------------------------------------------------------------ the model, derived
    def scaled_params(self, factors: Mapping[str, float] | None = None) -> dict[str, float]:
        """The parameters with ``factors`` applied (``params[k] * factors[k]``).

        Parameters
        ----------
        factors : mapping, optional
            Positive multipliers by parameter name.

        Returns
        -------
        dict

        Raises
        ------
        ValueError
            For a name that is not a declared parameter (the message lists them) or a factor that is not positive.
        """
        out = dict(self.params)
        for k, v in dict(factors or {}).items():
            if k not in out:
                raise ValueError(f"unknown parameter {k!r} of plant {self.name or '?'}; declared: "
                                 f"{', '.join(sorted(out)) or 'none (this plant has no parameters to scale)'}")
            out[k] *= float(check_positive(f"factor of {k}", v))
        return out

    def numpy_step(self, params: Mapping[str, float] | None = None, *,
                   smooth: bool = False) -> Callable[..., np.ndarray]:
        """The step as a numpy function ``f(x, u) -> x_next`` (float64 ``(n,)``).

        Parameters
        ----------
        params : mapping, optional
            Parameters (default the nominal ones).
        smooth : bool, default False
            The smooth model instead of the exact one.

        Returns
        -------
        callable
        """
        fn = (self.smooth_step or self.step) if smooth else self.step
        p = dict(self.params if params is None else params)
        n, m = self.n, self.m

        def f(x: Any, u: Any) -> np.ndarray:
            out = fn(np.asarray(x, dtype=float).reshape(n), np.asarray(u, dtype=float).reshape(m), p)
            return np.asarray(out, dtype=float).reshape(-1)

        return f

    def _trace(self, fn: StepFn, nx: int, params: Mapping[str, float]) -> Any:
        import casadi as ca

        xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", self.m)
        with warnings.catch_warnings():  # numpy ufuncs on CasADi symbols work, with a FutureWarning of CasADi's
            warnings.simplefilter("ignore", FutureWarning)
            out = _column(fn(xs, us, dict(params)))
        if out.shape != (nx, 1):
            raise ValueError(f"traced with CasADi symbols, the step returned shape {out.shape}, expected ({nx}, 1)")
        return ca.Function("plant_step", [xs, us], [out], ["x", "u"], ["x_next"])

    def casadi_error(self) -> str | None:
        """Why the step cannot be traced by CasADi (no NMPC, numerical linearisation), or ``None`` if it can.

        Returns
        -------
        str or None
        """
        try:
            self._trace(self.smooth_step or self.step, self.n, self.params)
        except Exception as exc:  # any failure of the user's function on symbols means: no CasADi model
            return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".strip()
        return None

    def casadi_step(self, params: Mapping[str, float] | None = None, *, smooth: bool = True,
                    coordinates: str = "state") -> Any:
        """The model as a CasADi function ``F(x, u) -> x_next`` (what NMPC optimises over).

        Parameters
        ----------
        params : mapping, optional
            Parameters (default nominal).
        smooth : bool, default True
            The smooth model (default) or the exact step.
        coordinates : {"state", "obs"}, default "state"
            State or observation coordinates (:meth:`obs_model`).

        Returns
        -------
        casadi.Function

        Raises
        ------
        ValueError
            When the step cannot be traced (the reason of :meth:`casadi_error`).
        """
        check_choice("coordinates", coordinates, PLAN_COORDINATES)
        p = dict(self.params if params is None else params)
        try:
            if coordinates == "state":
                return self._trace((self.smooth_step or self.step) if smooth else self.step, self.n, p)
            return self._trace(self.obs_model(smooth=smooth), self.obs_dim(), p)
        except Exception as exc:
            raise ValueError(f"the dynamics of plant {self.name or '?'} cannot be traced by CasADi "
                             f"({type(exc).__name__}: {exc}); write step with casadi-traceable operations "
                             "(numpy ufuncs, casadi.sin, indexing, arithmetic; no if on the state)") from exc

    def linearize(self, x: Any = None, u: Any = None, params: Mapping[str, float] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``(A, B)`` of the smooth model at ``(x, u)`` (default the equilibrium).

        CasADi's automatic differentiation when the step can be traced, central differences (step ``1e-6``
        relative) otherwise.

        Parameters
        ----------
        x, u : array_like, optional
            Linearisation point (default ``x_eq``, ``u_eq``).
        params : mapping, optional
            Parameters (default nominal).

        Returns
        -------
        A : numpy.ndarray
            ``(n, n)``.
        B : numpy.ndarray
            ``(n, m)``.
        """
        x0 = self.x_eq if x is None else as_vector("x", x, self.n)
        u0 = self.u_eq if u is None else as_vector("u", u, self.m)
        if self.casadi_error() is None:
            import casadi as ca

            F = self.casadi_step(params)
            xs, us = ca.SX.sym("x", self.n), ca.SX.sym("u", self.m)
            J = ca.Function("J", [xs, us], [ca.jacobian(F(xs, us), xs), ca.jacobian(F(xs, us), us)])
            A, B = J(x0, u0)
            return np.array(A, dtype=float), np.array(B, dtype=float)
        f = self.numpy_step(params, smooth=True)
        A, B = np.zeros((self.n, self.n)), np.zeros((self.n, self.m))
        for M, base, other, is_x in ((A, x0, u0, True), (B, u0, x0, False)):
            for j in range(base.size):
                h = 1e-6 * max(1.0, abs(base[j]))
                e = np.zeros(base.size)
                e[j] = h
                hi = f(base + e, other) if is_x else f(other, base + e)
                lo = f(base - e, other) if is_x else f(other, base - e)
                M[:, j] = (hi - lo) / (2 * h)
        return A, B

    # ------------------------------------------------------------------ observation coordinates
    def to_state(self, obs: Any) -> np.ndarray:
        """The state of an observation (float64 ``(n,)``).

        Parameters
        ----------
        obs : array_like
            An env observation.

        Returns
        -------
        numpy.ndarray
        """
        x = obs if self.obs_to_state is None else self.obs_to_state(obs)
        return np.asarray(x, dtype=float).reshape(self.n)

    def obs_dim(self) -> int:
        """Dimension of the observation coordinates (``n`` when the observation is the state)."""
        if self.state_to_obs is None:
            return self.n
        return int(np.asarray(self.state_to_obs(self.x_eq)).reshape(-1).size)

    def obs_model(self, *, smooth: bool = True) -> StepFn:
        """The model in observation coordinates, ``f(z, u, params) -> z_next``.

        The declared ``smooth_obs_step`` / ``obs_step`` where given, else the composition
        ``state_to_obs(step(obs_to_state(z), u))``.

        Parameters
        ----------
        smooth : bool, default True
            The smooth model or the exact one.

        Returns
        -------
        callable
        """
        declared = (self.smooth_obs_step or self.obs_step) if smooth else self.obs_step
        if declared is not None:
            return declared
        inner = (self.smooth_step or self.step) if smooth else self.step
        if self.state_to_obs is None:
            return inner
        to_obs, to_state = self.state_to_obs, self.obs_to_state or (lambda z: z)
        return lambda z, u, p: _compose(to_obs, inner, to_state, z, u, p)

    def obs_ref(self) -> np.ndarray:
        """The state reference in observation coordinates (float64)."""
        if self.state_to_obs is None:
            return self.x_ref.copy()
        return np.asarray(self.state_to_obs(self.x_ref), dtype=float).reshape(-1)

    def obs_cost(self, P: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """The stage weight and a terminal weight in observation coordinates.

        A periodic state's weight goes on both ``cos`` and ``sin`` of its embedding (``w ((cos - 1)^2 + sin^2) =
        2 w (1 - cos theta)``, ``~ w theta^2`` near the reference); the terminal weight ``P`` of the state becomes
        ``J+' P J+`` with ``J`` the Jacobian of ``state_to_obs`` at the reference, so that near it the two agree.

        Parameters
        ----------
        P : numpy.ndarray, optional
            A terminal weight on the state ``(n, n)`` (e.g. the DARE solution of the linearisation).

        Returns
        -------
        G_obs : numpy.ndarray
        P_obs : numpy.ndarray or None
        """
        if self.state_to_obs is None:
            return self.G.copy(), None if P is None else np.asarray(P, dtype=float)
        import casadi as ca

        xs = ca.SX.sym("x", self.n)
        jac = ca.Function("J", [xs], [ca.jacobian(_column(self.state_to_obs(xs)), xs)])
        J = np.array(jac(self.x_ref), dtype=float)
        if np.linalg.matrix_rank(J) < self.n:
            raise ValueError("state_to_obs must have a full-rank Jacobian at x_ref (each state visible in the "
                             "observation) to plan in observation coordinates")
        pinv = np.linalg.solve(J.T @ J, J.T)
        G_np = self.G.copy()
        G_np[list(self.periodic), :] = 0.0
        G_np[:, list(self.periodic)] = 0.0
        G_obs = pinv.T @ G_np @ pinv
        for i in self.periodic:  # the rows of the angle's embedding: those that move with it at x_ref or 90 deg on
            quarter = self.x_ref.copy()
            quarter[i] += np.pi / 2
            rows = np.flatnonzero((J[:, i] != 0) | (np.array(jac(quarter), dtype=float)[:, i] != 0))
            G_obs[rows, rows] = self.G[i, i]
        P_obs = None
        if P is not None:
            P_obs = pinv.T @ np.asarray(P, dtype=float) @ pinv
        return G_obs, P_obs

    # ------------------------------------------------------------------ actions and inputs
    def input_of_action(self, action: Any, space: Any = None) -> np.ndarray:
        """The input an env action applies (discrete: ``action_inputs[action]``; continuous:
        ``action_scale * clip(action, low, high)``).

        Parameters
        ----------
        action : int or array_like
            The env action.
        space : gymnasium.spaces.Box, optional
            The continuous action space (its bounds clip the action as the env does).

        Returns
        -------
        numpy.ndarray
            ``(m,)``.
        """
        if self.action_inputs is not None and np.ndim(action) == 0 and float(action) == int(action):
            return self.action_inputs[int(action)].copy()
        a = np.asarray(action, dtype=float).reshape(self.m)
        if space is not None and hasattr(space, "low"):
            a = np.clip(a, space.low.astype(float), space.high.astype(float))
        return self.action_scale * a

    def support(self, discrete: bool) -> dict[str, str | None]:
        """What the declaration supports, by capability: ``None`` if supported, else the reason.

        Parameters
        ----------
        discrete : bool
            Whether the env's action space is discrete.

        Returns
        -------
        dict
            Keys ``"linear"`` (LinearMPC and least squares), ``"nonlinear"`` (SL-MPC, NMPC, SINDy NMPC).
        """
        linear: str | None = None
        if not self.generic:
            linear = "the declaration leaves the generic controllers out (generic=False): " + (
                self.notes or "only its own controllers apply")
        elif discrete and self.action_inputs is None:
            linear = "discrete actions without their inputs (declare action_inputs=)"
        nonlinear = linear
        if nonlinear is None:
            err = self.casadi_error()
            if err is not None:
                nonlinear = f"the dynamics cannot be traced by CasADi ({err})"
        return {"linear": linear, "nonlinear": nonlinear}

    def check_spaces(self, observation_space: Any, action_space: Any, where: str = "") -> None:
        """Refuse a declaration whose dimensions disagree with an env's spaces.

        Parameters
        ----------
        observation_space, action_space : gymnasium.spaces.Space
            The env's spaces.
        where : str, optional
            The env id, for the message.

        Raises
        ------
        ValueError
            Naming the argument and both shapes.
        """
        tag = f" of {where}" if where else ""
        sample = np.zeros(observation_space.shape, dtype=float)
        if self.obs_to_state is None and observation_space.shape != (self.n,):
            raise ValueError(f"plant n={self.n} disagrees with the observation space{tag} of shape "
                             f"{observation_space.shape}; declare obs_to_state= or fix n")
        try:
            x = np.asarray(self.obs_to_state(sample) if self.obs_to_state else sample, dtype=float).reshape(-1)
        except Exception as exc:
            raise ValueError(f"obs_to_state fails on an observation{tag} of shape {observation_space.shape}: "
                             f"{exc}") from exc
        if x.shape != (self.n,):
            raise ValueError(f"obs_to_state maps an observation{tag} of shape {observation_space.shape} to shape "
                             f"{x.shape}, but the plant has n={self.n} states")
        if isinstance(action_space, gym.spaces.Discrete):
            k = int(action_space.n)
            if self.action_inputs is not None and self.action_inputs.shape[0] != k:
                raise ValueError(f"action_inputs has {self.action_inputs.shape[0]} rows but the action space{tag} "
                                 f"has {k} actions")
        elif self.action_inputs is None and tuple(action_space.shape) != (self.m,):
            raise ValueError(f"plant m={self.m} disagrees with the action space{tag} of shape {action_space.shape}")


def _is_symbolic(z: Any) -> bool:
    return type(z).__module__.startswith("casadi")


def _as_state(x: Any, like: Any) -> Any:
    return _column(x) if _is_symbolic(like) else x


def _compose(to_obs: Callable, inner: StepFn, to_state: Callable, z: Any, u: Any, p: Mapping[str, float]) -> Any:
    x = _as_state(to_state(z), z)
    x_next = _as_state(inner(x, u, p), z)
    return _as_state(to_obs(x_next), z)
