"""Transition of the UAV environment: the interfered fluid flow field (IFDS) and the kinematic limits.

Plain ``math`` on floats (no numpy on 3-vectors): these run once per environment step. :func:`ifds_velocities`
and :func:`limit_displacements` are the same two maps for many rows at once (numpy), for callers that fly many
candidates (the UAV safety filter's rollouts); the tests hold them equal to the scalar ones.

The flow field (SPEC section 6), with ``d_o`` the distance to the obstacle axis (cylinder) or centre
(sphere) and ``d_g`` the 3-D distance to the goal:

- initial flow ``u = -V0 (q - g) / |q - g|``;
- ``Gamma = d_o^2 / R^2``, ``n = grad Gamma``;
- ``rho = rho0 exp(1 - R^2 / (d_g d_o))``, ``sigma = sigma0 exp(1 - R^2 / (d_g d_o))`` (dimensionless, so
  the field is scale-invariant and never switches off near the surface);
- ``ubar = u + (Rep + Tan)(u - v_p)`` with ``Rep = -n n' / (Gamma^(1/rho) n'n)``,
  ``Tan = t n' / (Gamma^(1/sigma) |t| |n|)``, ``t = cos(theta) t1_hat + sin(theta) t2_hat`` and
  ``v_p = exp(-Gamma / lambda) v_o``; ``|ubar|`` clipped to ``v_max``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ifds_velocity", "limit_displacement", "clip_speed", "ifds_velocities", "limit_displacements"]

_TWO_PI = 2.0 * math.pi


def _pow_neg(log_gamma: float, p: float) -> float:
    """``Gamma^(-1/p)`` computed as ``exp(clip(-ln Gamma / p, -700, 50))``."""
    e = -log_gamma / p
    if e > 50.0:
        e = 50.0
    elif e < -700.0 or e != e:
        e = -700.0
    return math.exp(e)


def clip_speed(vx: float, vy: float, vz: float, v_max: float) -> tuple[float, float, float]:
    """Scale ``(vx, vy, vz)`` down to norm ``v_max`` if it is faster.

    Parameters
    ----------
    vx, vy, vz : float
        Velocity components (m/s).
    v_max : float
        Speed limit (m/s).

    Returns
    -------
    tuple of float
    """
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if speed > v_max:
        k = v_max / speed
        return vx * k, vy * k, vz * k
    return vx, vy, vz


def ifds_velocity(
    q: tuple[float, float, float],
    goal: tuple[float, float, float],
    obstacle: tuple[float, float, float],
    obstacle_velocity: tuple[float, float, float],
    rho0: float,
    sigma0: float,
    theta: float,
    *,
    radius: float,
    v0: float,
    v_max: float,
    flow_lambda: float = 8.0,
    sphere: bool = False,
) -> tuple[float, float, float]:
    """Velocity of the interfered fluid flow field at ``q`` (speed-clipped to ``v_max``).

    Parameters
    ----------
    q : tuple of float
        UAV position (m).
    goal : tuple of float
        Goal position (m).
    obstacle : tuple of float
        Obstacle centre (m).
    obstacle_velocity : tuple of float
        Obstacle velocity (m/s).
    rho0, sigma0 : float
        Repulsive and tangential reaction coefficients (> 0).
    theta : float
        Tangential direction angle (rad).
    radius : float
        Collision radius ``R = rho_o + rho_u`` (m).
    v0 : float
        Nominal speed (m/s).
    v_max : float
        Speed limit (m/s).
    flow_lambda : float, default 8.0
        Decay of the obstacle-velocity term.
    sphere : bool, default False
        3-D distances (sphere obstacle) instead of distances to the vertical axis (cylinder).

    Returns
    -------
    tuple of float
        The modulated velocity ``ubar`` (m/s), always finite.
    """
    qx, qy, qz = q
    gx, gy, gz = qx - goal[0], qy - goal[1], qz - goal[2]
    d_g = math.sqrt(gx * gx + gy * gy + gz * gz)
    if d_g < 1e-9:
        ux = uy = uz = 0.0
    else:
        k = -v0 / d_g
        ux, uy, uz = k * gx, k * gy, k * gz
    hx, hy = qx - obstacle[0], qy - obstacle[1]
    hz = qz - obstacle[2] if sphere else 0.0
    r2 = radius * radius
    d_o2 = hx * hx + hy * hy + hz * hz
    gamma = d_o2 / r2
    if gamma < 1e-12:
        # On the axis: the horizontal part of -u is the normal, (1, 0, 0) if that is zero too.
        nx, ny, nz = -ux, -uy, 0.0
        if nx * nx + ny * ny < 1e-300:
            nx, ny = 1.0, 0.0
    else:
        nx, ny, nz = hx, hy, hz  # direction of grad Gamma = 2 h / R^2 (only its direction is used)
    n_norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / n_norm, ny / n_norm, nz / n_norm
    d_o = math.sqrt(d_o2)
    prod = d_g * d_o
    expo = math.exp(1.0 - r2 / prod) if prod > 1e-300 and r2 / prod < 700.0 else 0.0
    rho = max(rho0 * expo, 1e-300)
    sigma = max(sigma0 * expo, 1e-300)
    log_gamma = math.log(max(gamma, 1e-300))
    rep = _pow_neg(log_gamma, rho)
    tan = _pow_neg(log_gamma, sigma)
    # Tangent frame: t1 = (n_y, -n_x, 0), t2 = (n_x n_z, n_y n_z, -n_x^2 - n_y^2); B is orthonormal, B^-1 = B'.
    h2 = nx * nx + ny * ny
    if h2 > 1e-24:
        h = math.sqrt(h2)
        t1x, t1y, t1z = ny / h, -nx / h, 0.0
        t2x, t2y, t2z = nx * nz / h, ny * nz / h, -h  # |t2| = h for a unit n
    else:
        t1x, t1y, t1z = 1.0, 0.0, 0.0
        # t2 = n_hat x t1
        t2x, t2y, t2z = 0.0, nz, -ny
    c, s = math.cos(theta), math.sin(theta)
    tx, ty, tz = c * t1x + s * t2x, c * t1y + s * t2y, c * t1z + s * t2z
    decay = math.exp(-gamma / flow_lambda)
    vpx, vpy, vpz = decay * obstacle_velocity[0], decay * obstacle_velocity[1], decay * obstacle_velocity[2]
    nw = nx * (ux - vpx) + ny * (uy - vpy) + nz * (uz - vpz)
    fx, fy, fz = tan * tx - rep * nx, tan * ty - rep * ny, tan * tz - rep * nz
    return clip_speed(ux + nw * fx, uy + nw * fy, uz + nw * fz, v_max)


def limit_displacement(
    d: tuple[float, float, float],
    ref: tuple[float, float] | None,
    fallback_yaw: float,
    *,
    max_yaw_change: float,
    max_climb_change: float,
    max_climb: float,
    min_factor: float,
) -> tuple[float, float, float]:
    """Apply the kinematic limits to a requested displacement.

    Parameters
    ----------
    d : tuple of float
        Requested displacement ``dt ubar`` (m).
    ref : tuple of float or None
        ``(yaw, climb)`` (rad) of the reference (the previous actual displacement); ``None`` on the first step,
        where only the climb cap applies.
    fallback_yaw : float
        Yaw (rad) used for a request with no horizontal part when ``ref`` is ``None`` (the goal bearing).
    max_yaw_change, max_climb_change, max_climb : float
        Limits (rad): yaw change and climb-angle change per step, then the climb angle.
    min_factor : float
        Floor of the slow-down factor ``max(cos phi, min_factor)``, ``phi`` the angle between the requested
        and the constrained direction.

    Returns
    -------
    tuple of float
        The constrained displacement (m).
    """
    dx, dy, dz = d
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    if length < 1e-12:
        return 0.0, 0.0, 0.0
    h = math.sqrt(dx * dx + dy * dy)
    climb = math.atan2(dz, h)
    if h > 1e-12 * length:
        yaw = math.atan2(dy, dx)
    else:
        yaw = fallback_yaw if ref is None else ref[0]
    if ref is not None:
        dyaw = (yaw - ref[0] + math.pi) % _TWO_PI - math.pi
        if dyaw > max_yaw_change:
            dyaw = max_yaw_change
        elif dyaw < -max_yaw_change:
            dyaw = -max_yaw_change
        yaw = ref[0] + dyaw
        lo, hi = ref[1] - max_climb_change, ref[1] + max_climb_change
        climb = lo if climb < lo else hi if climb > hi else climb
    if climb > max_climb:
        climb = max_climb
    elif climb < -max_climb:
        climb = -max_climb
    cc = math.cos(climb)
    ex, ey, ez = cc * math.cos(yaw), cc * math.sin(yaw), math.sin(climb)
    cos_phi = (ex * dx + ey * dy + ez * dz) / length
    scale = length * (cos_phi if cos_phi > min_factor else min_factor)
    return scale * ex, scale * ey, scale * ez


def ifds_velocities(q: np.ndarray, goal: np.ndarray, o: np.ndarray, v: np.ndarray, params: np.ndarray, *,
                    radius: float, v0: Any, v_max: Any, flow_lambda: float = 8.0) -> np.ndarray:
    """:func:`ifds_velocity` (cylinder) for ``M`` positions and flow-field parameters at once (numpy).

    The same formulas and guards as the scalar function, which the env steps with (``tests/test_uav_flow.py``
    holds the two equal); for callers that fly many candidates, e.g. the UAV safety filter's rollouts.

    Parameters
    ----------
    q : numpy.ndarray, shape (M, 3)
        Positions.
    goal : numpy.ndarray, shape (3,)
        Goal.
    o, v : numpy.ndarray, shape (3,) or (M, 3)
        Obstacle centre and velocity.
    params : numpy.ndarray, shape (M, 3)
        ``(rho0, sigma0, theta)`` per row.
    radius, flow_lambda : float
        As :func:`ifds_velocity`.
    v0, v_max : float or numpy.ndarray of shape (M,)
        As :func:`ifds_velocity`, per row if arrays.

    Returns
    -------
    numpy.ndarray, shape (M, 3)
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore", under="ignore"):
        g = q - goal
        d_g = np.sqrt(np.einsum("ij,ij->i", g, g))
        v0 = np.asarray(v0, dtype=float).reshape(-1, 1)
        v_max = np.asarray(v_max, dtype=float).reshape(-1)
        u = np.where(d_g[:, None] < 1e-9, 0.0, -v0 * g / np.where(d_g < 1e-9, 1.0, d_g)[:, None])
        hx, hy = q[:, 0] - o[..., 0], q[:, 1] - o[..., 1]
        r2 = radius * radius
        d_o2 = hx * hx + hy * hy
        gamma = d_o2 / r2
        axis = gamma < 1e-12  # on the axis: the normal is -u's horizontal part, (1, 0) if that is zero too
        nx, ny = np.where(axis, -u[:, 0], hx), np.where(axis, -u[:, 1], hy)
        zero = axis & (nx * nx + ny * ny < 1e-300)
        nx, ny = np.where(zero, 1.0, nx), np.where(zero, 0.0, ny)
        nn = np.sqrt(nx * nx + ny * ny)
        nx, ny = nx / nn, ny / nn
        prod = d_g * np.sqrt(d_o2)
        ratio = r2 / np.where(prod > 1e-300, prod, 1.0)
        expo = np.where((prod > 1e-300) & (ratio < 700.0), np.exp(1.0 - np.minimum(ratio, 700.0)), 0.0)
        rho = np.maximum(params[:, 0] * expo, 1e-300)
        sigma = np.maximum(params[:, 1] * expo, 1e-300)
        lg = np.log(np.maximum(gamma, 1e-300))

        def pow_neg(p: np.ndarray) -> np.ndarray:
            e = -lg / p
            e = np.where(np.isnan(e), -700.0, e)
            return np.exp(np.clip(e, -700.0, 50.0))

        rep, tan = pow_neg(rho), pow_neg(sigma)
        c, s = np.cos(params[:, 2]), np.sin(params[:, 2])
        tx, ty, tz = c * ny, -c * nx, -s  # t1 = (n_y, -n_x, 0), t2 = (0, 0, -1) for a horizontal unit normal
        decay = np.exp(-gamma / flow_lambda)
        nw = nx * (u[:, 0] - decay * v[..., 0]) + ny * (u[:, 1] - decay * v[..., 1])
        out = np.stack([u[:, 0] + nw * (tan * tx - rep * nx), u[:, 1] + nw * (tan * ty - rep * ny),
                        u[:, 2] + nw * (tan * tz)], axis=1)
        sp = np.sqrt(np.einsum("ij,ij->i", out, out))
        return out * np.where(sp > v_max, v_max / np.where(sp > 0, sp, 1.0), 1.0)[:, None]


