"""Controllers from a plant declaration (SPEC 12): the one place that turns an env's :class:`mpc_bridge.plant.Plant`
into the classical controllers (true model, identified model) and the learned ones of a comparison.

``classical-vs-learned``, ``compare`` and the safety-filter study call it; it imports no study module, and it holds
no knowledge of any env: everything it needs is read from ``env_spec(env_id).get_plant()``.

- **True model** (0 samples): ``"LinearMPC (true lin.)"`` on the linearisation at the declared equilibrium (DAQP, DARE
  terminal weight); ``"SL-MPC (true)"`` and ``"NMPC (true)"`` on the CasADi model (DARE terminal weight of the
  linearisation; in observation coordinates and multi-started from the declared guesses where the declaration
  says so). A plant's own controllers (``plant.controllers``) come beside them.
- **Identified** from transitions (:func:`learner_transitions`): ``"LinearMPC (LS id.)"`` on a least-squares affine
  model, ``"NMPC (SINDy id.)"`` on a pysindy model with the declared feature library; both with the DARE terminal
  weight of the identified model's linearisation (none when it is not stabilisable). Nothing of the true model
  enters an identified controller.
- **Learned**: DQN (discrete actions) or DDPG (continuous), their MPC variants with N = 2, and ``LearnedMPC`` over
  the MPC agent's model and critic (:func:`learned_controller`).

A controller the declaration cannot support is left out, with the reason (:func:`methods`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.envs import env_spec, make_env
from mpc_bridge.envs.registry import find_env_spec
from mpc_bridge.plant import Plant, wrap_angles

__all__ = [
    "TRUE_LINEAR", "TRUE_SL", "TRUE_NMPC", "LS_ID", "SINDY_ID", "plant_of", "is_discrete", "methods", "learners",
    "true_controller", "identified_controller", "learned_controller", "learner_transitions", "ProcessNoise",
    "make_setting_env", "HoldOnFailure", "plan_cost", "NearestInput", "ROLES",
]

TRUE_LINEAR, TRUE_SL, TRUE_NMPC = "LinearMPC (true lin.)", "SL-MPC (true)", "NMPC (true)"
LS_ID, SINDY_ID = "LinearMPC (LS id.)", "NMPC (SINDy id.)"
_IDENTIFIED_SUFFIX = "(LS id.)"
ROLES = ("planner", "policy")
LEARNER_HORIZON = 2
"""The MPC variants' horizon N in a comparison (the paper studies' N = 2)."""


# ------------------------------------------------------------------------------------------ the declaration
def plant_of(env_id: str) -> Plant:
    """The plant declared for ``env_id``.

    Parameters
    ----------
    env_id : str
        A registered id (``module:Id`` imports ``module`` first).

    Returns
    -------
    Plant

    Raises
    ------
    ValueError
        When the env declares no plant (the message says how to declare one).
    """
    plant = env_spec(env_id).get_plant()
    if plant is None:
        raise ValueError(f"env {env_id!r} declares no plant: register its EnvSpec with plant=mpc_bridge.plant.Plant("
                         "...) (README 'Your own plant'), or build the env with mpc_bridge.envs.from_control")
    return plant


_DISCRETE: dict[str, bool] = {}


def is_discrete(env_id: str) -> bool:
    """Whether the env's action space is discrete (made once per id to read it).

    Parameters
    ----------
    env_id : str
        Env id.

    Returns
    -------
    bool
    """
    if env_id not in _DISCRETE:
        env = make_env(env_id)
        try:
            _DISCRETE[env_id] = isinstance(env.action_space, gym.spaces.Discrete)
        finally:
            env.close()
    return _DISCRETE[env_id]


def methods(env_id: str) -> tuple[list[str], list[str], dict[str, str]]:
    """The classical controllers of an env's declaration, and those left out with the reason.

    Parameters
    ----------
    env_id : str
        Env id.

    Returns
    -------
    true : list of str
        True-model controller labels (none for an env without a plant declaration: the learners only).
    identified : list of str
        Identified-model controller labels.
    left_out : dict
        Label -> why the declaration cannot support it.
    """
    if env_spec(env_id).get_plant() is None:  # no known model: the learners only
        why = ("no plant declaration (no known model, cost or bounds): declare plant= in the env's EnvSpec "
               "(README 'Your own plant')")
        return [], [], {label: why for label in (TRUE_LINEAR, TRUE_SL, TRUE_NMPC, LS_ID, SINDY_ID)}
    plant = plant_of(env_id)
    support = plant.support(is_discrete(env_id))
    true, identified, left = [], [], {}
    for label, need in ((TRUE_LINEAR, "linear"), (TRUE_SL, "nonlinear"), (TRUE_NMPC, "nonlinear"),
                        (LS_ID, "linear"), (SINDY_ID, "nonlinear")):
        reason = support[need]
        if reason is not None:
            left[label] = reason
            continue
        (true if label in (TRUE_LINEAR, TRUE_SL, TRUE_NMPC) else identified).append(label)
    for label in plant.controllers:
        (identified if label.endswith(_IDENTIFIED_SUFFIX) else true).append(label)
    return true, identified, left


def learners(env_id: str) -> tuple[str, str, int, str]:
    """``(MPC algorithm, model-free baseline, horizon N, preset)`` of an env: DQN for discrete actions, DDPG else.

    Parameters
    ----------
    env_id : str
        Env id.

    Returns
    -------
    tuple
    """
    plant = env_spec(env_id).get_plant()
    preset = "tuned" if plant is None else plant.learner_preset
    if is_discrete(env_id):
        return "dqn-mpc", "dqn", LEARNER_HORIZON, preset
    return "ddpg-mpc", "ddpg", LEARNER_HORIZON, preset


# ------------------------------------------------------------------------------------------ the env side
class ProcessNoise(gym.Wrapper):
    """Add Gaussian noise of std ``std`` to the declared noise states (``plant.noise_index``, the velocities) of the
    env's internal state after every step.

    For envs whose ``unwrapped.state`` is the plant's state; the observation is rebuilt from the perturbed state
    (``unwrapped._get_obs()`` where the env has one). Seeded by ``reset(seed=)``.

    Parameters
    ----------
    env : gymnasium.Env
        An env whose spec declares a plant with ``noise_index``.
    std : float
        Noise std (> 0), in the state's units.
    """

    def __init__(self, env: gym.Env, std: float) -> None:
        super().__init__(env)
        check_positive("std", std)
        spec = find_env_spec(env.spec.id) if env.spec is not None else None
        plant = None if spec is None else spec.get_plant()
        if plant is None or not plant.noise_index:
            raise ValueError(f"process noise needs the env's plant to declare noise_index (the states it perturbs); "
                             f"env {getattr(env.spec, 'id', env)} declares none")
        self.std, self.index = float(std), list(plant.noise_index)
        self.rng = np.random.default_rng(0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        """Reset the env (and reseed the noise from ``seed``)."""
        if seed is not None:
            self.rng = np.random.default_rng([int(seed), 0x5EED])
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> Any:
        """Step, then perturb the declared states of the internal state."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        base = self.env.unwrapped
        state = np.array(base.state, dtype=float)
        state[self.index] += self.std * self.rng.normal(size=len(self.index))
        base.state = state
        obs = base._get_obs() if hasattr(base, "_get_obs") else np.array(state, dtype=np.asarray(obs).dtype)
        return obs, reward, terminated, truncated, info


