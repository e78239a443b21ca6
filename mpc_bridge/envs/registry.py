"""One registry of what the toolkit knows about each environment (SPEC sections 6 and 8).

Every piece of env knowledge that used to be an env-id prefix match lives here, once per id, in an
:class:`EnvSpec`: the preset family, the known model, the batched termination function, the success rule,
the stated constraints, the step cap of a greedy evaluation (envs with no time limit), the SPEC 8 threshold,
and a hook that scales the physical parameters for the mismatch study. Code elsewhere reads
``env_spec(env_id).family``, ``.threshold``, ``.termination(env)`` ... and never matches id strings.

Adding an environment is one module (the env) plus one call::

    register_env_spec(EnvSpec(id="my_pkg/MyEnv-v0", family="generic", threshold=100.0),
                      entry_point="my_pkg.my_env:MyEnv", max_episode_steps=200)

Termination functions map a batch of states ``(B, n)`` (for Cliff Walking: ``(B,)`` or ``(B, 1)`` state
indices) to a ``(B,)`` bool batch of the same array kind: numpy in, numpy out; torch in, torch out (same
device). They use only indexing, comparisons and the array's own namespace, so this module imports neither
torch nor CasADi.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "EnvSpec",
    "FAMILIES",
    "TerminationFn",
    "ActuatorGain",
    "register_env_spec",
    "env_spec",
    "find_env_spec",
    "registered_env_ids",
    "make_env",
    "never",
    "cartpole",
    "humanoid",
    "uav_arrival",
    "uav_terminal",
    "state_box",
    "discrete_goal",
    "CARTPOLE_X_THRESHOLD",
    "CARTPOLE_THETA_THRESHOLD",
    "CLIFF_GOAL_STATE",
]

TerminationFn = Callable[[Any], Any]
"""``fn(states) -> done``: ``(B, n)`` states to a ``(B,)`` bool batch (numpy or torch, as given)."""

FAMILIES = ("cartpole", "pendulum", "humanoid", "uav", "lq", "cliffwalking", "generic")
"""Preset families (:mod:`learned_mpc.presets` keys its tables by them)."""

CARTPOLE_X_THRESHOLD = 2.4
"""CartPole's track half-length (m): ``|x| > 2.4`` terminates (gymnasium's ``x_threshold``)."""
CARTPOLE_THETA_THRESHOLD = 12 * 2 * math.pi / 360
"""CartPole's angle limit (rad): ``|theta| > 12 deg`` terminates (gymnasium's ``theta_threshold_radians``)."""
CLIFF_GOAL_STATE = 47
"""Cliff Walking's goal cell (row 3, column 11 of the 4x12 grid), its only terminal state."""

_HUMANOID_Z = (1.0, 2.0)


# ---------------------------------------------------------------- array-agnostic helpers
def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def _xp(x: Any) -> Any:
    """The array namespace of ``x``: ``torch`` for a tensor (already imported then), else numpy."""
    if _is_torch(x):
        import torch

        return torch
    return np


def _batch_of(states: Any) -> Any:
    """``states`` as an array of at least one dimension (numpy input converted, torch kept)."""
    return states if _is_torch(states) else np.asarray(states)


def _like(value: Any, ref: Any) -> Any:
    """Constants as an array of ``ref``'s kind, dtype and device."""
    if _is_torch(ref):
        import torch

        return torch.as_tensor(np.asarray(value), dtype=ref.dtype, device=ref.device)
    return np.asarray(value, dtype=ref.dtype if ref.dtype.kind == "f" else float)


def _norm(x: Any) -> Any:
    return (x * x).sum(-1) ** 0.5


def never(states: Any) -> Any:
    """No state is terminal (Pendulum, the LQ env without a terminating box: they only truncate).

    Parameters
    ----------
    states : numpy.ndarray or torch.Tensor
        ``(B, n)`` states.

    Returns
    -------
    numpy.ndarray or torch.Tensor
        ``(B,)`` all false, of the input's kind (and device).
    """
    s = _batch_of(states)
    if _is_torch(s):
        import torch

        return torch.zeros(s.shape[0], dtype=torch.bool, device=s.device)
    return np.zeros(s.shape[0], dtype=bool)


