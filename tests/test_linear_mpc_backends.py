"""Backends agree on constrained problems, with each other and with an exact KKT solve of the active set;
returned plans satisfy the constraints; LTV/affine and polytopic problems match hand-built QPs."""

import casadi
import numpy as np
import pytest

import linear_mpc as L
from linear_mpc.examples import cartpole, quadcopter

SOLVERS = ["osqp", "daqp", "casadi"]


def quad_mpc(solver, N=10, **kw):
    d = quadcopter()
    return L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], N, d["P"], x_min=d["x_min"], x_max=d["x_max"],
                       u_min=d["u_min"], u_max=d["u_max"], solver=solver, x_ref=d["x_ref"], **kw), d


def kkt_solve(H, q, Aeq, beq):
    """min 1/2 z'Hz + q'z s.t. Aeq z = beq, by one linear solve of the KKT system."""
    nz, ne = H.shape[0], Aeq.shape[0]
    K = np.block([[H, Aeq.T], [Aeq, np.zeros((ne, ne))]])
    sol = np.linalg.lstsq(K, np.concatenate([-q, beq]), rcond=None)[0]
    return sol[:nz], sol[nz:]


def exact_active_set_solution(mpc, z):
    """Re-solve the QP with the active constraints of ``z`` as equalities (exact), and check optimality (KKT signs)."""
    qp = mpc.qp
    A = qp.A.toarray()
    Az = A @ z
    act_lo = np.abs(Az - qp.l) < 1e-6 * (1 + np.abs(qp.l))
    act_hi = np.abs(Az - qp.u) < 1e-6 * (1 + np.abs(qp.u))
    act = act_lo | act_hi
    rhs = np.where(act_lo, qp.l, qp.u)
    zs, lam = kkt_solve(qp.H.toarray(), qp.q, A[act], rhs[act])
    # multipliers of inequality rows have the right sign: -lam >= 0 on upper-active, <= 0 on lower-active rows
    ineq = np.flatnonzero(act)
    eq_rows = (qp.l == qp.u)[ineq]
    y = -lam
    assert np.all(y[~eq_rows & act_hi[ineq] & ~act_lo[ineq]] >= -1e-6)
    assert np.all(y[~eq_rows & act_lo[ineq] & ~act_hi[ineq]] <= 1e-6)
    return zs


@pytest.mark.parametrize("N", [10, 30])
def test_backends_agree_on_quadcopter_and_with_exact_kkt(N):
    plans = {}
    for solver in SOLVERS:
        mpc, d = quad_mpc(solver, N)
        x = d["x0"].copy()
        us = []
        for _ in range(8):  # along a closed loop, where roll/pitch and thrust bounds become active
            r = mpc.solve(x)
            us.append(r.u)
            x = d["A"] @ x + d["B"] @ r.u[0]
        plans[solver] = np.array(us)
        if solver == "osqp":
            z = np.concatenate([r.x.ravel(), r.u.ravel()])
            zs = exact_active_set_solution(mpc, z)
            np.testing.assert_allclose(r.u, zs[mpc.qp.nX:].reshape(N, 4), atol=1e-4)
    for solver in ("daqp", "casadi"):
        np.testing.assert_allclose(plans[solver], plans["osqp"], atol=1e-4)


def test_some_input_bound_is_active_in_the_comparison():
    mpc, d = quad_mpc("daqp")
    r = mpc.solve(d["x0"])
    assert np.any(np.isclose(r.u, d["u_max"], atol=1e-6) | np.isclose(r.u, d["u_min"], atol=1e-6))


@pytest.mark.parametrize("solver", SOLVERS)
def test_plans_satisfy_constraints_and_dynamics(solver):
    mpc, d = quad_mpc(solver)
    x = d["x0"].copy()
    for _ in range(10):
        r = mpc.solve(x)
        assert np.all(r.u >= d["u_min"] - 1e-6) and np.all(r.u <= d["u_max"] + 1e-6)
        assert np.all(r.x[1:] >= d["x_min"] - 1e-6) and np.all(r.x[1:] <= d["x_max"] + 1e-6)
        np.testing.assert_allclose(r.x[1:], r.x[:-1] @ d["A"].T + r.u @ d["B"].T, atol=1e-6)
        # cost in the project's convention, recomputed from the plan (no 1/2)
        dx = r.x - d["x_ref"]
        J = sum(dx[k] @ d["G"] @ dx[k] + r.u[k] @ d["E"] @ r.u[k] for k in range(10)) + dx[10] @ d["P"] @ dx[10]
        assert r.cost == pytest.approx(J, rel=1e-6, abs=1e-8)
        x = d["A"] @ x + d["B"] @ r.u[0]