def make_setting_env(env_id: str, factors: Mapping[str, float] | None = None, noise: float = 0.0,
                     **make_kwargs: Any) -> gym.Env:
    """The env ``env_id`` at a mismatch setting: made, scaled (``env_spec(id).scale``), with process noise.

    Parameters
    ----------
    env_id : str
        A registered id.
    factors : mapping, optional
        Scale factors (none: nominal).
    noise : float, default 0.0
        Process-noise std (0: none).
    **make_kwargs
        Keyword arguments of the env (e.g. ``action_mode="velocity"`` for the UAV).

    Returns
    -------
    gymnasium.Env
    """
    env = make_env(env_id, **make_kwargs)
    if factors:
        env = env_spec(env_id).scale(env, **dict(factors))
    if noise:
        env = ProcessNoise(env, noise)
    return env


def _seed(*parts: int) -> int:
    """The seed rule of :mod:`learned_mpc.training` (``SeedSequence(parts)``, first 32-bit word)."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def learner_transitions(env_id: str, steps: int, seed: int, factors: Mapping[str, float] | None = None,
                        noise: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``steps`` transitions collected as a learner of seed ``seed`` collects its first ``learning_starts`` ones.

    Episode ``e`` resets with ``SeedSequence([seed, 0, e])``; actions are uniform draws from the generator
    ``SeedSequence([seed, 4])`` (``integers(n)`` for Discrete, ``uniform(low, high)`` for Box), exactly as
    :mod:`learned_mpc.training` before learning starts, in the env the classical side runs on
    (``plant.env_kwargs``).

    Parameters
    ----------
    env_id : str
        An env with a plant.
    steps : int
        Number of transitions.
    seed : int
        The learner's run seed.
    factors, noise
        The mismatch setting (see :func:`make_setting_env`).

    Returns
    -------
    X, U, X_next : numpy.ndarray
        States, inputs (:meth:`Plant.input_of_action`) and next states (periodic states' changes wrapped, so
        ``X_next - X`` is the true change).
    """
    check_positive("steps", steps, integer=True)
    plant = plant_of(env_id)
    env = make_setting_env(env_id, factors, noise, **plant.env_kwargs)
    rng = np.random.default_rng(_seed(seed, 4))
    space = env.action_space
    X, U, Xn = [], [], []
    episode = 0
    try:
        while len(X) < steps:
            obs, _ = env.reset(seed=_seed(seed, 0, episode))
            done = False
            while not done and len(X) < steps:
                if isinstance(space, gym.spaces.Discrete):
                    action: Any = int(rng.integers(space.n))
                else:
                    action = rng.uniform(space.low.astype(np.float64), space.high.astype(np.float64))
                nxt, _, terminated, truncated, _ = env.step(action)
                x, x2 = plant.to_state(obs), plant.to_state(nxt)
                X.append(x)
                U.append(plant.input_of_action(action, space))
                Xn.append(x + wrap_angles(x2 - x, plant.periodic))
                obs = nxt
                done = terminated or truncated
            episode += 1
    finally:
        env.close()
    return np.array(X, dtype=float), np.array(U, dtype=float), np.array(Xn, dtype=float)