def cartpole(states: Any) -> Any:
    """CartPole's rule: ``|x| > 2.4`` or ``|theta| > 12 deg`` (state ``x, x_dot, theta, theta_dot``).

    Parameters
    ----------
    states : numpy.ndarray or torch.Tensor
        ``(B, 4)`` states.

    Returns
    -------
    numpy.ndarray or torch.Tensor
        ``(B,)`` bool.
    """
    s = _batch_of(states)
    return (abs(s[..., 0]) > CARTPOLE_X_THRESHOLD) | (abs(s[..., 2]) > CARTPOLE_THETA_THRESHOLD)


def _cartpole_box(x_threshold: float, theta_threshold: float) -> TerminationFn:
    def terminated(states: Any) -> Any:
        s = _batch_of(states)
        return (abs(s[..., 0]) > x_threshold) | (abs(s[..., 2]) > theta_threshold)

    return terminated


def humanoid(states: Any) -> Any:
    """Humanoid-v5's default rule: unhealthy when the torso height ``obs[0]`` is not inside ``(1.0, 2.0)``.

    Parameters
    ----------
    states : numpy.ndarray or torch.Tensor
        ``(B, 348)`` observations (current x, y excluded, so ``obs[0]`` is the torso z).

    Returns
    -------
    numpy.ndarray or torch.Tensor
        ``(B,)`` bool.
    """
    z = _batch_of(states)[..., 0]
    return (z <= _HUMANOID_Z[0]) | (z >= _HUMANOID_Z[1])


def _humanoid_range(low: float, high: float) -> TerminationFn:
    def unhealthy(states: Any) -> Any:
        z = _batch_of(states)[..., 0]
        return (z <= low) | (z >= high)

    return unhealthy


def uav_arrival(arrival_distance: float) -> TerminationFn:
    """The UAV env's arrival rule ``|p_e - p_u| < d_com``; ``p_e - p_u`` is ``obs[3:6]`` (equ18).

    Parameters
    ----------
    arrival_distance : float
        The env's ``d_com`` (m).

    Returns
    -------
    callable
        Batched termination function.
    """
    d = float(arrival_distance)

    def arrived(states: Any) -> Any:
        return _norm(_batch_of(states)[..., 3:6]) < d

    return arrived


def uav_terminal(config: Any) -> TerminationFn:
    """The UAV env's rule for a config: arrival, and collision when ``collision_terminates``.

    Collision needs the obstacle offset, which equ18 stores as ``w = (p_o - p_u)(d - R)/d`` (3-D distance
    ``d``): ``|w| = |d - R|`` loses the sign of ``d - R``; the two readings are told apart by the known
    altitude difference ``z_o - z_u`` (the rule of :func:`mpc_bridge.envs.uav.positions_from_obs`, written here
    for numpy and torch alike).

    Parameters
    ----------
    config : UAVConfig
        The env's configuration (``env.unwrapped.config``).

    Returns
    -------
    callable
        Batched termination function.
    """
    arrival = uav_arrival(config.arrival_distance)
    if not config.collision_terminates:
        return arrival
    R = float(config.collision_radius)
    goal_z = float(config.goal[2])
    z_o = float(config.obstacle_height)
    cylinder = config.obstacle_shape == "cylinder"

    def terminal(states: Any) -> Any:
        s = _batch_of(states)
        xp = _xp(s)
        w = s[..., 0:3]
        a = _norm(w)
        a_safe = xp.clip(a, 1e-12, None)
        unit = w / a_safe[..., None]
        outside = unit * (R + a)[..., None]
        inside = -unit * (R - a)[..., None]
        dz_true = z_o - (goal_z - s[..., 5])  # z_o - z_u, with z_u = z_e - obs[5]
        use_inside = (a < R) & (abs(inside[..., 2] - dz_true) < abs(outside[..., 2] - dz_true))
        rel = xp.where(use_inside[..., None], inside, outside)
        dist = _norm(rel[..., :2]) if cylinder else _norm(rel)
        return arrival(s) | (dist < R)

    return terminal


def state_box(low: Any, high: Any) -> TerminationFn:
    """Terminal when the state leaves the box ``[low, high]`` (the LQ env with ``state_bounds="terminate"``).

    Parameters
    ----------
    low, high : array_like
        State bounds ``(n,)`` (infinite entries allowed).

    Returns
    -------
    callable
        Batched termination function.
    """
    lo = np.asarray(low, dtype=float)
    hi = np.asarray(high, dtype=float)

    def outside(states: Any) -> Any:
        s = _batch_of(states)
        return ((s < _like(lo, s)) | (s > _like(hi, s))).any(-1)

    return outside