def test_prestabilised_daqp_agrees_on_unstable_constrained_cartpole():
    d = cartpole()
    res = {}
    for solver in SOLVERS:
        mpc = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], 40, "dare", x_min=d["x_min"], x_max=d["x_max"],
                          u_min=-2.0, u_max=2.0, solver=solver)
        res[solver] = mpc.solve(d["x0"])
    assert np.abs(res["daqp"].u).max() >= 2.0 - 1e-6  # the input bound is active
    for solver in ("daqp", "casadi"):
        np.testing.assert_allclose(res[solver].u, res["osqp"].u, atol=1e-4)


@pytest.mark.parametrize("plugin", [p for p in ("qrqp", "proxqp") if casadi.has_conic(p)])
def test_casadi_plugins_agree(plugin):
    ref, d = quad_mpc("daqp")
    mpc, _ = quad_mpc("casadi", plugin=plugin)
    np.testing.assert_allclose(mpc.solve(d["x0"]).u, ref.solve(d["x0"]).u, atol=1e-4)


def test_casadi_osqp_plugin_starts_from_its_last_solution_and_from_zero_after_a_matrix_change(capfd):
    """Without x0 / lam_x0 / lam_a0 CasADi's osqp plugin starts every call from zero; the backend hands it its last
    solution (primal and dual) while the constraint matrix is unchanged, and zero after a change of it (a warm
    start across a matrix change once stopped 8e-4 off, tests/test_linear_mpc_third_party.py). Seen in OSQP's own
    iteration report: the same state again is solved at the first termination check (every 10 iterations) from the
    optimum, where a start from zero takes more; the plans are DAQP's (exact) on every path."""
    import re

    mpc, d = quad_mpc("casadi", solver_options={"osqp": {"verbose": True}})
    ref, _ = quad_mpc("daqp")
    x = d["x0"]
    A2 = d["A"] * 1.001  # every nonzero changes: new matrix values, same pattern
    steps = [(x, None, "cold"), (x, None, "warm"), (x, (A2, d["B"]), "cold"), (x, (A2, d["B"]), "warm"),
             (x, None, "cold")]
    capfd.readouterr()
    iters = []
    for x, dyn, path in steps:
        r = mpc.solve(x) if dyn is None else mpc.solve(x, dynamics=dyn)
        out = capfd.readouterr().out
        assert r.path == path
        iters.append(int(re.findall(r"number of iterations:\s+(\d+)", out)[-1]))
        exact = ref.solve(x) if dyn is None else ref.solve(x, dynamics=dyn)
        np.testing.assert_allclose(r.u, exact.u, atol=1e-6)
    assert iters[1] <= 10 and iters[3] <= 10, iters
    assert min(iters[0], iters[2], iters[4]) > 10, iters


def hand_built_ltv(As, Bs, cs, G, E, P, x0):
    """Unconstrained LTV affine MPC by explicit condensing: X = Phi x0 + Gam U + w, then one linear solve."""
    N, n, m = Bs.shape[0], Bs.shape[1], Bs.shape[2]
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, N * m))
    w = np.zeros((N + 1) * n)
    Phi[:n] = np.eye(n)
    for k in range(N):
        r, rn = slice(k * n, (k + 1) * n), slice((k + 1) * n, (k + 2) * n)
        Phi[rn] = As[k] @ Phi[r]
        Gam[rn] = As[k] @ Gam[r]
        Gam[rn, k * m:(k + 1) * m] = Bs[k]
        w[rn] = As[k] @ w[r] + cs[k]
    Qb = np.zeros(((N + 1) * n, (N + 1) * n))
    for k in range(N):
        Qb[k * n:(k + 1) * n, k * n:(k + 1) * n] = G
    Qb[N * n:, N * n:] = P
    Rb = np.kron(np.eye(N), E)
    H = Gam.T @ Qb @ Gam + Rb
    f = Gam.T @ Qb @ (Phi @ x0 + w)
    U = np.linalg.solve(H, -f)
    X = Phi @ x0 + Gam @ U + w
    return U.reshape(N, m), X.reshape(N + 1, n)


