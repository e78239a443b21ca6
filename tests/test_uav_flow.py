"""The UAV transition pieces against independent truths: a matrix-form IFDS, surface tangency, hand-computed limits."""

import math

import numpy as np
import pytest

from mpc_bridge.envs.uav_flow import clip_speed, ifds_velocity, limit_displacement

R, V0, VMAX = 0.3, 0.2, 0.5


def _ifds_matrix(q, g, o, vo, rho0, sigma0, theta, sphere=False, lam=8.0):
    """SPEC section 6 written literally with matrices (B inverted numerically), no guards."""
    q, g, o, vo = (np.asarray(v, float) for v in (q, g, o, vo))
    u = -V0 * (q - g) / np.linalg.norm(q - g)
    h = q - o
    if not sphere:
        h[2] = 0.0
    d_o = np.linalg.norm(h)
    gam = d_o**2 / R**2
    n = 2 * h / R**2
    d_g = np.linalg.norm(q - g)
    rho = rho0 * np.exp(1 - R**2 / (d_g * d_o))
    sigma = sigma0 * np.exp(1 - R**2 / (d_g * d_o))
    t1 = np.array([n[1], -n[0], 0.0])
    t2 = np.array([n[0] * n[2], n[1] * n[2], -n[0] ** 2 - n[1] ** 2])
    B = np.stack([t1 / np.linalg.norm(t1), t2 / np.linalg.norm(t2), n / np.linalg.norm(n)])
    t = np.linalg.inv(B) @ np.array([np.cos(theta), np.sin(theta), 0.0])
    rep = -np.outer(n, n) / (gam ** (1 / rho) * (n @ n))
    tan = np.outer(t, n) / (gam ** (1 / sigma) * np.linalg.norm(t) * np.linalg.norm(n))
    vp = np.exp(-gam / lam) * vo
    ubar = (np.eye(3) + rep + tan) @ (u - vp) + vp
    speed = np.linalg.norm(ubar)
    return ubar * min(1.0, VMAX / speed)


def _call(q, g, o, vo, params, sphere=False):
    return np.array(
        ifds_velocity(tuple(q), tuple(g), tuple(o), tuple(vo), *params, radius=R, v0=V0, v_max=VMAX, sphere=sphere)
    )


@pytest.mark.parametrize("sphere", [False, True])
def test_ifds_matches_matrix_form(sphere):
    rng = np.random.default_rng(1)
    g = np.array([1.5, 0.0, 0.8])
    for _ in range(200):
        q = rng.uniform([-1.5, -1, 0.3], [1.4, 1, 1.3])
        o = np.array([*rng.uniform(-0.8, 0.8, 2), 0.8 + (rng.uniform(-0.3, 0.3) if sphere else 0.0)])
        if np.linalg.norm((q - o)[: 3 if sphere else 2]) < 0.05:
            continue
        vo = np.array([*rng.uniform(-0.3, 0.3, 2), 0.0])
        params = rng.uniform(0.1, 3.0, 3)
        want = _ifds_matrix(q, g, o, vo, *params, sphere)
        np.testing.assert_allclose(_call(q, g, o, vo, params, sphere), want, atol=1e-12)


def test_flow_is_tangent_on_the_surface():
    # On the cylinder surface (Gamma = 1) the normal velocity relative to v_p vanishes: no penetration.
    rng = np.random.default_rng(2)
    g = np.array([1.5, 0.0, 0.8])
    o = np.array([0.1, -0.05, 0.8])
    for _ in range(100):
        ang = rng.uniform(0, 2 * np.pi)
        nrm = np.array([np.cos(ang), np.sin(ang), 0.0])
        q = o + R * nrm + np.array([0, 0, rng.uniform(-0.4, 0.4)])
        vo = np.array([*rng.uniform(-0.3, 0.3, 2), 0.0])
        params = rng.uniform(0.1, 3.0, 3)
        ubar = np.array(ifds_velocity(tuple(q), tuple(g), tuple(o), tuple(vo), *params, radius=R, v0=V0, v_max=1e9))
        vp = np.exp(-1 / 8) * vo
        assert abs(nrm @ ubar - nrm @ vp) < 1e-12
        assert abs(nrm @ (_call(q, g, np.zeros(3) + o, np.zeros(3), params))) < 1e-12  # static obstacle: tangent


def test_far_obstacle_leaves_the_initial_flow():
    # The obstacle's influence decays as a power law, Gamma^(-1/rho): far away the flow is -V0 (q - g)/|q - g|.
    q, g = np.array([-1.0, 0.2, 0.9]), np.array([1.5, 0.0, 0.8])
    want = -V0 * (q - g) / np.linalg.norm(q - g)
    errors = []
    for dist in (1e2, 1e4, 1e6, 1e9):
        ubar = _call(q, g, np.array([-0.5, dist, 0.8]), np.zeros(3), (1.55, 1.55, 1.55))
        errors.append(np.linalg.norm(ubar - want))
    assert errors == sorted(errors, reverse=True)
    assert errors[2] < 1e-4 * V0 and errors[3] < 1e-5 * V0