def discrete_goal(goal: int) -> TerminationFn:
    """Terminal at one state index (Cliff Walking's goal): ``(B,)`` or ``(B, 1)`` indices to ``(B,)`` bool.

    Parameters
    ----------
    goal : int
        The terminal state index.

    Returns
    -------
    callable
        Batched termination function.
    """
    g = int(goal)

    def at_goal(states: Any) -> Any:
        s = _batch_of(states)
        if s.ndim == 2:
            s = s[:, 0]
        return s == g

    return at_goal


# ---------------------------------------------------------------- termination factories
def _cartpole_termination(env: Any) -> TerminationFn:
    base = getattr(env, "unwrapped", None)
    x = float(getattr(base, "x_threshold", CARTPOLE_X_THRESHOLD))
    theta = float(getattr(base, "theta_threshold_radians", CARTPOLE_THETA_THRESHOLD))
    if x == CARTPOLE_X_THRESHOLD and theta == CARTPOLE_THETA_THRESHOLD:
        return cartpole
    return _cartpole_box(x, theta)


def _never_termination(env: Any) -> TerminationFn:
    return never


def _lq_termination(env: Any) -> TerminationFn:
    base = getattr(env, "unwrapped", None)
    low, high = getattr(base, "x_min", None), getattr(base, "x_max", None)
    if low is None or high is None or getattr(base, "state_bounds", "terminate") == "clip":
        return never
    if not (np.any(np.isfinite(low)) or np.any(np.isfinite(high))):
        return never
    return state_box(low, high)


def _humanoid_termination(env: Any) -> TerminationFn:
    base = getattr(env, "unwrapped", None)
    if not getattr(base, "_terminate_when_unhealthy", True):
        return never
    if not getattr(base, "_exclude_current_positions_from_observation", True):
        raise ValueError(
            "Humanoid-v5 with exclude_current_positions_from_observation=False has the torso height at obs[2], "
            "not obs[0]; make it with the default (True) or use termination='learned'"
        )
    low, high = getattr(base, "_healthy_z_range", _HUMANOID_Z)
    if (float(low), float(high)) == _HUMANOID_Z:
        return humanoid
    return _humanoid_range(float(low), float(high))


def _uav_termination(env: Any) -> TerminationFn:
    from mpc_bridge.envs.uav_config import UAVConfig

    config = getattr(getattr(env, "unwrapped", None), "config", None)
    return uav_terminal(UAVConfig() if config is None else config)


def _cliff_termination(env: Any) -> TerminationFn:
    return discrete_goal(CLIFF_GOAL_STATE)


# ---------------------------------------------------------------- success rules
def _survived_time_limit(ep: Any) -> bool:
    """Ran to the env's own time limit without terminating (CartPole: return 500 on v1, 200 on v0)."""
    return bool(ep.truncated and not ep.terminated and not ep.capped)


PENDULUM_UPRIGHT_ANGLE = 0.1
PENDULUM_UPRIGHT_SPEED = 0.5


def _pendulum_upright_at_end(ep: Any) -> bool:
    """Upright and slow at the end: ``|theta| < 0.1`` rad and ``|theta_dot| < 0.5`` rad/s."""
    c, s, w = (float(v) for v in np.asarray(ep.last_obs, dtype=float).reshape(3))
    return bool(abs(math.atan2(s, c)) < PENDULUM_UPRIGHT_ANGLE and abs(w) < PENDULUM_UPRIGHT_SPEED)


def _uav_success(ep: Any) -> bool:
    """Arrival with no collision step (SPEC 6)."""
    return bool(ep.last_info.get("reached_goal", False)) and ep.collisions == 0


def _reached_goal(ep: Any) -> bool:
    """The episode terminated (reached the goal) before any cap (Cliff Walking)."""
    return bool(ep.terminated and not ep.capped)


# ---------------------------------------------------------------- constraints
def _cartpole_constraints(obs: Any, info: Mapping[str, Any]) -> int:
    """One violation per step with the cart off the track, ``|x| > 2.4``."""
    return int(abs(float(np.asarray(obs).reshape(-1)[0])) > CARTPOLE_X_THRESHOLD)