@pytest.mark.parametrize("solver", SOLVERS)
def test_ltv_affine_matches_hand_built_qp(solver):
    rng = np.random.default_rng(5)
    n, m, N = 3, 2, 6
    G, E, P = np.eye(n), 0.5 * np.eye(m), 2 * np.eye(n)
    mpc = L.LinearMPC((np.eye(n), np.ones((n, m))), G, E, N, P, solver=solver)
    for _trial in range(2):  # matrix values change between solves (OSQP updates Ax only)
        As = np.eye(n) + 0.2 * rng.normal(size=(N, n, n))
        Bs = rng.normal(size=(N, n, m))
        cs = 0.1 * rng.normal(size=(N, n))
        x0 = rng.normal(size=n)
        U, X = hand_built_ltv(As, Bs, cs, G, E, P, x0)
        r = mpc.solve(x0, dynamics=(As, Bs, cs))
        np.testing.assert_allclose(r.u, U, atol=1e-5)
        np.testing.assert_allclose(r.x, X, atol=1e-5)


@pytest.mark.parametrize("solver", SOLVERS)
def test_polytopic_constraints_hold_and_agree(solver):
    # double integrator, keep-out half-plane x + v >= lb_k that moves with k
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    N = 15
    C = np.array([[1.0, 1.0]])
    D = np.zeros((1, 1))
    lb = np.linspace(-0.5, 0.2, N + 1)[:, None]
    ub = np.full((N + 1, 1), np.inf)
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), N, np.eye(2), u_min=-5, u_max=5, solver=solver,
                      n_constraints=1)
    ref = L.LinearMPC((A, B), np.eye(2), np.eye(1), N, np.eye(2), u_min=-5, u_max=5, solver="osqp",
                      constraints=(C, D, lb, ub), solver_options={"eps_abs": 1e-9, "eps_rel": 1e-9})
    x0 = np.array([-0.4, 0.0])
    r = mpc.solve(x0, constraints=(C, D, lb, ub))
    val = r.x @ C.T
    assert np.all(val[1:, 0] >= lb[1:, 0] - 1e-6)
    assert np.any(np.isclose(val[1:, 0], lb[1:, 0], atol=1e-5))  # the rows bind
    np.testing.assert_allclose(r.u, ref.solve(x0).u, atol=1e-4)


@pytest.mark.parametrize("solver", SOLVERS)
def test_reset_controller_repeats_a_fresh_one_bit_for_bit(solver):
    """Same input, same plan: after reset() a closed loop repeats a fresh controller's exactly, also when the
    polytopic rows change every step (OSQP scales a problem with the data it was set up with and adapts rho as
    it solves; before the fix a reset UAV keep-out MPC was 3e-9 off a fresh one)."""
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    N = 8

    def rows(k):  # a half-plane that turns with k: x1 + a_k x2 <= 1
        C = np.zeros((N + 1, 1, 2))
        C[:, 0] = [1.0, 0.3 + 0.1 * np.sin(k)]
        return C, np.zeros((N, 1, 1)), np.full((N + 1, 1), -np.inf), np.ones((N + 1, 1))

    def make():
        return L.LinearMPC((A, B), np.eye(2), np.array([[0.1]]), N, "dare", u_min=-2, u_max=2, solver=solver,
                           x_ref=np.array([2.0, 0.0]), rate_weight=np.array([[1.0]]), constraints=rows(0),
                           soft_constraints=True)

    def loop(mpc):
        mpc.reset()
        x, us = np.array([-1.0, 0.0]), []
        for k in range(12):
            u = mpc.solve(x, constraints=rows(k)).u[0]
            us.append(u)
            x = A @ x + B @ u
        return np.array(us)

    reused = make()
    first, again, fresh = loop(reused), loop(reused), loop(make())
    np.testing.assert_array_equal(first, again)  # the same object after reset()
    np.testing.assert_array_equal(first, fresh)  # a fresh object