# ------------------------------------------------------------------------------------------ adapters
class NearestInput:
    """Map a planned input to the discrete action whose declared input is nearest (``plant.action_inputs``).

    For scalar inputs the switching points are the midpoints of neighbouring inputs and a tie goes to the larger
    input (for ``[[-10], [10]]``: :class:`mpc_bridge.adapters.BangBang`'s rule, ``u >= 0`` pushes right); for
    vector inputs, the Euclidean nearest (first on a tie).

    Parameters
    ----------
    inputs : numpy.ndarray
        ``(n_actions, m)``.
    """

    def __init__(self, inputs: np.ndarray) -> None:
        self.inputs = np.asarray(inputs, dtype=float)
        if self.inputs.shape[1] == 1:
            self._order = np.argsort(self.inputs[:, 0], kind="stable")
            v = self.inputs[self._order, 0]
            self._mid = (v[:-1] + v[1:]) / 2

    def __call__(self, u: Any) -> int:
        """The action for input ``u``."""
        arr = np.asarray(u, dtype=float).reshape(-1)
        if arr.size != self.inputs.shape[1] or not np.all(np.isfinite(arr)):
            raise ValueError(f"u must be {self.inputs.shape[1]} finite input(s), got {u!r}")
        if self.inputs.shape[1] == 1:
            return int(self._order[int(np.searchsorted(self._mid, arr[0], side="right"))])
        return int(np.argmin(np.linalg.norm(self.inputs - arr, axis=1)))