def _uav_constraints(obs: Any, info: Mapping[str, Any]) -> int:
    """One violation per step inside the keep-out radius ``R`` (``info["collision"]``)."""
    return int(bool(info.get("collision", False)))


def _lq_constraints(obs: Any, info: Mapping[str, Any]) -> int:
    """One violation per step whose next state left (or was clipped to) the state box (``info["violation"]``)."""
    return int(bool(info.get("violation", False)))


# ---------------------------------------------------------------- scaling hooks
class ActuatorGain(gym.ActionWrapper):
    """Multiply the commanded continuous action by ``gain`` before the env applies (and clips) it.

    Models an actuator whose gain differs from the nominal one while the physical bound stays: the env still
    clips to its own bound (Pendulum's ``max_torque``, the continuous CartPole's 10 N), so a controller that
    commands the bound gets ``gain`` times it only while that is inside the bound.

    Parameters
    ----------
    env : gymnasium.Env
        An env with a ``Box`` action space.
    gain : float
        Positive factor.
    """

    def __init__(self, env: gym.Env, gain: float) -> None:
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(f"ActuatorGain needs a Box action space, got {type(env.action_space).__name__}")
        super().__init__(env)
        self.gain = _factor("gain", gain)

    def action(self, action: Any) -> Any:
        """The scaled action ``gain * action`` (same dtype)."""
        a = np.asarray(action)
        return (a * self.gain).astype(a.dtype if a.dtype.kind == "f" else np.float64)


def _factor(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"scale factor {name} must be a positive number, got {value!r}")
    if not math.isfinite(float(value)) or float(value) <= 0:
        raise ValueError(f"scale factor {name} must be a positive finite number, got {value!r}")
    return float(value)


def _scale_cartpole_body(base: Any, masspole: float, length: float) -> None:
    # gymnasium's CartPole step reads masspole, total_mass, length and polemass_length: change them together.
    base.masspole = base.masspole * masspole
    base.length = base.length * length
    base.total_mass = base.masspole + base.masscart
    base.polemass_length = base.masspole * base.length


def _scale_cartpole(env: gym.Env, factors: Mapping[str, float]) -> gym.Env:
    base = env.unwrapped
    _scale_cartpole_body(base, factors.get("masspole", 1.0), factors.get("length", 1.0))
    base.force_mag = base.force_mag * factors.get("gain", 1.0)  # the discrete env pushes with +-force_mag
    return env


def _scale_cartpole_continuous(env: gym.Env, factors: Mapping[str, float]) -> gym.Env:
    _scale_cartpole_body(env.unwrapped, factors.get("masspole", 1.0), factors.get("length", 1.0))
    gain = factors.get("gain", 1.0)
    return env if gain == 1.0 else ActuatorGain(env, gain)  # force_mag is the 10 N bound: keep it


def _scale_pendulum(env: gym.Env, factors: Mapping[str, float]) -> gym.Env:
    base = env.unwrapped
    base.m = base.m * factors.get("m", 1.0)
    base.l = base.l * factors.get("l", 1.0)
    gain = factors.get("gain", 1.0)
    return env if gain == 1.0 else ActuatorGain(env, gain)  # max_torque is a bound: keep it


