"""Transition of the UAV environment: the interfered fluid flow field (IFDS) and the kinematic limits.

Plain ``math`` on floats (no numpy on 3-vectors): these run once per environment step.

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

__all__ = ["ifds_velocity", "limit_displacement", "clip_speed"]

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