def limit_displacements(d: np.ndarray, ref: np.ndarray, has_ref: np.ndarray, fallback_yaw: np.ndarray, *,
                        max_yaw_change: float, max_climb_change: float, max_climb: float,
                        min_factor: float) -> np.ndarray:
    """:func:`limit_displacement` for ``M`` requests at once (numpy; the same formulas, held equal in the tests).

    Parameters
    ----------
    d : numpy.ndarray, shape (M, 3)
        Requested displacements (m).
    ref : numpy.ndarray, shape (M, 2)
        ``(yaw, climb)`` references, used where ``has_ref``.
    has_ref : numpy.ndarray of bool, shape (M,)
        Rows with a reference (the scalar function's ``ref is not None``).
    fallback_yaw : numpy.ndarray, shape (M,)
        As :func:`limit_displacement`.
    max_yaw_change, max_climb_change, max_climb, min_factor : float
        As :func:`limit_displacement`.

    Returns
    -------
    numpy.ndarray, shape (M, 3)
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        h = np.hypot(d[:, 0], d[:, 1])
        climb = np.arctan2(d[:, 2], h)
        yaw = np.where(h > 1e-12 * length, np.arctan2(d[:, 1], d[:, 0]), np.where(has_ref, ref[:, 0], fallback_yaw))
        dyaw = np.clip((yaw - ref[:, 0] + math.pi) % (2 * math.pi) - math.pi, -max_yaw_change, max_yaw_change)
        yaw = np.where(has_ref, ref[:, 0] + dyaw, yaw)
        climb = np.where(has_ref, np.clip(climb, ref[:, 1] - max_climb_change, ref[:, 1] + max_climb_change), climb)
        climb = np.clip(climb, -max_climb, max_climb)
        cc = np.cos(climb)
        e = np.stack([cc * np.cos(yaw), cc * np.sin(yaw), np.sin(climb)], axis=1)
        cos_phi = np.einsum("ij,ij->i", e, d) / np.where(length < 1e-12, 1.0, length)
        scale = length * np.maximum(cos_phi, min_factor)
        return np.where(length[:, None] < 1e-12, 0.0, scale[:, None] * e)