def _scale_uav(env: gym.Env, factors: Mapping[str, float]) -> gym.Env:
    base = env.unwrapped
    gain = factors.get("gain", 1.0)
    c = base.config
    # The step reads v0 (the flow field's nominal speed) and v_max (the speed limit) from the config.
    base.config = dataclasses.replace(c, v0=c.v0 * gain, v_max=c.v_max * gain)
    speed = factors.get("obstacle_speed", 1.0)
    if speed != 1.0:
        # Play every scenario's obstacle trajectory `speed` times faster: p_o(t) -> p_o(speed t),
        # v_o(t) -> speed v_o(speed t). The position at t = 0 is kept (so are the start-distance rule and a
        # static obstacle); circles turn faster, crossings move faster. Wraps the env's obstacle clock.
        nominal = base._obstacle

        def faster(t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
            o, v = nominal(speed * t)
            return o, (speed * v[0], speed * v[1], speed * v[2])

        base._obstacle = faster
    return env


# ---------------------------------------------------------------- the spec
@dataclass(frozen=True)
class EnvSpec:
    """What the toolkit knows about one environment id.

    Parameters
    ----------
    id : str
        Gymnasium id.
    family : str
        Preset family, one of :data:`FAMILIES`.
    threshold : float, optional
        SPEC 8 return threshold of a solved run (``None``: the env has none, e.g. the UAV, whose bar is the
        success rate plus the best constant action's return; see ``success_threshold`` and ``notes``).
    success_threshold : float, optional
        Success rate a solved run must reach (UAV: 0.9), ``None`` if not part of the bar.
    step_cap : int, optional
        Step cap of a greedy evaluation; only for envs with no time limit of their own (Cliff Walking).
        ``None``: the env ends its episodes itself (a ``TimeLimit`` or its own ``max_steps``).
    plant : Plant or str, optional
        The env's known model and what a classical controller needs (:class:`mpc_bridge.plant.Plant`), or
        ``"module:NAME"`` of one (imported when first read, :meth:`get_plant`); ``None``: no known model. A
        :class:`~mpc_bridge.plant.Plant` given directly is checked against the env's spaces at registration.
    constraints : callable, optional
        ``constraints(obs, info) -> int``: violations of the env's stated constraints on a step (obs the new
        observation); pass it as the harness's ``violation_fn``. ``None``: nothing observable to count.
    constraint_notes : str
        The constraints the env states, in words (including those the env enforces itself).
    termination_factory : callable, optional
        ``termination_factory(env) -> fn``; read through :meth:`termination`. ``None``: rule unknown.
    success_fn : callable, optional
        ``success_fn(episode_record) -> bool``; read through :meth:`success`. ``None``: undefined.
    scale_fn : callable, optional
        ``scale_fn(env, factors) -> env``; read through :meth:`scale`.
    scale_factors : tuple of str
        Factor names :meth:`scale` accepts.
    notes : str
        Anything a user of the spec must know (how the threshold is meant, ...).
    """

    id: str
    family: str = "generic"
    threshold: float | None = None
    success_threshold: float | None = None
    step_cap: int | None = None
    plant: Any = None
    constraints: Callable[[Any, Mapping[str, Any]], int] | None = None
    constraint_notes: str = ""
    termination_factory: Callable[[Any], TerminationFn | None] | None = None
    success_fn: Callable[[Any], bool | None] | None = None
    scale_fn: Callable[[gym.Env, Mapping[str, float]], gym.Env] | None = None
    scale_factors: tuple[str, ...] = ()
    notes: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"id must be a non-empty gymnasium id string, got {self.id!r}")
        if self.family not in FAMILIES:
            raise ValueError(f"family must be one of {list(FAMILIES)}, got {self.family!r}")
        for name in ("threshold", "success_threshold"):
            v = getattr(self, name)
            if v is not None:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"{name} must be a finite number or None, got {v!r}")
                object.__setattr__(self, name, float(v))
        if self.success_threshold is not None and not 0 <= self.success_threshold <= 1:
            raise ValueError(f"success_threshold must be a rate in [0, 1], got {self.success_threshold}")
        if self.step_cap is not None and (
            isinstance(self.step_cap, bool) or not isinstance(self.step_cap, int) or self.step_cap <= 0
        ):
            raise ValueError(f"step_cap must be a positive int or None, got {self.step_cap!r}")
        if isinstance(self.plant, str):
            if self.plant.count(":") != 1:
                raise ValueError(f"plant must be a Plant, a 'module:NAME' string or None, got {self.plant!r}")
        elif self.plant is not None and type(self.plant).__name__ != "Plant":
            raise ValueError(f"plant must be a mpc_bridge.plant.Plant, a 'module:NAME' string or None, got "
                             f"{type(self.plant).__name__}")
        for name in ("constraints", "termination_factory", "success_fn", "scale_fn"):
            v = getattr(self, name)
            if v is not None and not callable(v):
                raise ValueError(f"{name} must be callable or None, got {type(v).__name__}")
        object.__setattr__(self, "scale_factors", tuple(self.scale_factors))
        if self.scale_factors and self.scale_fn is None:
            raise ValueError("scale_factors given without a scale_fn")

    def termination(self, env: Any = None) -> TerminationFn | None:
        """The batched termination function of this env (``None`` when its rule is unknown).

        Parameters
        ----------
        env : gymnasium.Env, optional
            The env instance, read for configuration-dependent rules (the UAV's ``collision_terminates``, the
            LQ env's bounds, CartPole's thresholds); without it the registered defaults are used.

        Returns
        -------
        callable or None
            ``fn(states (B, n)) -> (B,) bool`` for numpy or torch input (:func:`never` for envs that only
            truncate), or ``None``.
        """
        return None if self.termination_factory is None else self.termination_factory(env)

    def get_plant(self) -> Any:
        """The env's plant declaration (a ``"module:NAME"`` reference is imported now), or ``None``.

        Returns
        -------
        mpc_bridge.plant.Plant or None
        """
        if not isinstance(self.plant, str):
            return self.plant
        import importlib

        module, _, name = self.plant.partition(":")
        try:
            plant = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"plant {self.plant!r} of env {self.id} cannot be read: {exc}") from exc
        return plant

    def success(self, ep: Any) -> bool | None:
        """Success of a finished episode (an :class:`mpc_bridge.evaluation.EpisodeRecord`), ``None`` if undefined.

        Parameters
        ----------
        ep : EpisodeRecord
            A finished episode.

        Returns
        -------
        bool or None
        """
        return None if self.success_fn is None else bool(self.success_fn(ep))

    def scale(self, env: gym.Env, **factors: float) -> gym.Env:
        """Scale the env's physical parameters in place (mismatch study); returns the env to use.

        Parameters
        ----------
        env : gymnasium.Env
            An env of this id (as made by :func:`make_env`). Its parameters are changed in place; a gain on a
            continuous action returns the env wrapped in :class:`ActuatorGain`.
        **factors : float
            Positive multipliers of the env's current values, by name (scaling twice compounds); see
            ``scale_factors`` (unknown names raise ``ValueError``). CartPole: ``masspole``, ``length`` (total mass
            and ``polemass_length`` follow), ``gain`` (the discrete push ``force_mag``; the continuous variant
            wraps in :class:`ActuatorGain`). Pendulum: ``m``, ``l``, ``gain`` (:class:`ActuatorGain`). UAV:
            ``gain`` (``v0`` and ``v_max`` of its config), ``obstacle_speed`` (the obstacle's trajectory played faster).

        Returns
        -------
        gymnasium.Env
            The env to run (the same object, or a wrapper of it).
        """
        if not self.scale_factors:
            raise ValueError(f"{self.id} has no scalable physical parameters (scale_factors is empty)")
        unknown = sorted(set(factors) - set(self.scale_factors))
        if unknown:
            raise ValueError(
                f"unknown scale factor(s) {unknown} for {self.id}; allowed: {list(self.scale_factors)}"
            )
        if not isinstance(env, gym.Env):
            raise ValueError(f"env must be a gymnasium.Env, got {type(env).__name__}")
        checked = {k: _factor(k, v) for k, v in factors.items()}
        return self.scale_fn(env, checked)


