"""NonlinearMPC (CasADi + IPOPT) with input-rate weights, polytopic and soft constraints, and exact input bounds.

Independent truths: a linear plant posed as a nonlinear model gives :class:`linear_mpc.LinearMPC`'s plan on DAQP
(an exact active-set QP solve) with the same rate / polytopic / soft settings; ``E = 0`` with a rate weight equals
a LinearMPC on the model augmented with the last input (input: the increment); on the nonlinear pendulum,
successive linearisation iterated to convergence reaches the NMPC optimum.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import linear_mpc as L
import mpc_bridge

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
G, E = np.diag([1.0, 0.1]), np.array([[0.01]])
N = 12
UB = dict(u_min=-1.0, u_max=1.0)


def linear_step(x, u):
    return ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)


def pendulum_step(x, u):
    """Gym Pendulum-v1 physics (g = 10, m = l = 1, dt = 0.05), no speed clip."""
    g, dt = 10.0, 0.05
    thdot = x[1] + (3 * g / 2 * ca.sin(x[0]) + 3.0 * u[0]) * dt
    return ca.vertcat(x[0] + thdot * dt, thdot)


# position + velocity + 0.5 u within +-0.8 (a row with both C and D), and a speed row 0 <= x2 + 0.1 u <= 0.2
POLY = (np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.5], [0.1]]), [-0.8, -np.inf], [0.8, 0.2])
CASES = {
    "rate": dict(rate_weight=0.5),
    "rate+polytopic": dict(rate_weight=[0.3], constraints=(POLY[0][:1], POLY[1][:1], POLY[2][:1], POLY[3][:1])),
    "soft_x": dict(x_min=[-np.inf, -0.4], x_max=[np.inf, 0.4], soft_x=True),
    "soft_x mask": dict(x_min=[-0.5, -0.4], x_max=[2.0, 0.4], soft_x=np.array([False, True])),
    "soft polytopic": dict(constraints=POLY, soft_constraints=True, slack_weights=(10.0, 50.0)),
    "everything": dict(rate_weight=np.diag([0.2]), x_min=[-np.inf, -0.4], x_max=[np.inf, 0.4], soft_x=True,
                       constraints=POLY, soft_constraints=True),
}
X0S = ([1.0, 0.0], [0.0, 0.6], [-0.3, 0.2])


def pair(settings, horizon=N):
    lin = L.LinearMPC((A, B), G, E, horizon, "dare", solver="daqp", **UB, **settings)
    nl = L.NonlinearMPC(linear_step, G, E, horizon, lin.P, n=2, m=1, **UB, **settings)
    return lin, nl


@pytest.mark.parametrize("case", sorted(CASES))
def test_linear_plant_as_nonlinear_model_agrees_with_linear_mpc(case):
    lin, nl = pair(CASES[case])
    active = 0
    for x0 in X0S:
        a, b = lin.solve(x0, u_prev=[0.2]), nl.solve(x0, u_prev=[0.2])
        np.testing.assert_allclose(b.u, a.u, atol=1e-4)
        np.testing.assert_allclose(b.x, a.x, atol=1e-4)
        assert b.cost == pytest.approx(a.cost, rel=1e-6, abs=1e-9)
        for sa, sb in ((a.slack_x, b.slack_x), (a.slack_c, b.slack_c)):
            assert (sa is None) == (sb is None)
            if sa is not None:
                assert sb.shape == sa.shape and np.all(sb >= 0)
                np.testing.assert_allclose(sb, sa, atol=1e-5)
                active += int(sa.max() > 1e-3)
        assert np.all(b.u >= -1.0) and np.all(b.u <= 1.0)  # exactly: no bound relaxation
    if "soft" in case:
        assert active > 0, f"{case}: no slack was active, the soft path went untested"


def test_rate_weight_default_u_prev_follows_the_last_input_in_closed_loop():
    lin, nl = pair(dict(rate_weight=2.0, x_min=[-np.inf, -0.4], x_max=[np.inf, 0.4]))
    xa = xb = np.array([1.0, 0.0])
    for _ in range(8):  # u_prev defaults to the last planned first input (0 at first) in both
        ua, ub = lin.act(xa), nl.act(xb)
        np.testing.assert_allclose(ub, ua, atol=1e-4)
        xa, xb = A @ xa + B @ ua, A @ xb + B @ ub
    nl.reset()
    lin.reset()
    np.testing.assert_allclose(nl.control([1.0, 0.0]), lin.control([1.0, 0.0]), atol=1e-4)
    rate_free = L.NonlinearMPC(linear_step, G, E, N, lin.P, n=2, m=1, **UB)
    assert abs(rate_free.control([1.0, 0.0])[0] - nl.control([1.0, 0.0], u_prev=[0.0])[0]) > 1e-2  # it matters


def test_rate_only_penalty_equals_linear_mpc_on_the_increment_model():
    # E = 0, R_d > 0: augment z = (x_k, u_{k-1}), input du_k = u_k - u_{k-1}; the input box becomes a bound on
    # z's last component at steps 1..N (z_{k+1} holds u_k), which LinearMPC applies to x_1..x_N
    Rd = np.array([[0.05]])
    P = L.dare_terminal(A, B, G, E)
    Aa = np.block([[A, B], [np.zeros((1, 2)), np.eye(1)]])
    Ba = np.vstack([B, np.eye(1)])
    Ga, Pa = np.zeros((3, 3)), np.zeros((3, 3))
    Ga[:2, :2], Pa[:2, :2] = G, P
    aug = L.LinearMPC((Aa, Ba), Ga, Rd, N, Pa, x_min=[-np.inf, -np.inf, -1.0], x_max=[np.inf, np.inf, 1.0],
                      solver="daqp")
    nl = L.NonlinearMPC(linear_step, G, np.zeros((1, 1)), N, P, n=2, m=1, rate_weight=Rd, **UB)
    for x0, up in (([1.0, 0.0], 0.0), ([0.5, -0.5], 0.7)):
        a = aug.solve(np.r_[x0, up])
        b = nl.solve(x0, u_prev=[up])
        np.testing.assert_allclose(b.u[:, 0], a.x[1:, 2], atol=1e-4)
        assert b.cost == pytest.approx(a.cost, rel=1e-6)
    with pytest.raises(ValueError, match="rate_weight is positive definite"):
        L.NonlinearMPC(linear_step, G, np.zeros((1, 1)), N, P, n=2, m=1)
    with pytest.raises(ValueError, match="rate_weight is positive definite"):
        L.NonlinearMPC(linear_step, G, np.zeros((1, 1)), N, P, n=2, m=1, rate_weight=0.0)
    with pytest.raises(ValueError, match="P='dare' needs a positive definite E"):
        L.NonlinearMPC(linear_step, G, np.zeros((1, 1)), N, "dare", n=2, m=1, rate_weight=Rd)


def test_per_solve_polytopic_values_and_their_reset():
    lin, nl = pair(dict(constraints=POLY))
    tight = (POLY[0], POLY[1], [-0.5, -np.inf], [0.5, 0.1])
    plans = []
    for kw in (dict(constraints=tight), dict()):  # the per-solve values, then back to the construction values
        a, b = lin.solve([1.0, 0.0], **kw), nl.solve([1.0, 0.0], **kw)
        np.testing.assert_allclose(b.u, a.u, atol=1e-4)
        plans.append(b)
    assert np.abs(plans[0].u - plans[1].u).max() > 1e-2  # the tight values changed the plan, and were dropped after
    rows = np.einsum("pn,kn->kp", POLY[0], plans[0].x[:N]) + np.einsum("pm,km->kp", POLY[1], plans[0].u)
    assert rows[:, 0].max() <= 0.5 + 1e-8 and rows[:, 0].max() > 0.5 - 1e-6  # the tight row holds and binds
    declared = L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, n_constraints=2)
    free = L.NonlinearMPC(linear_step, G, E, N, n=2, m=1)
    np.testing.assert_allclose(declared.solve([1.0, 0.0]).u, free.solve([1.0, 0.0]).u, atol=1e-8)  # inactive rows
    with pytest.raises(ValueError, match="none declared"):
        free.solve([1.0, 0.0], constraints=POLY)


def test_hard_polytopic_rows_that_cannot_be_met_raise_and_soft_ones_report_the_slack():
    # speed row x2 <= 0.05 at every step from x2 = 0.6: u >= -1 lowers the speed by at most 0.1 a step
    row = (np.array([[0.0, 1.0]]), np.zeros((1, 1)), [-np.inf], [0.05])
    hard = L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, constraints=row, **UB)
    with pytest.raises(L.InfeasibleError):
        hard.solve([0.0, 0.6])
    soft = L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, constraints=row, soft_constraints=True, **UB)
    res = soft.solve([0.0, 0.6])
    assert res.status == "optimal" and res.solver_status == "Solve_Succeeded"
    # the k = 0 rule: a row on x_0 alone is not imposed (no slack there); at k = 1 the full brake leaves 0.5 - 0.05
    assert res.slack_c[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert res.slack_c[1, 0] == pytest.approx(0.45, abs=1e-6)
    assert res.u[0, 0] == pytest.approx(-1.0, abs=1e-6)
    lin = L.LinearMPC((A, B), G, E, N, solver="daqp", constraints=row, soft_constraints=True, **UB)
    np.testing.assert_allclose(res.slack_c, lin.solve([0.0, 0.6]).slack_c, atol=1e-5)


def test_inputs_and_hard_state_bounds_are_met_exactly_on_the_nonlinear_pendulum():
    kw = dict(n=2, m=1, u_min=-2.0, u_max=2.0, x_min=[-np.inf, -6.0], x_max=[np.inf, 6.0])
    exact = L.NonlinearMPC(pendulum_step, np.diag([1.0, 0.1]), np.array([[0.001]]), 15, **kw)
    relaxed = L.NonlinearMPC(pendulum_step, np.diag([1.0, 0.1]), np.array([[0.001]]), 15, **kw,
                             ipopt_options={"bound_relax_factor": 1e-8})  # IPOPT's own default
    excess_exact = excess_relaxed = -np.inf
    for x0 in ([0.5, 0.0], [1.0, 0.0], [-0.8, 1.0]):
        r = exact.solve(x0)
        excess_exact = max(excess_exact, np.max(np.abs(r.u)) - 2.0, np.max(np.abs(r.x[1:, 1])) - 6.0)
        np.testing.assert_allclose(r.x[1:], np.array(exact.F.map(15)(r.x[:-1].T, r.u.T)).T, atol=1e-9)
        excess_relaxed = max(excess_relaxed, np.max(np.abs(relaxed.solve(x0).u)) - 2.0)
        assert np.max(np.abs(r.u)) > 2.0 - 1e-6  # the input bound is active
    assert excess_exact <= 0.0
    assert excess_relaxed > 0.0  # what the option prevents: the relaxed solve ends outside the bound


def test_successive_linearisation_converges_to_the_nmpc_optimum_with_rate_and_soft_rows():
    kw = dict(n=2, m=1, u_min=-2.0, u_max=2.0, rate_weight=0.05, constraints=(np.array([[0.0, 1.0]]),
              np.zeros((1, 1)), [-0.3], [0.3]), soft_constraints=True, slack_weights=(1.0, 10.0))
    G2, E2 = np.diag([1.0, 0.1]), np.array([[0.001]])
    sl = L.SuccessiveLinearizationMPC(pendulum_step, G2, E2, 15, np.eye(2), iterations=8, solver="daqp", **kw)
    nm = L.NonlinearMPC(pendulum_step, G2, E2, 15, np.eye(2), **kw)
    for x0 in ([0.3, 0.0], [-0.2, 1.0]):
        a, b = sl.solve(x0, u_prev=[0.0]), nm.solve(x0, u_prev=[0.0])
        np.testing.assert_allclose(b.u, a.u, atol=1e-4)
        np.testing.assert_allclose(b.slack_c, a.slack_c, atol=1e-4)
        assert b.cost == pytest.approx(a.cost, rel=1e-5)
    assert b.slack_c[1:].max() > 0.2  # the soft speed row is violated on the way (at k >= 1: the k = 0 rule)


def test_successive_linearisation_keeps_the_applied_input_as_u_prev_across_iterations():
    # closed loop with the default u_prev: every inner iteration must penalise u_0 - (the input applied last
    # step), as NonlinearMPC does; reusing the previous iterate's first input was 1.07 off at the first step
    kw = dict(n=2, m=1, u_min=-2.0, u_max=2.0, rate_weight=0.5)
    G2, E2 = np.diag([1.0, 0.1]), np.array([[0.001]])
    sl = L.SuccessiveLinearizationMPC(pendulum_step, G2, E2, 15, np.eye(2), iterations=8, solver="daqp", **kw)
    nm = L.NonlinearMPC(pendulum_step, G2, E2, 15, np.eye(2), **kw)
    x = np.array([0.3, 0.0])
    for _ in range(6):
        a, b = sl.act(x), nm.act(x)
        np.testing.assert_allclose(a, b, atol=1e-4)
        x = np.array(nm.F(x, b)).ravel()


def test_errors_and_protocol():
    nl = L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, rate_weight=1.0)
    assert isinstance(nl, mpc_bridge.Controller)
    with pytest.raises(TypeError):
        L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, soft_states=True)
    with pytest.raises(TypeError):
        nl.control([0.0, 0.0], dynamics=(A, B))
    with pytest.raises(ValueError, match="soft_x must be a bool"):
        L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, soft_x=[1, 0])
    with pytest.raises(ValueError, match="rate_weight must be positive semidefinite"):
        L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, rate_weight=-1.0)
    with pytest.raises(ValueError, match="lb must be <= ub"):
        L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, constraints=(POLY[0], POLY[1], [1.0, 0.0], [0.0, 0.0]))
    with pytest.raises(ValueError, match="constraints C must have shape"):
        L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, constraints=(np.ones((1, 3)), POLY[1], [0.0], [1.0]))
    with pytest.raises(ValueError, match="slack_weights"):
        L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, slack_weights=(0.0, 0.0))
    with pytest.raises(ValueError, match="ipopt_options must be a dict"):
        L.NonlinearMPC(linear_step, G, E, N, n=2, m=1, ipopt_options=[("tol", 1e-8)])
    with pytest.raises(ValueError, match="u_prev"):
        nl.solve([0.0, 0.0], u_prev=[0.0, 1.0])
    assert nl.solve(np.array([[1.0, 0.0]]), u_prev=np.array([[0.0]])).u.shape == (N, 1)
