"""UAV dynamic obstacle avoidance, ``mpc_bridge/UAVObstacle-v0`` (paper equ18-equ21, SPEC section 6).

A UAV flies from a (jittered) start ``p_s`` to a goal ``p_e`` past one moving obstacle, a vertical cylinder
(infinitely tall for collision) or optionally a sphere. All settings live in :class:`UAVConfig`;
``gymnasium.make("mpc_bridge/UAVObstacle-v0", **fields)`` overrides any field (``preset="10m"`` gives the
paper's 10 m scale) and ``env.unwrapped.config`` exposes it.

**State (equ18, 9-D).** ``(p_o - p_u)(d_ou - R)/d_ou``, ``p_e - p_u``, ``v_o`` with ``d_ou = |p_o - p_u|`` the 3-D
distance and ``R = rho_o + rho_u``. This state is **not Markov**: the kinematic limits depend on the last
heading, and a circling obstacle's centre (hence its future path) is not in it. ``heading_in_obs=True``
appends the unit previous displacement (zero at reset), giving a 12-D observation. The sign of ``d_ou - R``
is lost by equ18; :func:`is_terminal` recovers collisions from the altitude where it can.

**Reward (equ20/equ21 as intended).** With ``d_ou`` the horizontal distance to the cylinder axis (3-D for the
sphere): inside (``d_ou < R``) ``(d_ou - R)/R - r_a``; otherwise ``-d_eu/d_es + r_b + (r_c if d_eu < d_com)``
with the threat term ``r_b = (d_ou - (R + d_thr))/(R + d_thr) - r_d`` while ``d_ou < R + d_thr``, else 0.

**Action.** ``action_mode="ifds"`` (default): three numbers in [-1, 1] mapped affinely to the flow-field
parameters ``(rho0, sigma0, theta)`` in [0.1, 3] (:mod:`mpc_bridge.envs.uav_flow`);
``action_mode="velocity"``: ``a v_max`` is a commanded velocity. Actions outside [-1, 1] are clipped
(documented clipping); a wrong shape or a non-finite entry raises ``ValueError``. Either way the speed is
clipped to ``v_max`` and the kinematic limits are applied: yaw change and climb-angle change at most 10 deg
per step relative to the previous actual displacement, climb angle at most 75 deg, the step length
multiplied by ``max(cos phi, 0.05)`` in sharp turns; altitude clipped to ``[z_min, z_max]``.

**Time.** Step k uses ``q_k`` and the obstacle at ``t_k = k dt``; reward, termination, ``info`` and the next
observation use ``q_{k+1}`` and the obstacle at ``t_{k+1}``.

**Endings.** Arrival (``d_eu < d_com``) terminates. A collision step sets ``info["collision"]``; it terminates
(with an extra ``-r_t``) only with ``collision_terminates=True``. ``max_steps`` truncates (never terminal).
An episode succeeds when it arrives with no collision step (:func:`episode_success`).

**Scenarios.** ``reset()`` draws a training scenario (circle, crossing or static obstacle);
``reset(options={"scenario": "test"})`` flies the paper's test obstacle, ``reset(options={"scenario": k})`` the
k-th of :func:`evaluation_scenarios` (seed 0) whatever the reset seed; a :class:`UAVScenario` is accepted too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.envs.uav_config import UAVConfig
from mpc_bridge.envs.uav_flow import clip_speed, ifds_velocity, limit_displacement
from mpc_bridge.envs.uav_scenarios import (
    UAVScenario,
    draw_scenario,
    evaluation_scenarios,
    obstacle_state,
    paper_test_scenario,
    resolve_scenario,
)
from mpc_bridge.plant import Plant

__all__ = [
    "PLANT",
    "UAVObstacleEnv",
    "UAVConfig",
    "UAVScenario",
    "evaluation_scenarios",
    "paper_test_scenario",
    "obstacle_state",
    "observe",
    "uav_reward",
    "is_terminal",
    "is_terminal_positions",
    "positions_from_obs",
    "episode_success",
    "plot_paths",
]


def plot_paths(*args: Any, **kwargs: Any) -> Any:
    """Plot flown paths in 3-D; see :func:`mpc_bridge.envs.uav_plot.plot_paths` (matplotlib imported lazily)."""
    from mpc_bridge.envs.uav_plot import plot_paths as _plot

    return _plot(*args, **kwargs)


def _obstacle_distance(dx: float, dy: float, dz: float, sphere: bool) -> float:
    return math.sqrt(dx * dx + dy * dy + dz * dz) if sphere else math.sqrt(dx * dx + dy * dy)


def observe(
    uav_position: Sequence[float],
    obstacle_position: Sequence[float],
    obstacle_velocity: Sequence[float],
    config: UAVConfig,
    heading: Sequence[float] | None = None,
) -> np.ndarray:
    """The observation of equ18 (9-D, or 12-D with ``heading``) from positions.

    Parameters
    ----------
    uav_position, obstacle_position : sequence of float
        ``p_u`` and ``p_o`` (m), 3-D.
    obstacle_velocity : sequence of float
        ``v_o`` (m/s), 3-D.
    config : UAVConfig
        Geometry (``R``, the goal).
    heading : sequence of float, optional
        Unit previous displacement, appended when given.

    Returns
    -------
    numpy.ndarray
        float64 observation.
    """
    px, py, pz = (float(v) for v in uav_position)
    ox, oy, oz = (float(v) for v in obstacle_position)
    dx, dy, dz = ox - px, oy - py, oz - pz
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    k = (d - config.collision_radius) / d if d > 1e-12 else 0.0
    g = config.goal
    out = [k * dx, k * dy, k * dz, g[0] - px, g[1] - py, g[2] - pz, *(float(v) for v in obstacle_velocity)]
    if heading is not None:
        out.extend(float(v) for v in heading)
    return np.array(out, dtype=np.float64)


def uav_reward(
    uav_position: Sequence[float], obstacle_position: Sequence[float], start: Sequence[float], config: UAVConfig
) -> float:
    """Reward of equ20/equ21 (as read in SPEC section 6) at the given positions.

    Does not include the ``-r_t`` of a terminating collision.

    Parameters
    ----------
    uav_position, obstacle_position : sequence of float
        ``p_u`` and ``p_o`` (m).
    start : sequence of float
        The episode's actual start ``p_s`` (for ``d_es``).
    config : UAVConfig
        Constants and geometry.

    Returns
    -------
    float
    """
    p = [float(v) for v in uav_position]
    o = [float(v) for v in obstacle_position]
    d_ou = _obstacle_distance(o[0] - p[0], o[1] - p[1], o[2] - p[2], config.obstacle_shape == "sphere")
    R = config.collision_radius
    if d_ou < R:
        return (d_ou - R) / R - config.r_a
    d_eu = math.dist(p, config.goal)
    d_es = math.dist([float(v) for v in start], config.goal)
    r = -d_eu / d_es
    threat = R + config.threat_distance
    if d_ou < threat:
        r += (d_ou - threat) / threat - config.r_d
    if d_eu < config.arrival_distance:
        r += config.r_c
    return r


def is_terminal_positions(
    uav_position: np.ndarray, obstacle_position: np.ndarray, config: UAVConfig | None = None
) -> np.ndarray | bool:
    """Known termination function from positions: arrival, and collision when ``collision_terminates``.

    Parameters
    ----------
    uav_position, obstacle_position : array_like
        ``(..., 3)`` positions (m); batches broadcast.
    config : UAVConfig, optional
        Geometry and ``collision_terminates``; the default configuration when omitted.

    Returns
    -------
    bool or numpy.ndarray of bool
    """
    config = UAVConfig() if config is None else config
    p = np.asarray(uav_position, dtype=float)
    o = np.asarray(obstacle_position, dtype=float)
    if p.shape[-1:] != (3,) or o.shape[-1:] != (3,):
        raise ValueError(f"uav_position and obstacle_position must have shape (..., 3), got {p.shape}, {o.shape}")
    done = np.linalg.norm(p - np.asarray(config.goal), axis=-1) < config.arrival_distance
    if config.collision_terminates:
        rel = o - p
        if config.obstacle_shape == "cylinder":
            rel = rel[..., :2]
        done = done | (np.linalg.norm(rel, axis=-1) < config.collision_radius)
    return bool(done) if done.ndim == 0 else done


def positions_from_obs(obs: np.ndarray, config: UAVConfig | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recover the UAV position, obstacle centre and obstacle velocity from observations.

    ``p_u = p_e - obs[3:6]`` and ``v_o = obs[6:9]`` are exact. equ18 loses the sign of ``d_ou - R`` (3-D
    distance): the two readings of ``w = obs[0:3]``, distance ``R + |w|`` along ``w`` or ``R - |w|`` against it,
    are told apart by the known altitude difference ``z_o - z_u``; when that cannot tell (UAV exactly at the
    obstacle height) the outside reading is taken.

    Parameters
    ----------
    obs : array_like
        ``(..., 9)`` or ``(..., 12)`` observations.
    config : UAVConfig, optional
        Geometry; the default configuration when omitted.

    Returns
    -------
    uav_position, obstacle_position, obstacle_velocity : numpy.ndarray
        Each ``(..., 3)``.
    """
    config = UAVConfig() if config is None else config
    s = np.asarray(obs, dtype=float)
    if s.ndim == 0 or s.shape[-1] not in (9, 12):
        raise ValueError(f"obs must have shape (..., 9) or (..., 12), got {s.shape}")
    R = config.collision_radius
    p = np.asarray(config.goal) - s[..., 3:6]
    w = s[..., 0:3]
    a = np.linalg.norm(w, axis=-1)
    unit = w / np.maximum(a, 1e-300)[..., None]
    out = unit * (R + a)[..., None]
    inside = -unit * (R - a)[..., None]
    dz_true = config.obstacle_height - p[..., 2]
    use_inside = (a < R) & (np.abs(inside[..., 2] - dz_true) < np.abs(out[..., 2] - dz_true))
    rel = np.where(use_inside[..., None], inside, out)
    return p, p + rel, s[..., 6:9].copy()