def _action_map(plant: Plant, env: gym.Env) -> Callable[[Any], Any]:
    from mpc_bridge.adapters import ClipToBox

    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        return NearestInput(plant.action_inputs)
    clip = ClipToBox(space.low.astype(float) * plant.action_scale, space.high.astype(float) * plant.action_scale,
                     dtype=space.dtype)
    if np.all(plant.action_scale == 1.0):
        return clip
    scale = plant.action_scale
    return lambda u: (np.asarray(clip(u), dtype=float) / scale).astype(space.dtype)


def _policy(mpc: Any, plant: Plant, env: gym.Env, to_state: Callable[[Any], np.ndarray] | None = None) -> Any:
    from mpc_bridge.adapters import PolicyController

    return PolicyController(mpc, obs_to_state=to_state or plant.to_state, action_map=_action_map(plant, env))


def plan_cost(model: Callable[[np.ndarray, np.ndarray], Any], ref: np.ndarray, G: np.ndarray, E: np.ndarray,
              P: np.ndarray | None) -> Callable[[np.ndarray, np.ndarray], float]:
    """The score of an input plan: roll ``model`` out and sum the quadratic cost about ``ref``.

    Parameters
    ----------
    model : callable
        ``model(x, u) -> x_next`` (numpy).
    ref : numpy.ndarray
        The reference.
    G, E : numpy.ndarray
        Stage weights.
    P : numpy.ndarray, optional
        Terminal weight.

    Returns
    -------
    callable
        ``score(x0, u_plan) -> float``: ``sum_k (x_k - ref)'G(x_k - ref) + u_k'E u_k + (x_N - ref)'P(x_N - ref)``.
    """
    def score(x0: np.ndarray, u: np.ndarray) -> float:
        x = np.asarray(x0, dtype=float)
        total = 0.0
        for uk in np.asarray(u, dtype=float).reshape(-1, E.shape[0]):
            d = x - ref
            total += float(d @ G @ d + uk @ E @ uk)
            x = np.asarray(model(x, uk), dtype=float).ravel()
        d = x - ref
        return total + (float(d @ P @ d) if P is not None else 0.0)

    return score


def _bounds(plant: Plant, *, states: bool = True) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in ("u_min", "u_max") + (("x_min", "x_max") if states else ()):
        if getattr(plant, name) is not None:
            out[name] = getattr(plant, name)
    return out


def _dare(A: np.ndarray, B: np.ndarray, G: np.ndarray, E: np.ndarray) -> tuple[np.ndarray | None, str]:
    """The DARE terminal weight of ``(A, B)``, or none when it is not stabilisable."""
    from linear_mpc.mpc import dare_terminal

    try:
        return dare_terminal(A, B, G, E), "dare"
    except (ValueError, np.linalg.LinAlgError):
        return None, "none ((A, B) not stabilisable)"


