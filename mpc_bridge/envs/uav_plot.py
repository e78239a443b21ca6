"""3-D plots of UAV flights: :func:`plot_paths` and the ``rgb_array`` frames of the environment.

matplotlib is imported inside the functions, so importing the environment stays cheap.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mpc_bridge.envs.uav_config import UAVConfig
from mpc_bridge.envs.uav_scenarios import UAVScenario, obstacle_state, resolve_scenario

__all__ = ["plot_paths", "render_frame", "close_renderer"]

_RENDER: dict[str, Any] = {}


def _cylinder(ax: Any, centre: np.ndarray, radius: float, z_lo: float, z_hi: float, sphere: bool, **kw: Any) -> None:
    u = np.linspace(0.0, 2.0 * np.pi, 32)
    if sphere:
        v = np.linspace(0.0, np.pi, 16)
        x = centre[0] + radius * np.outer(np.cos(u), np.sin(v))
        y = centre[1] + radius * np.outer(np.sin(u), np.sin(v))
        z = centre[2] + radius * np.outer(np.ones_like(u), np.cos(v))
    else:
        zz = np.array([z_lo, z_hi])
        x = centre[0] + radius * np.outer(np.cos(u), np.ones(2))
        y = centre[1] + radius * np.outer(np.sin(u), np.ones(2))
        z = np.outer(np.ones_like(u), zz)
    ax.plot_surface(x, y, z, linewidth=0, antialiased=False, **kw)


def plot_paths(
    paths: Sequence[np.ndarray] | np.ndarray,
    scenario: UAVScenario | str | int = "test",
    ax: Any = None,
    *,
    config: UAVConfig | None = None,
    t: float = 0.0,
    labels: Sequence[str] | None = None,
) -> Any:
    """Plot flown paths with the obstacle, its path, the start and the goal on 3-D axes.

    Parameters
    ----------
    paths : array_like or sequence of array_like
        One ``(T, 3)`` path or several.
    scenario : UAVScenario, "test" or int, default "test"
        The obstacle's scenario (an evaluation index or the paper's test obstacle).
    ax : matplotlib 3-D axes, optional
        Axes to draw on; a new figure is made when omitted.
    config : UAVConfig, optional
        Geometry (radii, goal, altitude range); the default configuration when omitted.
    t : float, default 0.0
        Time (s) at which the obstacle body is drawn; its path is drawn over the longest flight.
    labels : sequence of str, optional
        Legend labels, one per path.

    Returns
    -------
    matplotlib Axes3D
    """
    import matplotlib.pyplot as plt

    config = UAVConfig() if config is None else config
    scn = resolve_scenario(scenario, config)
    arr = np.asarray(paths, dtype=float) if isinstance(paths, np.ndarray) else None
    if arr is not None and arr.ndim == 2:
        path_list = [arr]
    else:
        path_list = [np.asarray(p, dtype=float) for p in paths]
    for i, p in enumerate(path_list):
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"paths[{i}] must have shape (T, 3), got {p.shape}")
    if labels is not None and len(labels) != len(path_list):
        raise ValueError(f"labels must have one entry per path ({len(path_list)}), got {len(labels)}")
    if not np.isfinite(t):
        raise ValueError(f"t must be finite, got {t}")
    if ax is None:
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
    t_end = max([len(p) for p in path_list] + [2]) * config.dt
    pos_now, _ = obstacle_state(scn, t)
    _cylinder(
        ax, pos_now, config.obstacle_radius, config.z_min, config.z_max, config.obstacle_shape == "sphere",
        color="tab:red", alpha=0.35,
    )  # fmt: skip
    track, _ = obstacle_state(scn, np.linspace(0.0, t_end, 200))
    ax.plot(track[:, 0], track[:, 1], track[:, 2], "--", color="tab:red", lw=1, label="obstacle path")
    s, g = np.asarray(scn.start), np.asarray(config.goal)
    ax.scatter(*s, color="tab:green", s=40, label="start")
    ax.scatter(*g, color="black", marker="*", s=80, label="goal")
    for i, p in enumerate(path_list):
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.5, label=None if labels is None else labels[i])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"scenario {scn.label} ({scn.kind})")
    ax.legend(loc="upper left", fontsize=7)
    return ax


def render_frame(
    path: np.ndarray, scenario: UAVScenario, config: UAVConfig, t: float, size: tuple[int, int] = (480, 480)
) -> np.ndarray:
    """Draw the scene at time ``t`` off-screen (Agg) and return it as an ``(H, W, 3)`` uint8 array.

    Parameters
    ----------
    path : numpy.ndarray
        ``(T, 3)`` positions flown so far.
    scenario : UAVScenario
        The episode's scenario.
    config : UAVConfig
        Geometry.
    t : float
        Current time (s): where the obstacle is drawn.
    size : tuple of int, default (480, 480)
        Frame width and height in pixels.

    Returns
    -------
    numpy.ndarray
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    key = (size, id(config))
    if _RENDER.get("key") != key:
        fig = Figure(figsize=(size[0] / 80, size[1] / 80), dpi=80)
        _RENDER.update(key=key, fig=fig, canvas=FigureCanvasAgg(fig))
    fig = _RENDER["fig"]
    fig.clear()
    ax = fig.add_subplot(projection="3d")
    plot_paths([path], scenario, ax=ax, config=config, t=t)
    canvas = _RENDER["canvas"]
    canvas.draw()
    frame = np.asarray(canvas.buffer_rgba())[..., :3]
    return np.ascontiguousarray(frame, dtype=np.uint8)


def close_renderer() -> None:
    """Forget the cached render figure."""
    _RENDER.clear()