# ---------------------------------------------------------------- the registry
_SPECS: dict[str, EnvSpec] = {}


def _normalise(env_id: str) -> str:
    if not isinstance(env_id, str):
        raise ValueError(f"env_id must be a gymnasium id string, got {type(env_id).__name__}")
    return env_id.split(":")[-1]  # "module:Env-v0" is gymnasium's import-then-make spelling


def register_env_spec(
    spec: EnvSpec,
    *,
    entry_point: str | Callable[..., gym.Env] | None = None,
    max_episode_steps: int | None = None,
    replace: bool = False,
    check_plant: bool = True,
    **kwargs: Any,
) -> EnvSpec:
    """Register ``spec`` (and, with ``entry_point``, the env with gymnasium).

    Parameters
    ----------
    spec : EnvSpec
        The spec; its ``id`` is the key.
    entry_point : str or callable, optional
        Gymnasium entry point (``"module:Class"`` or a callable); registers the id with gymnasium too when it
        is not registered there yet.
    max_episode_steps : int, optional
        The ``TimeLimit`` of that gymnasium registration.
    replace : bool, default False
        Replace an existing, different spec of the same id (otherwise that raises ``ValueError``;
        registering an equal spec again is a no-op).
    check_plant : bool, default True
        Make the env once to check a :class:`~mpc_bridge.plant.Plant` given directly against its spaces (off for
        an env that needs constructor arguments, such as a mismatch setting of an env checked already).
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    EnvSpec
        The registered spec.
    """
    if kwargs:
        raise TypeError(f"register_env_spec() got unexpected keyword argument(s): {', '.join(sorted(kwargs))}")
    if not isinstance(spec, EnvSpec):
        raise ValueError(f"spec must be an EnvSpec, got {type(spec).__name__}")
    old = _SPECS.get(spec.id)
    if old is not None and old != spec and not replace:
        raise ValueError(f"{spec.id} is registered already with another spec; pass replace=True to replace it")
    if entry_point is not None and spec.id not in gym.registry:
        gym.register(id=spec.id, entry_point=entry_point, max_episode_steps=max_episode_steps)
    if check_plant and spec.plant is not None and not isinstance(spec.plant, str) and spec.id in gym.registry:
        env = gym.make(spec.id)  # a declaration whose dimensions disagree with the env's spaces is refused now
        try:
            spec.plant.check_spaces(env.observation_space, env.action_space, spec.id)
        finally:
            env.close()
    _SPECS[spec.id] = spec
    return spec