# ------------------------------------------------------------------------------------------ nonlinear MPC
def _nonlinear(plant: Plant, env: gym.Env, kind: str, model: Any, P: np.ndarray | None,
               score_model: Callable[[np.ndarray, np.ndarray], Any]) -> Any:
    """SL-MPC or NMPC (``kind``) on ``model`` (``f(x, u)``, CasADi-traceable, in the plan coordinates), multi-started
    from the declared guesses when there are any (scored by rolling out ``score_model``)."""
    from linear_mpc import NonlinearMPC, SuccessiveLinearizationMPC
    from linear_mpc.multistart import MultiStartMPC

    obs = plant.plan_in == "obs"
    if obs:
        G, P_plan = plant.obs_cost(P)
        ref, n = plant.obs_ref(), plant.obs_dim()
    else:
        G, P_plan, ref, n = plant.G, P, plant.x_ref, plant.n
    N = plant.sl_horizon if kind == "slmpc" else plant.nonlinear_horizon
    f = model
    common: dict[str, Any] = dict(n=n, m=plant.m, **_bounds(plant, states=not obs))
    if obs or np.any(ref != 0):
        common["x_ref"] = ref
    guesses = plant.guesses
    if not guesses:
        mpc = (SuccessiveLinearizationMPC(f, G, plant.E, N, P_plan, fallback="shift", **common) if kind == "slmpc"
               else NonlinearMPC(f, G, plant.E, N, P_plan, **common))
        return _policy(mpc, plant, env, (lambda o: np.array(o, dtype=float)) if obs else None)
    if kind == "slmpc":
        cands = [SuccessiveLinearizationMPC(f, G, plant.E, N, P_plan, x_lin=ref, u_lin=[g], iterations=1,
                                            solver="osqp", fallback="shift", **common) for g in guesses]
        prime = None
    else:
        cands = [NonlinearMPC(f, G, plant.E, N, P_plan, **common) for _ in guesses]
        prime = [(lambda c, x, g=g: c.solve(x, u_ref=[g])) for g in guesses]
    to_state = None if obs else plant.to_state
    return MultiStartMPC(cands, plan_cost(score_model, ref, G, plant.E, P_plan), prime=prime,
                         obs_to_state=to_state, action_map=_action_map(plant, env),
                         restart_every=plant.restart_every)


# ------------------------------------------------------------------------------------------ true model
def _entry(plant: Plant, label: str) -> Callable[..., Any]:
    module, _, name = plant.controllers[label].partition(":")
    return getattr(importlib.import_module(module), name)


def true_controller(env_id: str, name: str, env: gym.Env) -> Any:
    """The true-model controller ``name`` of ``env_id`` (one of :func:`methods`' first list), on the nominal model.

    Parameters
    ----------
    env_id : str
        Env id.
    name : str
        Controller label.
    env : gymnasium.Env
        The (still nominal) env it will control.

    Returns
    -------
    Controller
    """
    plant = plant_of(env_id)
    true, _, left = methods(env_id)
    if name in left:
        raise ValueError(f"{name} is not available for {env_id}: {left[name]}")
    check_choice(f"controller of {env_id}", name, true)
    if name in plant.controllers:
        return _entry(plant, name)(plant, env)
    from linear_mpc import LinearMPC

    A, B = plant.linearize()
    if name == TRUE_LINEAR:  # DAQP, as the identified LinearMPC: equal solvers for a fair compute column
        mpc = LinearMPC((A, B), plant.G, plant.E, plant.horizon, P="dare", solver="daqp", **_linear_extras(plant))
        return _policy(mpc, plant, env)
    P, _ = _dare(A, B, plant.G, plant.E)
    obs = plant.plan_in == "obs"
    smooth = plant.obs_model(smooth=True) if obs else (plant.smooth_step or plant.step)
    exact = plant.obs_model(smooth=False) if obs else plant.step
    params = plant.params
    return _nonlinear(plant, env, "slmpc" if name == TRUE_SL else "nmpc", lambda x, u: _col(smooth(x, u, params)),
                      P, lambda x, u: exact(x, u, params))


def _linear_extras(plant: Plant) -> dict[str, Any]:
    out = _bounds(plant)
    if plant.polytope is not None:
        out["constraints"] = plant.polytope
    if np.any(plant.x_ref != 0):
        out["x_ref"] = plant.x_ref
    return out