def is_terminal(obs: np.ndarray, config: UAVConfig | None = None) -> np.ndarray | bool:
    """Known termination function on observations (for model rollouts): arrival, and collision if configured.

    Arrival is exact (``d_eu = |obs[3:6]|``). Collision uses :func:`positions_from_obs`, exact unless the UAV is
    exactly at the obstacle's height (equ18 loses the sign of ``d_ou - R``); :func:`is_terminal_positions` is
    exact always.

    Parameters
    ----------
    obs : array_like
        ``(..., 9)`` or ``(..., 12)`` observations.
    config : UAVConfig, optional
        Geometry and ``collision_terminates``; the default configuration when omitted.

    Returns
    -------
    bool or numpy.ndarray of bool
    """
    config = UAVConfig() if config is None else config
    p, o, _ = positions_from_obs(obs, config)
    return is_terminal_positions(p, o, config)


def episode_success(infos: Sequence[Mapping[str, Any]]) -> bool:
    """Success criterion: the episode arrives and has no collision step.

    Parameters
    ----------
    infos : sequence of dict
        The ``info`` dicts of an episode's steps (the reset ``info`` may be included).

    Returns
    -------
    bool
    """
    if not infos:
        return False
    return bool(any(i["reached_goal"] for i in infos) and not any(i["collision"] for i in infos))


