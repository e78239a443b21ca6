"""Obstacle scenarios of the UAV environment: the training family, the fixed evaluation list, the test obstacle.

Every scenario moves its obstacle at height ``z_o`` along

``p_o(t) = c + r (cos(w t + phi), sin(w t + phi)) + v (t - t0)``,

which covers circles (``v = 0``), straight crossings (``r = 0``) and static obstacles (``r = 0, v = 0``), so a
controller can predict the obstacle path with :func:`obstacle_state` at any time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mpc_bridge.envs.uav_config import UAVConfig

__all__ = [
    "KINDS",
    "UAVScenario",
    "draw_scenario",
    "evaluation_scenarios",
    "obstacle_state",
    "resolve_scenario",
    "paper_test_scenario",
]

#: Kinds of the training family, each drawn with probability 1/3.
KINDS = ("circle", "crossing", "static")


@dataclass(frozen=True)
class UAVScenario:
    """One episode's obstacle motion and jittered start.

    Attributes
    ----------
    kind : str
        ``"circle"``, ``"crossing"``, ``"static"`` or ``"test"`` (the paper's test obstacle).
    label : str or int
        Where it came from: ``"train"`` (a training reset), ``k`` (the k-th evaluation scenario), ``"test"``.
    start : tuple of float
        The episode's actual start ``p_s`` (m), 3-D.
    centre : tuple of float
        ``c`` (m), horizontal.
    radius : float
        ``r`` (m), the circling radius (0 for crossings and static obstacles).
    omega : float
        ``w`` (rad/s), signed angular rate.
    phase : float
        ``phi`` (rad).
    velocity : tuple of float
        ``v`` (m/s), horizontal drift of a crossing.
    t0 : float
        ``t0`` (s): a crossing passes ``c`` at ``t = t0``.
    height : float
        ``z_o`` (m), the obstacle centre height.
    """

    kind: str
    label: str | int
    start: tuple[float, float, float]
    centre: tuple[float, float]
    radius: float = 0.0
    omega: float = 0.0
    phase: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)
    t0: float = 0.0
    height: float = 0.8

    def position_xy(self, t: float) -> tuple[float, float]:
        """Horizontal obstacle position at time ``t`` (s), as plain floats (fast path of the env)."""
        ang = self.omega * t + self.phase
        dt = t - self.t0
        return (
            self.centre[0] + self.radius * math.cos(ang) + self.velocity[0] * dt,
            self.centre[1] + self.radius * math.sin(ang) + self.velocity[1] * dt,
        )

    def velocity_xy(self, t: float) -> tuple[float, float]:
        """Horizontal obstacle velocity at time ``t`` (s), as plain floats."""
        ang = self.omega * t + self.phase
        rw = self.radius * self.omega
        return (-rw * math.sin(ang) + self.velocity[0], rw * math.cos(ang) + self.velocity[1])


def obstacle_state(scenario: UAVScenario, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle centre position and velocity at time(s) ``t``.

    Parameters
    ----------
    scenario : UAVScenario
        The scenario (e.g. ``env.unwrapped.scenario`` or an entry of :func:`evaluation_scenarios`).
    t : float or array_like
        Time(s) in s; step k of an episode happens at ``t = k dt``.

    Returns
    -------
    position, velocity : numpy.ndarray
        Shape ``(3,)`` for a scalar ``t``, ``(T, 3)`` for ``T`` times; the vertical velocity is 0.
    """
    if not isinstance(scenario, UAVScenario):
        raise ValueError(f"scenario must be a UAVScenario, got {type(scenario).__name__}")
    tt = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(tt)):
        raise ValueError("t must be finite")
    ang = scenario.omega * tt + scenario.phase
    rw = scenario.radius * scenario.omega
    pos = np.stack(
        [
            scenario.centre[0] + scenario.radius * np.cos(ang) + scenario.velocity[0] * (tt - scenario.t0),
            scenario.centre[1] + scenario.radius * np.sin(ang) + scenario.velocity[1] * (tt - scenario.t0),
            np.full_like(tt, scenario.height),
        ],
        axis=-1,
    )
    vel = np.stack(
        [-rw * np.sin(ang) + scenario.velocity[0], rw * np.cos(ang) + scenario.velocity[1], np.zeros_like(tt)],
        axis=-1,
    )
    return pos, vel


def paper_test_scenario(config: UAVConfig | None = None) -> UAVScenario:
    """The paper's test obstacle, flown from the nominal start.

    At the 3 m scale its centre is ``(0.6 cos 0.5t, 0.6 sin 0.5t)`` (the corridor midpoint is the origin),
    its velocity ``(-0.3 sin 0.5t, 0.3 cos 0.5t, 0)``; other presets scale the radius by ``length_scale``
    around the corridor midpoint.

    Parameters
    ----------
    config : UAVConfig, optional
        Geometry; the default configuration when omitted.

    Returns
    -------
    UAVScenario
    """
    config = UAVConfig() if config is None else config
    mid = (0.5 * (config.start[0] + config.goal[0]), 0.5 * (config.start[1] + config.goal[1]))
    return UAVScenario(
        kind="test",
        label="test",
        start=tuple(config.start),
        centre=mid,
        radius=0.6 * config.length_scale,
        omega=0.5,
        phase=0.0,
        height=config.obstacle_height,
    )