# ------------------------------------------------------------------------------------------ identified model
def _augmented(model: Any, plant: Plant) -> tuple[Any, Callable[[Any], np.ndarray], str]:
    """LinearMPC on ``(x, 1)``: ``[[A, c], [0, 1]]``, ``[B; 0]``, no weight on the constant; terminal weight the
    DARE solution of the identified ``(A, B)`` (none when it is not stabilisable) with a zero row and column.

    Solved with DAQP (condensed, active set): OSQP needs about 10x the iterations on this augmented problem (the
    constant's unit mode; measured 4325 against 450 on CartPole), so the true-model LinearMPC runs on DAQP too."""
    from linear_mpc import LinearMPC

    n, m = model.B.shape
    At = np.block([[model.A, model.c[:, None]], [np.zeros((1, n)), np.ones((1, 1))]])
    Bt = np.vstack([model.B, np.zeros((1, m))])
    Gt = np.zeros((n + 1, n + 1))
    Gt[:n, :n] = plant.G
    P, note = _dare(model.A, model.B, plant.G, plant.E)
    Pt = None
    if P is not None:
        Pt = np.zeros((n + 1, n + 1))
        Pt[:n, :n] = P
    extras: dict[str, Any] = _bounds(plant, states=False)
    if plant.x_min is not None:
        extras["x_min"] = np.append(plant.x_min, 1.0)
    if plant.x_max is not None:
        extras["x_max"] = np.append(plant.x_max, 1.0)
    if plant.polytope is not None:
        C, D, lb, ub = plant.polytope
        extras["constraints"] = (np.hstack([C, np.zeros((C.shape[0], 1))]), D, lb, ub)
    if np.any(plant.x_ref != 0):
        extras["x_ref"] = np.append(plant.x_ref, 1.0)
    mpc = LinearMPC((At, Bt), Gt, plant.E, plant.horizon, Pt, solver="daqp", **extras)
    return mpc, (lambda obs: np.append(plant.to_state(obs), 1.0)), note


