"""A gymnasium env and its plant declaration from a python-control system (SPEC 12): :func:`from_control`.

The system is the env's known model: a ``control.StateSpace`` (continuous, made discrete by zero-order hold at
``dt``; or discrete) or a ``control.NonlinearIOSystem`` (continuous-time ``updfcn(t, x, u, params)`` integrated at
``dt`` by a fixed-step integrator, RK4 by default; or discrete-time). The observation is the state, the reward
``-(x'Gx + u'Eu)`` of the state before the step and the applied (clipped) input, as
``mpc_bridge/LinearQuadratic-v0``; episodes start uniformly in ``[x0_low, x0_high]`` and truncate at ``max_steps``;
``x_min`` / ``x_max`` are stated constraints, counted as violations (never clipped). ``params`` are what a
mismatch setting scales.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.checks import as_matrix, as_vector, check_choice, check_positive, reject_unknown
from mpc_bridge.plant import Plant, _column

__all__ = ["from_control", "ControlSystemEnv", "INTEGRATORS"]

INTEGRATORS = ("rk4", "euler")
"""Fixed-step integrators of a continuous-time ``NonlinearIOSystem``."""


def _symbolic(v: Any) -> bool:
    return type(v).__module__.startswith("casadi")


def _vector(v: Any, like: Any, n: int) -> Any:
    return _column(v) if _symbolic(like) else np.asarray(v, dtype=float).reshape(n)


def _linear_step(A: np.ndarray, B: np.ndarray) -> Any:
    def step(x: Any, u: Any, p: Mapping[str, float]) -> Any:
        if _symbolic(x) or _symbolic(u):
            import casadi as ca

            return ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)
        return A @ np.asarray(x, dtype=float) + B @ np.asarray(u, dtype=float)

    return step


class _Integrated:
    """``x_{k+1}`` of ``dx/dt = f(t, x, u, params)`` by ``substeps`` fixed steps of RK4 or Euler over ``dt``
    (picklable: a class, not a closure, so spawn workers can rebuild it)."""

    def __init__(self, f: Any, n: int, dt: float, integrator: str, substeps: int) -> None:
        self.f, self.n, self.h, self.integrator, self.substeps = f, n, dt / substeps, integrator, substeps

    def __call__(self, x: Any, u: Any, p: Mapping[str, float]) -> Any:
        f, n, h = self.f, self.n, self.h
        x = _vector(x, x, n)

        def rhs(z: Any) -> Any:
            return _vector(f(0.0, z, u, dict(p)), z, n)

        for _ in range(self.substeps):
            if self.integrator == "euler":
                x = x + h * rhs(x)
                continue
            k1 = rhs(x)
            k2 = rhs(x + 0.5 * h * k1)
            k3 = rhs(x + 0.5 * h * k2)
            k4 = rhs(x + h * k3)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x


class _Discrete:
    """``x_{k+1} = updfcn(t, x, u, params)`` of a discrete-time system."""

    def __init__(self, f: Any, n: int) -> None:
        self.f, self.n = f, n

    def __call__(self, x: Any, u: Any, p: Mapping[str, float]) -> Any:
        return _vector(self.f(0.0, x, u, dict(p)), x, self.n)


class ControlSystemEnv(gym.Env):
    """The env of a plant declared by :func:`from_control`: observation the state, reward ``-(x'Gx + u'Eu)``.

    Parameters
    ----------
    plant : Plant
        The declaration (its ``step`` and ``params`` are the plant's physics).
    x0_low, x0_high : numpy.ndarray
        Initial-state box (uniform).
    max_steps : int
        Truncation.
    env_id : str
        For messages.
    render_mode : None
        No rendering.

    Attributes
    ----------
    state : numpy.ndarray
        The current state (what process noise perturbs).
    params : dict
        The physical parameters the step reads (a mismatch setting scales them).
    """

    metadata = {"render_modes": []}

    def __init__(self, plant: Plant, x0_low: np.ndarray, x0_high: np.ndarray, max_steps: int, env_id: str,
                 render_mode: None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.plant, self.env_id = plant, env_id
        self.params = dict(plant.params)
        self.x0_low, self.x0_high = np.asarray(x0_low, dtype=float), np.asarray(x0_high, dtype=float)
        self.max_steps = int(max_steps)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(plant.n,), dtype=np.float64)
        self.action_space = gym.spaces.Box(plant.u_min, plant.u_max, shape=(plant.m,), dtype=np.float64)
        self.state = np.zeros(plant.n)
        self._k = 0

    def _get_obs(self) -> np.ndarray:
        return np.array(self.state, dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start uniformly in ``[x0_low, x0_high]`` (or at ``options["x0"]``)."""
        super().reset(seed=seed)
        if options and "x0" in options:
            self.state = as_vector("options['x0']", options["x0"], self.plant.n)
        else:
            self.state = self.np_random.uniform(self.x0_low, self.x0_high)
        self._k = 0
        return self._get_obs(), {"violation": self._violation()}

    def _violation(self) -> int:
        p, x = self.plant, self.state
        low = p.x_min is not None and bool(np.any(x < p.x_min))
        high = p.x_max is not None and bool(np.any(x > p.x_max))
        return int(low or high)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply the clipped input, step the plant, count a violation of the state bounds."""
        u = np.clip(np.asarray(action, dtype=float).reshape(self.plant.m), self.plant.u_min, self.plant.u_max)
        x = self.state
        reward = -float(x @ self.plant.G @ x + u @ self.plant.E @ u)
        x_next = np.asarray(self.plant.step(x, u, self.params), dtype=float).reshape(self.plant.n)
        if not np.all(np.isfinite(x_next)):
            raise ValueError(f"{self.env_id}: the dynamics returned a non-finite state {x_next} at step {self._k} "
                             f"from x={x}, u={u} (params {self.params})")
        self.state = x_next
        self._k += 1
        return self._get_obs(), reward, False, self._k >= self.max_steps, {"violation": self._violation()}


def _violations(obs: Any, info: Mapping[str, Any]) -> int:
    return int(info.get("violation", 0))


def _scale(env: gym.Env, factors: Mapping[str, float]) -> gym.Env:
    base = env.unwrapped
    base.params = {k: v * float(factors.get(k, 1.0)) for k, v in base.params.items()}
    return env


def _never(env: Any = None) -> Any:
    from mpc_bridge.envs.registry import never

    return never


def from_control(sys: Any, *, id: str, G: Any, E: Any, u_min: Any, u_max: Any, x0_low: Any, x0_high: Any,
                 max_steps: int, dt: float | None = None, x_min: Any = None, x_max: Any = None,
                 params: Mapping[str, float] | None = None, integrator: str = "rk4", substeps: int = 1,
                 x_eq: Any = None, u_eq: Any = None, x_ref: Any = None, horizon: int = 20,
                 sindy: Mapping[str, Any] | None = None, replace: bool = False, **kwargs: Any) -> str:
    """Register a gymnasium env (and its plant declaration) for a python-control system; returns ``id``.

    Parameters
    ----------
    sys : control.StateSpace or control.NonlinearIOSystem
        The plant: continuous-time (discretised at ``dt``: ZOH for a ``StateSpace``, ``integrator`` for a
        ``NonlinearIOSystem``) or discrete-time (its own ``dt``). The state is observed; outputs are not used.
    id : str
        Gymnasium id to register (e.g. ``"my_pkg/DCMotor-v0"``).
    G, E : array_like
        Stage cost ``x'Gx + u'Eu`` (reward its negative; the classical controllers' weights).
    u_min, u_max : array_like
        Input bounds (scalars broadcast): the action space; actions are clipped to it.
    x0_low, x0_high : array_like
        Initial-state box (uniform).
    max_steps : int
        Episode length (truncation; never a terminal state).
    dt : float, optional
        Sample time; required for a continuous system, must match a discrete one's.
    x_min, x_max : array_like, optional
        State bounds: the controllers' constraints and the violations counted (the env never clips them).
    params : mapping, optional
        Values of the ``NonlinearIOSystem``'s parameters (default ``sys.params``): what ``--mismatch NAME=FACTOR``
        scales. A ``StateSpace`` has none.
    integrator : {"rk4", "euler"}, default "rk4"
        Fixed-step integrator of a continuous ``NonlinearIOSystem``.
    substeps : int, default 1
        Integrator steps per sample.
    x_eq, u_eq : array_like, optional
        The equilibrium linearised at (default zeros); checked.
    x_ref : array_like, optional
        The state reference of the controllers (default ``x_eq``).
    horizon : int, default 20
        Horizon of the classical MPCs.
    sindy : mapping, optional
        The SINDy feature library (:func:`linear_mpc.identification.fit_sindy` keywords, e.g. ``{"degree": 3}``).
    replace : bool, default False
        Replace an env of the same id.
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    str
        ``id``.
    """
    import control

    reject_unknown("from_control", kwargs)
    if not isinstance(id, str) or not id:
        raise ValueError(f"id must be a gymnasium id string such as 'my_pkg/DCMotor-v0', got {id!r}")
    check_choice("integrator", integrator, INTEGRATORS)
    check_positive("substeps", substeps, integer=True)
    check_positive("max_steps", max_steps, integer=True)
    if not isinstance(sys, (control.StateSpace, control.NonlinearIOSystem)):
        raise ValueError(f"sys must be a control.StateSpace or control.NonlinearIOSystem, got {type(sys).__name__}")
    continuous = sys.isctime(strict=True) if hasattr(sys, "isctime") else sys.dt == 0
    sys_dt = None if continuous or sys.dt is True or sys.dt is None else float(sys.dt)
    if continuous:
        if dt is None:
            raise ValueError("dt is required for a continuous-time system (the sample time of the discretisation)")
        dt = float(check_positive("dt", dt))
    else:
        if sys_dt is None and dt is None:
            raise ValueError("a discrete-time system with an unspecified dt (dt=True) needs dt=")
        if sys_dt is not None and dt is not None and abs(float(dt) - sys_dt) > 1e-12:
            raise ValueError(f"dt={dt} disagrees with the discrete system's own dt={sys_dt}")
        dt = float(sys_dt if sys_dt is not None else check_positive("dt", dt))
    n, m = int(sys.nstates), int(sys.ninputs)
    if isinstance(sys, control.StateSpace):
        if params:
            raise ValueError("a StateSpace has no parameters to scale (params must be empty); declare the system as "
                             "a NonlinearIOSystem with params to study a mismatch of them")
        disc = control.c2d(sys, dt, method="zoh") if continuous else sys
        A, B = np.asarray(disc.A, dtype=float), np.asarray(disc.B, dtype=float)
        step: Any = _linear_step(A, B)
        values: dict[str, float] = {}
        kind = "StateSpace, " + ("ZOH at dt" if continuous else "discrete")
    else:
        values = {**dict(getattr(sys, "params", {}) or {}), **dict(params or {})}
        step = (_Integrated(sys.updfcn, n, dt, integrator, int(substeps)) if continuous
                else _Discrete(sys.updfcn, n))
        kind = "NonlinearIOSystem, " + (f"{integrator} x{substeps} at dt" if continuous else "discrete")
    u_min_v, u_max_v = as_vector("u_min", np.broadcast_to(u_min, (m,)), m), as_vector(
        "u_max", np.broadcast_to(u_max, (m,)), m)
    lo = as_vector("x0_low", np.broadcast_to(x0_low, (n,)), n)
    hi = as_vector("x0_high", np.broadcast_to(x0_high, (n,)), n)
    if np.any(lo > hi):
        raise ValueError(f"x0_low must not exceed x0_high, got {lo} > {hi}")
    plant = Plant(n=n, m=m, step=step, params=values, G=as_matrix("G", G, n, n), E=as_matrix("E", E, m, m),
                  x_eq=x_eq, u_eq=u_eq, x_ref=x_ref, horizon=horizon, u_min=u_min_v, u_max=u_max_v, x_min=x_min,
                  x_max=x_max, sindy=sindy, noise_index=tuple(range(n)), name=id,
                  notes=f"from python-control ({kind} = {dt:g} s)")
    from mpc_bridge.envs.registry import EnvSpec, register_env_spec

    spec = EnvSpec(
        id=id, family="generic", plant=plant, constraints=_violations,
        constraint_notes="x_min <= x <= x_max (counted, never clipped); u_min <= u <= u_max (the env clips)",
        termination_factory=_never, scale_fn=_scale if values else None, scale_factors=tuple(sorted(values)),
        notes=f"from python-control: {kind} = {dt:g} s; reward -(x'Gx + u'Eu); truncates at {max_steps} steps",
    )
    if replace and id in gym.registry:
        del gym.registry[id]
    entry = functools.partial(ControlSystemEnv, plant, lo, hi, int(max_steps), id)
    register_env_spec(spec, entry_point=entry, replace=replace)
    return id