def draw_scenario(rng: np.random.Generator, config: UAVConfig, label: str | int = "train") -> UAVScenario:
    """Draw one scenario of the training family (SPEC section 6).

    The kind is circle, straight crossing or static with probability 1/3 each; the start is jittered by
    ``0.1 length_scale`` per axis; the obstacle is redrawn (same kind, same start) while its horizontal
    distance from the start at ``t = 0`` is below ``R + d_thr``.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (the env's ``np_random``, or ``default_rng([seed, k])`` for evaluation).
    config : UAVConfig
        Geometry, speeds and the scale of the family.
    label : str or int, default "train"
        Stored in the scenario's ``label``.

    Returns
    -------
    UAVScenario
    """
    s = config.length_scale
    vmax_o = config.max_obstacle_speed
    kind = KINDS[int(rng.integers(3))]
    jitter = rng.uniform(-0.1 * s, 0.1 * s, size=3)
    start = np.asarray(config.start, dtype=float) + jitter
    start[2] = min(max(start[2], config.z_min), config.z_max)
    sx, sy = float(start[0]), float(start[1])
    ex, ey = config.goal[0] - sx, config.goal[1] - sy
    length = math.hypot(ex, ey)
    if length < 1e-9:
        ux, uy = 1.0, 0.0
    else:
        ux, uy = ex / length, ey / length
    px, py = -uy, ux  # unit normal to the corridor
    keep_out = config.collision_radius + config.threat_distance
    while True:
        if kind == "circle":
            r = float(rng.uniform(0.3 * s, 0.8 * s))
            off = rng.uniform(-0.3 * s, 0.3 * s, size=2)
            centre = (sx + 0.5 * ex + float(off[0]), sy + 0.5 * ey + float(off[1]))
            w = float(rng.uniform(0.25, min(0.6, vmax_o / r)))
            w = w if rng.random() < 0.5 else -w
            phase = float(rng.uniform(0.0, 2.0 * math.pi))
            scn = UAVScenario(kind, label, tuple(start.tolist()), centre, r, w, phase, height=config.obstacle_height)
        elif kind == "crossing":
            f = float(rng.uniform(0.25, 0.75))
            pc = (sx + f * ex, sy + f * ey)
            alpha = math.radians(float(rng.uniform(45.0, 135.0)))
            side = 1.0 if rng.random() < 0.5 else -1.0
            dx = math.cos(alpha) * ux + side * math.sin(alpha) * px
            dy = math.cos(alpha) * uy + side * math.sin(alpha) * py
            speed = float(rng.uniform(0.08 * s, vmax_o))
            tc = f * length / config.v0 + float(rng.uniform(-3.0, 3.0))
            scn = UAVScenario(
                kind, label, tuple(start.tolist()), pc, velocity=(speed * dx, speed * dy), t0=tc,
                height=config.obstacle_height,
            )  # fmt: skip
        else:
            f = float(rng.uniform(0.25, 0.75))
            off = float(rng.uniform(-0.25 * s, 0.25 * s))
            centre = (sx + f * ex + off * px, sy + f * ey + off * py)
            scn = UAVScenario(kind, label, tuple(start.tolist()), centre, height=config.obstacle_height)
        ox, oy = scn.position_xy(0.0)
        if math.hypot(ox - sx, oy - sy) >= keep_out:
            return scn


def evaluation_scenarios(n: int = 20, seed: int = 0, config: UAVConfig | None = None) -> list[UAVScenario]:
    """The fixed evaluation list shared by every method.

    The k-th scenario is drawn from the training family with ``np.random.default_rng([seed, k])``, so the list
    is prefix-stable: ``evaluation_scenarios(5)`` is the first five of ``evaluation_scenarios(20)``.

    Parameters
    ----------
    n : int, default 20
        Number of scenarios.
    seed : int, default 0
        Seed of the list (non-negative).
    config : UAVConfig, optional
        Geometry of the family; the default configuration when omitted.

    Returns
    -------
    list of UAVScenario
        Labelled ``0 .. n-1``.
    """
    for name, value in (("n", n), ("seed", seed)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    config = UAVConfig() if config is None else config
    return [draw_scenario(np.random.default_rng([int(seed), k]), config, label=k) for k in range(int(n))]


def resolve_scenario(spec: str | int | UAVScenario, config: UAVConfig) -> UAVScenario:
    """Turn a ``reset`` option into a scenario: ``"test"``, an evaluation index ``k`` or a :class:`UAVScenario`.

    Parameters
    ----------
    spec : str, int or UAVScenario
        ``"test"`` for the paper's test obstacle, ``k >= 0`` for the k-th evaluation scenario (seed 0).
    config : UAVConfig
        Geometry.

    Returns
    -------
    UAVScenario
    """
    if isinstance(spec, UAVScenario):
        return spec
    if isinstance(spec, str):
        if spec != "test":
            raise ValueError(f"scenario must be 'test', a non-negative integer or a UAVScenario, got {spec!r}")
        return paper_test_scenario(config)
    if isinstance(spec, (int, np.integer)) and not isinstance(spec, bool) and spec >= 0:
        return draw_scenario(np.random.default_rng([0, int(spec)]), config, label=int(spec))
    raise ValueError(f"scenario must be 'test', a non-negative integer or a UAVScenario, got {spec!r}")