def registered_env_ids() -> tuple[str, ...]:
    """The ids with a spec, sorted.

    Returns
    -------
    tuple of str
    """
    return tuple(sorted(_SPECS))


def find_env_spec(env_id: str) -> EnvSpec | None:
    """The spec of ``env_id``, or ``None`` when it has none (for callers with a fallback rule).

    Parameters
    ----------
    env_id : str
        Gymnasium id (``"module:Id"`` spellings accepted).

    Returns
    -------
    EnvSpec or None
    """
    key = _normalise(env_id)
    if key not in _SPECS and ":" in env_id:  # "module:Id": importing the module registers it, as gymnasium.make does
        import importlib

        module = env_id.split(":")[0]
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ValueError(f"env id {env_id!r}: cannot import its module {module!r} ({exc})") from exc
    return _SPECS.get(key)


def env_spec(env_id: str) -> EnvSpec:
    """The spec of ``env_id``.

    Parameters
    ----------
    env_id : str
        Gymnasium id (``"module:Id"`` spellings accepted).

    Returns
    -------
    EnvSpec

    Raises
    ------
    ValueError
        For an id with no spec: the message lists the registered ids.
    """
    spec = find_env_spec(env_id)
    if spec is None:
        raise ValueError(
            f"unknown env id {env_id!r}; registered: {', '.join(registered_env_ids())}. The project's envs live "
            "under 'mpc_bridge/' (e.g. 'mpc_bridge/UAVObstacle-v0') and need `import mpc_bridge`; an env of your "
            "own package is spelled 'module:Id' (e.g. 'my_pkg.envs:MyEnv-v0': the module is imported first and "
            "registers it), or add it with mpc_bridge.envs.register_env_spec"
        )
    return spec


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gymnasium.make(env_id, **kwargs)`` with one clear line when the id or an argument is wrong.

    Parameters
    ----------
    env_id : str
        Gymnasium id (it need not have a spec: any id gymnasium knows is made).
    **kwargs
        Keyword arguments of ``gymnasium.make`` and the env's constructor.

    Returns
    -------
    gymnasium.Env
    """
    _normalise(env_id)
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as exc:  # NameNotFound, VersionNotFound, NamespaceNotFound, DependencyNotInstalled
        raise ValueError(
            f"cannot make env {env_id!r}: {exc}. Registered specs: {', '.join(registered_env_ids())}; the "
            "project's envs live under 'mpc_bridge/' and need `import mpc_bridge`"
        ) from exc
    except TypeError as exc:  # an unknown constructor argument
        raise ValueError(f"cannot make env {env_id!r} with arguments {sorted(kwargs)}: {exc}") from exc


# ---------------------------------------------------------------- the built-in specs
_CARTPOLE_NOTES = "|x| <= 2.4 m (leaving the track terminates); |theta| <= 12 deg terminates too"
_CARTPOLE_COMMON = dict(
    family="cartpole",
    plant="mpc_bridge.dynamics.cartpole:PLANT",
    constraints=_cartpole_constraints,
    constraint_notes=_CARTPOLE_NOTES,
    termination_factory=_cartpole_termination,
    success_fn=_survived_time_limit,
)
_BUILTIN = (
    EnvSpec(
        id="CartPole-v1", threshold=475.0, scale_fn=_scale_cartpole, scale_factors=("masspole", "length", "gain"),
        notes="500-step time limit; success = ran to it. gain scales force_mag (the +-10 N push).",
        **_CARTPOLE_COMMON,
    ),
    EnvSpec(
        id="CartPole-v0", threshold=195.0, scale_fn=_scale_cartpole, scale_factors=("masspole", "length", "gain"),
        notes="200-step time limit (the paper's); success = ran to it. gain scales force_mag.",
        **_CARTPOLE_COMMON,
    ),
    EnvSpec(
        id="mpc_bridge/CartPoleContinuous-v0", threshold=475.0, scale_fn=_scale_cartpole_continuous,
        scale_factors=("masspole", "length", "gain"),
        notes="CartPole-v1 with a force in [-10, 10] N, 500-step time limit; gain wraps the env in ActuatorGain "
              "(the 10 N bound stays).",
        **{**_CARTPOLE_COMMON, "constraint_notes": _CARTPOLE_NOTES + "; |F| <= 10 N (the env clips)",
           "plant": "mpc_bridge.dynamics.cartpole:PLANT_CONTINUOUS"},
    ),
    EnvSpec(
        id="Pendulum-v1", family="pendulum", threshold=-200.0, plant="mpc_bridge.dynamics.pendulum:PLANT",
        constraints=None,
        constraint_notes="|u| <= 2 N m (max_torque) and |theta_dot| <= 8 rad/s: the env clips both, so no step "
                         "can violate them and nothing is counted",
        termination_factory=_never_termination, success_fn=_pendulum_upright_at_end,
        scale_fn=_scale_pendulum, scale_factors=("m", "l", "gain"),
        notes="Only truncates (200 steps). Success = upright at the end (|theta| < 0.1 rad, |theta_dot| < 0.5 "
              "rad/s). gain wraps the env in ActuatorGain: the command is scaled, then clipped to max_torque.",
    ),
    EnvSpec(
        id="Humanoid-v5", family="humanoid", threshold=1500.0, termination_factory=_humanoid_termination,
        constraint_notes="none stated (unhealthy torso height terminates)",
        notes="Needs mujoco; 348-D observation, obs[0] the torso height.",
    ),
    EnvSpec(
        id="mpc_bridge/UAVObstacle-v0", family="uav", threshold=None, success_threshold=0.9,
        plant="mpc_bridge.envs.uav:PLANT",
        constraints=_uav_constraints,
        constraint_notes="keep out of the obstacle: d_ou >= R (info['collision']); altitude in [z_min, z_max] "
                         "(the env clips); speed <= v_max (the env clips)",
        termination_factory=_uav_termination, success_fn=_uav_success,
        scale_fn=_scale_uav, scale_factors=("gain", "obstacle_speed"),
        notes="SPEC 8 bar: success >= 0.9 on evaluation_scenarios(20, 0) AND a mean evaluation return above the "
              "best constant action's (measure that baseline per study; no fixed return threshold). Success = "
              "arrival with no collision step. gain scales v0 and v_max together; obstacle_speed plays the "
              "obstacle's trajectory that many times faster (same position at t = 0).",
    ),
    EnvSpec(
        id="mpc_bridge/LinearQuadratic-v0", family="lq", threshold=None, constraints=_lq_constraints,
        constraint_notes="x_min <= x <= x_max (info['violation']); u_min <= u <= u_max (the env clips)",
        termination_factory=_lq_termination,
        notes="Truncates itself at max_steps; terminates on leaving the state box with state_bounds='terminate'.",
    ),
    EnvSpec(
        id="CliffWalking-v1", family="cliffwalking", threshold=-13.0, step_cap=100,
        termination_factory=_cliff_termination, success_fn=_reached_goal,
        constraint_notes="the cliff: stepping in costs -100 and returns to the start (not observable from "
                         "(obs, info), so nothing is counted)",
        notes="No time limit: a greedy evaluation is capped at 100 steps (the tabular eval_max_steps). "
              "-13 is the optimal return.",
    ),
)
for _spec in _BUILTIN:
    register_env_spec(_spec)
del _spec