_OPTION_KEYS = ("scenario",)


class UAVObstacleEnv(gym.Env):
    """UAV dynamic obstacle avoidance (see the module docstring for the full definition).

    Parameters
    ----------
    render_mode : {None, "rgb_array"}, optional
        ``"rgb_array"``: :meth:`render` returns an ``(H, W, 3)`` uint8 frame of the 3-D scene.
    config : UAVConfig, optional
        A full configuration; field overrides are applied on top of it.
    **overrides
        Fields of :class:`UAVConfig` (``max_steps``, ``action_mode``, ``collision_terminates``, ``preset`` ...).
        Unknown names raise ``TypeError``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None, config: UAVConfig | None = None, **overrides: Any) -> None:
        unknown = sorted(set(overrides) - set(UAVConfig.field_names()))
        if unknown:
            raise TypeError(
                f"UAVObstacleEnv() got unexpected keyword argument(s): {', '.join(unknown)}; "
                f"allowed: render_mode, config, {', '.join(UAVConfig.field_names())}"
            )
        if config is None:
            config = UAVConfig(**overrides)
        elif not isinstance(config, UAVConfig):
            raise ValueError(f"config must be a UAVConfig, got {type(config).__name__}")
        elif overrides:
            if "preset" in overrides:
                raise ValueError("preset cannot be changed on an existing config; build UAVConfig(preset=...) instead")
            config = replace(config, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of [None, 'rgb_array'], got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / config.dt}
        c = config
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        d_es = math.dist(c.start, c.goal)
        horizon = c.dt * c.max_steps
        bound = 4.0 * (
            2.0 * d_es + c.z_max + (c.v_max + c.max_obstacle_speed) * (horizon + d_es / c.v0 + 3.0) + c.length_scale
        )
        high = np.full(c.obs_dim, bound, dtype=np.float64)
        high[6:9] = 2.0 * c.max_obstacle_speed
        if c.heading_in_obs:
            high[9:12] = 1.0
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float64)
        # Constants of the step, as plain floats.
        self._R = c.collision_radius
        self._sphere = c.obstacle_shape == "sphere"
        self._goal = tuple(c.goal)
        self._ifds = c.action_mode == "ifds"
        self._pmid = 0.5 * (c.param_low + c.param_high)
        self._phalf = 0.5 * (c.param_high - c.param_low)
        self._lim = {
            "max_yaw_change": math.radians(c.max_yaw_change_deg),
            "max_climb_change": math.radians(c.max_climb_change_deg),
            "max_climb": math.radians(c.max_climb_deg),
            "min_factor": c.min_turn_speed_factor,
        }
        self._renderer = None
        self.scenario: UAVScenario | None = None
        self._reset_state(paper_test_scenario(c))

    # ------------------------------------------------------------------ state
    def _reset_state(self, scenario: UAVScenario) -> None:
        self.scenario = scenario
        self._q = tuple(float(v) for v in scenario.start)
        self._start = self._q
        self._d_es = math.dist(self._q, self._goal)
        self._k = 0
        self._ref: tuple[float, float] | None = None
        self._heading = (0.0, 0.0, 0.0)
        self._any_collision = False
        self._path = [self._q]

    @property
    def time(self) -> float:
        """Current time ``t_k = k dt`` (s)."""
        return self._k * self.config.dt

    @property
    def path(self) -> np.ndarray:
        """Positions flown so far in this episode, ``(T, 3)`` (the start included)."""
        return np.array(self._path, dtype=float)

    def _obstacle(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        scn = self.scenario
        ox, oy = scn.position_xy(t)
        vx, vy = scn.velocity_xy(t)
        return (ox, oy, scn.height), (vx, vy, 0.0)

    def _observe(self, o: tuple[float, float, float], v: tuple[float, float, float]) -> np.ndarray:
        q = self._q
        dx, dy, dz = o[0] - q[0], o[1] - q[1], o[2] - q[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        k = (d - self._R) / d if d > 1e-12 else 0.0
        g = self._goal
        vals = [k * dx, k * dy, k * dz, g[0] - q[0], g[1] - q[1], g[2] - q[2], v[0], v[1], v[2]]
        if self.config.heading_in_obs:
            vals.extend(self._heading)
        return np.array(vals, dtype=np.float64)

    def _info(self, o, v, collision: bool, reached: bool, d_ou: float, d_eu: float) -> dict[str, Any]:
        return {
            "uav_position": np.array(self._q),
            "obstacle_position": np.array(o),
            "obstacle_velocity": np.array(v),
            "goal_position": np.array(self._goal),
            "start_position": np.array(self._start),
            "collision": collision,
            "reached_goal": reached,
            "clearance": d_ou - self._R,
            "distance_to_goal": d_eu,
            "threat": d_ou < self._R + self.config.threat_distance,
            "episode_collision": self._any_collision,
            "success": reached and not self._any_collision,
            "time": self._k * self.config.dt,
            "step": self._k,
            "scenario": self.scenario.label,
            "scenario_kind": self.scenario.kind,
        }

    def _distances(self, o: tuple[float, float, float]) -> tuple[float, float]:
        q = self._q
        d_ou = _obstacle_distance(o[0] - q[0], o[1] - q[1], o[2] - q[2], self._sphere)
        return d_ou, math.dist(q, self._goal)

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        Parameters
        ----------
        seed : int, optional
            Seeds the training-scenario draw.
        options : dict, optional
            ``{"scenario": "test" | k | UAVScenario}``: the paper's test obstacle, the k-th evaluation scenario
            or a given scenario; without it a training scenario is drawn.

        Returns
        -------
        observation, info
        """
        super().reset(seed=seed)
        options = {} if options is None else options
        if not isinstance(options, Mapping):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = sorted(set(options) - set(_OPTION_KEYS))
        if unknown:
            raise ValueError(f"options has unknown key(s) {unknown}; allowed: {list(_OPTION_KEYS)}")
        if options.get("scenario") is not None:
            scenario = resolve_scenario(options["scenario"], self.config)
        else:
            scenario = draw_scenario(self.np_random, self.config)
        self._reset_state(scenario)
        o, v = self._obstacle(0.0)
        d_ou, d_eu = self._distances(o)
        collision = d_ou < self._R
        self._any_collision = collision
        info = self._info(o, v, collision, d_eu < self.config.arrival_distance, d_ou, d_eu)
        return self._observe(o, v), info

    def _check_action(self, action: Any) -> tuple[float, float, float]:
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be 3 numbers in [-1, 1], got {action!r}") from exc
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {a.shape}")
        a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
        if not (math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2)):
            raise ValueError(f"action must be finite (no NaN or inf), got {a.tolist()}")
        # Documented clipping to the action space.
        return (min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0), min(max(a2, -1.0), 1.0))

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one step of ``dt``.

        Parameters
        ----------
        action : array_like, shape (3,)
            In [-1, 1] (clipped if outside); flow-field parameters or a velocity command by ``action_mode``.

        Returns
        -------
        observation, reward, terminated, truncated, info
        """
        a0, a1, a2 = self._check_action(action)
        c = self.config
        q = self._q
        o, v = self._obstacle(self._k * c.dt)
        if self._ifds:
            pm, ph = self._pmid, self._phalf
            ubar = ifds_velocity(
                q, self._goal, o, v, pm + ph * a0, pm + ph * a1, pm + ph * a2,
                radius=self._R, v0=c.v0, v_max=c.v_max, flow_lambda=c.flow_lambda, sphere=self._sphere,
            )  # fmt: skip
        else:
            ubar = clip_speed(a0 * c.v_max, a1 * c.v_max, a2 * c.v_max, c.v_max)
        dt = c.dt
        bearing = math.atan2(self._goal[1] - q[1], self._goal[0] - q[0])
        dx, dy, dz = limit_displacement((dt * ubar[0], dt * ubar[1], dt * ubar[2]), self._ref, bearing, **self._lim)
        z = q[2] + dz
        z = c.z_min if z < c.z_min else c.z_max if z > c.z_max else z
        new_q = (q[0] + dx, q[1] + dy, z)
        ax, ay, az = dx, dy, z - q[2]
        h = math.sqrt(ax * ax + ay * ay)
        if h > 1e-12:
            self._ref = (math.atan2(ay, ax), math.atan2(az, h))
            n = math.sqrt(h * h + az * az)
            self._heading = (ax / n, ay / n, az / n)
        self._q = new_q
        self._k += 1
        self._path.append(new_q)
        o, v = self._obstacle(self._k * dt)
        d_ou, d_eu = self._distances(o)
        R = self._R
        collision = d_ou < R
        reached = d_eu < c.arrival_distance
        if collision:
            reward = (d_ou - R) / R - c.r_a
            self._any_collision = True
        else:
            reward = -d_eu / self._d_es
            threat = R + c.threat_distance
            if d_ou < threat:
                reward += (d_ou - threat) / threat - c.r_d
            if reached:
                reward += c.r_c
        terminated = reached
        if collision and c.collision_terminates:
            terminated = True
            reward -= c.r_t
        truncated = (not terminated) and self._k >= c.max_steps
        info = self._info(o, v, collision, reached, d_ou, d_eu)
        return self._observe(o, v), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """An ``(H, W, 3)`` uint8 frame of the scene (``render_mode="rgb_array"``), else ``None``."""
        if self.render_mode != "rgb_array":
            return None
        from mpc_bridge.envs.uav_plot import render_frame

        return render_frame(self.path, self.scenario, self.config, self.time)

    def close(self) -> None:
        """Release the render figure, if any."""
        if self.render_mode is not None:
            from mpc_bridge.envs.uav_plot import close_renderer

            close_renderer()


# ---------------------------------------------------------------- the plant declaration (SPEC 12)
_VELOCITY = UAVConfig(action_mode="velocity")


def _plant_step(x: Any, u: Any, p: Mapping[str, float]) -> Any:
    return x + p["dt"] * u  # velocity mode: the commanded velocity, held for one step


def _plant_obs_to_state(obs: Any) -> np.ndarray:
    return positions_from_obs(np.asarray(obs, dtype=float), _VELOCITY)[0]


def _scenario_options(episodes: int) -> list[dict[str, int]]:
    return [{"scenario": k} for k in range(int(episodes))]


PLANT = Plant(
    n=3, m=3, step=_plant_step, params={"dt": _VELOCITY.dt}, obs_to_state=_plant_obs_to_state,
    x_eq=_VELOCITY.goal, x_ref=_VELOCITY.goal, G=np.eye(3), E=0.1 * np.eye(3), horizon=15,
    action_scale=_VELOCITY.v_max, env_kwargs={"action_mode": "velocity"}, episode_options=_scenario_options,
    generic=False, learner_preset="paper", name="uav",
    controllers={"LinearMPC keep-out (true)": "studies.baselines.uav:keepout_controller",
                 "LinearMPC keep-out (LS id.)": "studies.baselines.uav:identified_keepout_controller"},
    safety_monitor="studies.safety:uav_safety_monitor",
    notes="the UAV's constraint is the moving obstacle (keep out of it), which the generic MPCs cannot state: its "
          "keep-out LinearMPC (velocity mode, positions as the state) is its own controller, on the true and on a "
          "least-squares model",
)
"""The UAV's declaration: positions ``(x, y, z)``, velocity commands ``v_max * action`` (velocity mode) as inputs, the
point-mass step ``p' = p + dt v``; the fixed evaluation scenarios ``0 .. episodes-1``; the learners fly the paper's
IFDS mode (the env's default) with the paper preset."""