@pytest.mark.parametrize(
    "q,o,sphere",
    [
        ((0.0, 0.0, 0.8), (0.0, 0.0, 0.8), False),  # on the axis
        ((0.0, 0.0, 0.5), (0.0, 0.0, 0.8), False),  # on the axis, below the centre
        ((0.0, 0.0, 0.5), (0.0, 0.0, 0.8), True),  # sphere, n_x = n_y = 0
        ((1.5, 0.0, 0.8), (1.2, 0.0, 0.8), False),  # at the goal: rho -> 0
        ((0.3, 0.0, 0.8), (0.0, 0.0, 0.8), False),  # exactly on the surface
        ((1.5, 0.0, 0.8), (1.5, 0.0, 0.8), False),  # goal on the axis: u = 0
        ((0.0, 1e-13, 0.8), (0.0, 0.0, 0.8), False),  # nearly on the axis
    ],
)
def test_flow_guards_keep_it_finite(q, o, sphere):
    for params in [(0.1, 0.1, 0.1), (3.0, 3.0, 3.0), (1.55, 0.1, 3.0)]:
        ubar = _call(q, (1.5, 0.0, 0.8), o, (0.3, 0.0, 0.0), params, sphere)
        assert np.all(np.isfinite(ubar)) and np.linalg.norm(ubar) <= VMAX + 1e-12


def test_clip_speed():
    assert clip_speed(0.3, 0.4, 0.0, 1.0) == (0.3, 0.4, 0.0)
    np.testing.assert_allclose(clip_speed(3.0, 4.0, 0.0, 0.5), (0.3, 0.4, 0.0))


LIM = dict(
    max_yaw_change=math.radians(10), max_climb_change=math.radians(10), max_climb=math.radians(75), min_factor=0.05
)


def test_limits_hand_computed():
    L = 0.08
    # yaw 30 deg requested against reference 0: yaw 10 deg, length L cos 20 deg.
    d = (L * math.cos(math.radians(30)), L * math.sin(math.radians(30)), 0.0)
    out = np.array(limit_displacement(d, (0.0, 0.0), 0.0, **LIM))
    want = L * math.cos(math.radians(20)) * np.array([math.cos(math.radians(10)), math.sin(math.radians(10)), 0])
    np.testing.assert_allclose(out, want, atol=1e-15)
    # reversal (180 deg) against reference 0: yaw clipped to 10 deg, floor factor 0.05.
    out = np.array(limit_displacement((-L, 0.0, 0.0), (0.0, 0.0), 0.0, **LIM))
    assert abs(np.linalg.norm(out) - 0.05 * L) < 1e-15
    assert math.isclose(math.degrees(math.atan2(out[1], out[0])), 10.0) or math.isclose(
        math.degrees(math.atan2(out[1], out[0])), -10.0
    )
    # first step: only the climb cap; straight up becomes 75 deg along the goal bearing, length L cos 15 deg.
    out = np.array(limit_displacement((0.0, 0.0, L), None, math.radians(90), **LIM))
    want = L * math.cos(math.radians(15)) * np.array([0.0, math.cos(math.radians(75)), math.sin(math.radians(75))])
    np.testing.assert_allclose(out, want, atol=1e-15)
    # first step, any horizontal direction passes unchanged
    np.testing.assert_allclose(limit_displacement((-L, 0.0, 0.0), None, 0.0, **LIM), (-L, 0.0, 0.0), atol=1e-15)
    # climb change: reference climbing 20 deg, request level -> 10 deg climb
    out = np.array(limit_displacement((L, 0.0, 0.0), (0.0, math.radians(20)), 0.0, **LIM))
    assert math.isclose(math.degrees(math.atan2(out[2], math.hypot(out[0], out[1]))), 10.0)
    assert limit_displacement((0.0, 0.0, 0.0), (0.0, 0.0), 0.0, **LIM) == (0.0, 0.0, 0.0)


def test_the_vectorised_maps_equal_the_scalar_ones_the_env_steps_with():
    """ifds_velocities / limit_displacements (many rows at once, the UAV safety filter's rollouts) against the
    scalar ifds_velocity / limit_displacement on random states, parameters and references, the edge rows included
    (on the obstacle axis, at the goal, no horizontal request, no reference)."""
    from mpc_bridge.envs.uav_flow import ifds_velocities, limit_displacements

    rng = np.random.default_rng(0)
    M = 400
    goal = np.array([2.0, 2.0, 1.0])
    q = rng.uniform(-1.0, 3.0, (M, 3))
    o = rng.uniform(0.0, 2.0, (M, 3))
    v = rng.uniform(-0.2, 0.2, (M, 3))
    q[0, :2] = o[0, :2]  # on the obstacle's axis
    q[1] = goal  # at the goal
    params = np.column_stack([rng.uniform(0.1, 2.0, M), rng.uniform(0.1, 2.0, M), rng.uniform(-np.pi, np.pi, M)])
    v0, vmax = rng.uniform(0.1, 0.3, M), rng.uniform(0.3, 0.6, M)
    got = ifds_velocities(q, goal, o, v, params, radius=R, v0=v0, v_max=vmax, flow_lambda=8.0)
    want = np.array([ifds_velocity(tuple(q[i]), tuple(goal), tuple(o[i]), tuple(v[i]), *params[i], radius=R,
                                   v0=v0[i], v_max=vmax[i], flow_lambda=8.0) for i in range(M)])
    assert np.allclose(got, want, rtol=1e-12, atol=1e-14)

    lim = {"max_yaw_change": math.radians(10), "max_climb_change": math.radians(5), "max_climb": math.radians(30),
           "min_factor": 0.2}
    d = rng.uniform(-0.1, 0.1, (M, 3))
    d[2, :2] = 0.0  # a purely vertical request
    d[3] = 0.0  # no request
    ref = np.column_stack([rng.uniform(-np.pi, np.pi, M), rng.uniform(-0.3, 0.3, M)])
    has = rng.uniform(size=M) < 0.8
    has[2] = False
    yaw0 = rng.uniform(-np.pi, np.pi, M)
    got = limit_displacements(d, ref, has, yaw0, **lim)
    want = np.array([limit_displacement(tuple(d[i]), tuple(ref[i]) if has[i] else None, yaw0[i], **lim)
                     for i in range(M)])
    assert np.allclose(got, want, rtol=1e-12, atol=1e-15)