def _jacobians(F: Any, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import casadi as ca

    xs, us = ca.SX.sym("x", x.size), ca.SX.sym("u", u.size)
    J = ca.Function("J", [xs, us], [ca.jacobian(F(xs, us), xs), ca.jacobian(F(xs, us), us)])
    A, B = J(x, u)
    return np.array(A), np.array(B)


def identified_controller(env_id: str, method: str, data: tuple[np.ndarray, np.ndarray, np.ndarray],
                          env: gym.Env) -> tuple[Any, dict[str, Any]]:
    """The controller ``method`` on a model identified from ``data`` (transitions of :func:`learner_transitions`).

    Parameters
    ----------
    env_id : str
        Env id.
    method : str
        One of :func:`methods`' second list.
    data : tuple of numpy.ndarray
        ``(X, U, X_next)``.
    env : gymnasium.Env
        The env it will control.

    Returns
    -------
    controller : Controller
    info : dict
        What was identified (coefficients, residuals, the terminal weight used).
    """
    import casadi as ca

    from linear_mpc.identification import fit_linear, fit_sindy

    plant = plant_of(env_id)
    _, identified, left = methods(env_id)
    if method in left:
        raise ValueError(f"{method} is not available for {env_id}: {left[method]}")
    check_choice(f"method of {env_id}", method, identified)
    X, U, Xn = data
    if method != SINDY_ID:
        model = fit_linear(X, U, Xn)
        info: dict[str, Any] = {"A": model.A.tolist(), "B": model.B.tolist(), "c": model.c.tolist(),
                                "residual_std": model.residual_std.tolist(), "rank": model.rank}
        if method in plant.controllers:
            ctrl = _entry(plant, method)(plant, env, model)
            info["terminal"] = getattr(ctrl, "terminal_note", "the plant's own controller's")
            return ctrl, info
        mpc, to_state, info["terminal"] = _augmented(model, plant)
        return _policy(mpc, plant, env, to_state), info
    sparse = fit_sindy(X, U, Xn, **dict(plant.sindy or {"angles": plant.periodic}))
    info = {"features": list(sparse.features), "coefficients": sparse.coefficients.tolist(),
            "terms": {str(k): v for k, v in sparse.terms().items()}}
    F = sparse.casadi_function()
    A, B = _jacobians(F, plant.x_eq, plant.u_eq)
    P, info["terminal"] = _dare(A, B, plant.G, plant.E)  # at the identified model's Jacobians
    if plant.plan_in == "obs":
        to_obs, to_state = plant.state_to_obs, plant.obs_to_state

        def z_model(z: Any, u: Any) -> Any:
            return _col(to_obs(_col(F(_col(to_state(z)), u))))

        zs, us = ca.SX.sym("z", plant.obs_dim()), ca.SX.sym("u", plant.m)
        fn = ca.Function("z_sindy", [zs, us], [z_model(zs, us)])
        model: Any = z_model
    else:
        fn = model = F
    return _nonlinear(plant, env, "nmpc", model, P, lambda x, u: np.asarray(fn(x, u)).ravel()), info


def _col(v: Any) -> Any:
    """A CasADi expression as it is; an array of symbols (a numpy-written model traced) as one column."""
    import casadi as ca

    if isinstance(v, (ca.SX, ca.MX, ca.DM)) or not isinstance(v, (list, tuple, np.ndarray)):
        return v
    if isinstance(v, np.ndarray) and v.dtype != object:
        return v
    return ca.vertcat(*np.asarray(v, dtype=object).reshape(-1))


# ------------------------------------------------------------------------------------------ learned
def learned_controller(agent: Any, role: str, seed: int = 0, **planner: Any) -> Any:
    """A trained agent as a controller: ``"planner"`` (``LearnedMPC`` over its model and critic) or ``"policy"``.

    Parameters
    ----------
    agent : DQNAgent or DDPGAgent
        From :func:`learned_mpc.training.load_agent`.
    role : {"planner", "policy"}
        Which controller.
    seed : int, default 0
        Seed of the planner's sampling.
    **planner
        :class:`learned_mpc.planner.PlannerConfig` fields for the planner (default: the planner's defaults).

    Returns
    -------
    Controller
    """
    from learned_mpc.training import greedy_controller

    check_choice("role", role, ROLES)
    if role == "policy":
        return greedy_controller(agent)
    from learned_mpc.planner import LearnedMPC

    if agent.model is None:
        raise ValueError("role 'planner' needs an agent with a learned model (an -mpc algorithm)")
    N = int(agent.config.horizon)
    if not agent.discrete:
        return LearnedMPC.from_agent(agent, N, seed=seed, **planner)
    return LearnedMPC(agent.model, None, agent.value, N, gym.spaces.Discrete(agent.action_dim),
                      gamma=float(agent.config.gamma), termination=agent.learner.termination_fn, seed=seed, **planner)


class HoldOnFailure:
    """A controller that holds its last action when the wrapped MPC's solver fails (counted in ``failures``).

    An NMPC whose IPOPT stops early (``linear_mpc.MPCError``) would otherwise end the whole evaluation; holding the
    last action (the first step: the zero action of the env) is the opt-in fallback of SPEC 3, reported per run.

    Parameters
    ----------
    controller : Controller
        The controller.
    space : gymnasium.spaces.Space
        The env's action space (for the first step's zero action).
    """

    def __init__(self, controller: Any, space: gym.spaces.Space) -> None:
        self.controller = controller
        self._zero = (0 if isinstance(space, gym.spaces.Discrete)
                      else np.zeros(space.shape, dtype=space.dtype))
        self.failures = 0
        self._last: Any = None

    def reset(self, seed: int | None = None) -> None:
        """Reset the controller and forget the last action."""
        self.controller.reset(seed=seed)
        self._last = None

    def act(self, obs: Any) -> Any:
        """The controller's action, or the last one if its solver failed."""
        from linear_mpc import MPCError

        try:
            self._last = self.controller.act(obs)
        except MPCError:
            self.failures += 1
            if self._last is None:
                self._last = self._zero
            if hasattr(self.controller, "reset"):  # drop a warm start that led the solver astray
                self.controller.reset()
        return self._last
