"""Settings of the UAV dynamic obstacle avoidance environment (SPEC section 6).

Every number the environment uses lives in :class:`UAVConfig`. Geometry fields default to ``None``,
which means "the preset's value": ``preset="3m"`` is the default 3 m corridor of the authors' released
code, ``preset="10m"`` the paper's 10 m scale (obstacle radius 1.5 m). Explicit values always win.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from mpc_bridge.checks import check_choice, check_positive

__all__ = ["UAVConfig", "PRESETS", "ACTION_MODES", "OBSTACLE_SHAPES"]

#: Allowed ``action_mode`` values.
ACTION_MODES = ("ifds", "velocity")
#: Allowed ``obstacle_shape`` values.
OBSTACLE_SHAPES = ("cylinder", "sphere")

_BASE_START = (-1.5, 0.0, 0.8)
_BASE_GOAL = (1.5, 0.0, 0.8)
_TEN_START = (0.0, 2.0, 5.0)
_TEN_GOAL = (10.0, 10.0, 5.5)


def _preset_values(name: str) -> dict[str, Any]:
    """The geometry and speed values of preset ``name`` (``"3m"`` or ``"10m"``)."""
    if name == "3m":
        return {
            "start": _BASE_START,
            "goal": _BASE_GOAL,
            "obstacle_radius": 0.2,
            "uav_radius": 0.1,
            "threat_distance": 0.4,
            "arrival_distance": 0.1,
            "v0": 0.2,
            "v_max": 0.5,
            "dt": 0.4,
            "z_min": 0.2,
            "z_max": 2.5,
            "max_obstacle_speed": 0.3,
            "length_scale": 1.0,
        }
    # 10 m preset: the given values, every other length and speed scaled by |p_e - p_s| / 3.
    s = math.dist(_TEN_START, _TEN_GOAL) / 3.0
    return {
        "start": _TEN_START,
        "goal": _TEN_GOAL,
        "obstacle_radius": 1.5,
        "uav_radius": 0.1 * s,
        "threat_distance": 0.4 * s,
        "arrival_distance": 0.2,
        "v0": 1.0,
        "v_max": 0.5 * s,
        "dt": 0.1,
        "z_min": 0.2 * s,
        "z_max": 2.5 * s,
        "max_obstacle_speed": 0.3 * s,
        "length_scale": s,
    }


#: Names of the presets, with their values (fields left ``None`` take these).
PRESETS = {name: _preset_values(name) for name in ("3m", "10m")}


@dataclass(frozen=True)
class UAVConfig:
    """Configuration of ``mpc_bridge/UAVObstacle-v0`` (frozen, validated on construction).

    Fields set to ``None`` take the value of ``preset``; after construction every field holds a value.
    ``gymnasium.make("mpc_bridge/UAVObstacle-v0", **fields)`` overrides any field.
    """

    preset: str = "3m"
    """Which preset fills the ``None`` fields: ``"3m"`` (default corridor) or ``"10m"`` (paper scale)."""
    start: tuple[float, float, float] | None = None
    """Nominal start ``p_s`` (m); training and evaluation starts are jittered around it."""
    goal: tuple[float, float, float] | None = None
    """Goal ``p_e`` (m)."""
    obstacle_radius: float | None = None
    """Obstacle radius ``rho_o`` (m); 0.2 (3m) or 1.5 (10m)."""
    uav_radius: float | None = None
    """UAV radius ``rho_u`` (m); the collision radius is ``R = rho_o + rho_u``."""
    threat_distance: float | None = None
    """Threat distance ``d_thr`` (m): the threat term of equ21 acts while ``d_ou < R + d_thr``."""
    arrival_distance: float | None = None
    """Arrival distance ``d_com`` (m): ``d_eu < d_com`` ends the episode with the bonus ``r_c``."""
    v0: float | None = None
    """Nominal speed ``V0`` (m/s) of the initial flow field."""
    v_max: float | None = None
    """Speed limit (m/s) applied to every requested velocity."""
    dt: float | None = None
    """Step length (s); step k happens at ``t_k = k dt``."""
    z_min: float | None = None
    """Lowest altitude (m); positions are clipped to ``[z_min, z_max]``."""
    z_max: float | None = None
    """Highest altitude (m)."""
    max_obstacle_speed: float | None = None
    """Largest obstacle speed (m/s) of the scenario family (0.3 m/s at the 3 m scale)."""
    length_scale: float | None = None
    """Factor applied to the scenario family's distances and speeds (1 for 3m, ``|p_e - p_s|/3`` for 10m)."""
    obstacle_height: float | None = None
    """Obstacle centre height ``z_o`` (m); ``None``: the mean of the start and goal heights (0.8 m at 3m)."""
    obstacle_shape: str = "cylinder"
    """``"cylinder"`` (vertical, infinitely tall; horizontal distances) or ``"sphere"`` (3-D distances)."""
    max_steps: int = 500
    """Truncation after this many steps (a time limit, never a terminal state)."""
    action_mode: str = "ifds"
    """``"ifds"``: the action is the flow-field parameters ``(rho0, sigma0, theta)``; ``"velocity"``: the
    action times ``v_max`` is a commanded velocity."""
    collision_terminates: bool = False
    """End the episode at the first collision step, adding ``-r_t`` to its reward."""
    heading_in_obs: bool = False
    """Append the unit previous displacement to the 9-D state of equ18 (12-D observation; zero at reset; after
    a step with no horizontal displacement it keeps the last reference direction the kinematic limits use)."""
    r_a: float = 1.0
    """Constant collision penalty of equ20."""
    r_c: float = 3.0
    """Arrival bonus of equ20 (the paper's "r_b = 3")."""
    r_d: float = 0.3
    """Constant threat penalty of equ21."""
    r_t: float = 100.0
    """Extra penalty of a terminating collision (only with ``collision_terminates=True``)."""
    param_low: float = 0.1
    """Flow-field parameter at action -1 (``action_mode="ifds"``)."""
    param_high: float = 3.0
    """Flow-field parameter at action +1 (``action_mode="ifds"``)."""
    flow_lambda: float = 8.0
    """Decay ``lambda`` of the obstacle-velocity term ``v_p = exp(-Gamma/lambda) v_o``."""
    max_yaw_change_deg: float = 10.0
    """Largest yaw change per step (degrees) relative to the previous displacement."""
    max_climb_change_deg: float = 10.0
    """Largest climb-angle change per step (degrees)."""
    max_climb_deg: float = 75.0
    """Largest climb angle (degrees) in either direction."""
    min_turn_speed_factor: float = 0.05
    """Floor of the turn slow-down factor ``max(cos phi, min_turn_speed_factor)``."""

    def __post_init__(self) -> None:
        check_choice("preset", self.preset, PRESETS)
        base = PRESETS[self.preset]
        for name, value in base.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name in ("start", "goal"):
            vec = getattr(self, name)
            try:
                vec = tuple(float(v) for v in vec)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{name} must be a sequence of 3 numbers, got {vec!r}") from exc
            if len(vec) != 3 or not all(math.isfinite(v) for v in vec):
                raise ValueError(f"{name} must be 3 finite numbers (x, y, z) in m, got {vec!r}")
            object.__setattr__(self, name, vec)
        positive = (
            "obstacle_radius", "uav_radius", "threat_distance", "arrival_distance", "v0", "v_max", "dt",
            "max_obstacle_speed", "length_scale", "param_low", "param_high", "flow_lambda", "max_yaw_change_deg",
            "max_climb_change_deg", "max_climb_deg", "min_turn_speed_factor",
        )  # fmt: skip
        for name in positive:
            check_positive(name, getattr(self, name))
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("r_a", "r_c", "r_d", "r_t"):
            check_positive(name, getattr(self, name), strict=False)
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("z_min", "z_max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number (m), got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.z_min >= self.z_max:
            raise ValueError(f"z_min must be below z_max, got z_min={self.z_min}, z_max={self.z_max}")
        if self.obstacle_height is None:
            object.__setattr__(self, "obstacle_height", 0.5 * (self.start[2] + self.goal[2]))
        elif isinstance(self.obstacle_height, bool) or not isinstance(self.obstacle_height, (int, float)):
            raise ValueError(f"obstacle_height must be a number (m) or None, got {self.obstacle_height!r}")
        object.__setattr__(self, "obstacle_height", float(self.obstacle_height))
        for name in ("start", "goal"):
            z = getattr(self, name)[2]
            if not self.z_min <= z <= self.z_max:
                raise ValueError(f"{name} height must lie in [z_min, z_max] = [{self.z_min}, {self.z_max}], got {z}")
        if math.dist(self.start, self.goal) <= self.arrival_distance:
            raise ValueError("start and goal must be further apart than arrival_distance")
        check_positive("max_steps", self.max_steps, integer=True)
        check_choice("action_mode", self.action_mode, ACTION_MODES)
        check_choice("obstacle_shape", self.obstacle_shape, OBSTACLE_SHAPES)
        for name in ("collision_terminates", "heading_in_obs"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.param_low >= self.param_high:
            raise ValueError(f"param_low must be below param_high, got {self.param_low} >= {self.param_high}")
        if self.min_turn_speed_factor > 1:
            raise ValueError(f"min_turn_speed_factor must be in (0, 1], got {self.min_turn_speed_factor}")
        if self.max_climb_deg >= 90:
            raise ValueError(f"max_climb_deg must be in (0, 90), got {self.max_climb_deg}")

    @property
    def collision_radius(self) -> float:
        """``R = rho_o + rho_u`` (m): the UAV collides while ``d_ou < R``."""
        return self.obstacle_radius + self.uav_radius

    @property
    def obs_dim(self) -> int:
        """Length of the observation: 9 (equ18) or 12 with ``heading_in_obs``."""
        return 12 if self.heading_in_obs else 9

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all fields (what ``gymnasium.make`` accepts as overrides)."""
        return tuple(f.name for f in fields(cls))
