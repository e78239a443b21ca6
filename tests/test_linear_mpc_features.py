"""References, input-rate penalty, soft polytopic rows, warm start / reset, determinism."""

import numpy as np
import pytest

import linear_mpc as L

SOLVERS = ["osqp", "daqp", "casadi"]


def hand_built_tracking(A, B, G, E, P, Rd, N, x0, xr, ur, u_prev):
    """Unconstrained tracking + rate-penalty MPC as one dense least-squares problem in U (independent build)."""
    n, m = B.shape
    Phi = np.vstack([np.linalg.matrix_power(A, k) for k in range(N + 1)])
    Gam = np.zeros(((N + 1) * n, N * m))
    for k in range(1, N + 1):
        for j in range(k):
            Gam[k * n:(k + 1) * n, j * m:(j + 1) * m] = np.linalg.matrix_power(A, k - 1 - j) @ B
    Qb = np.kron(np.eye(N + 1), G)
    Qb[N * n:, N * n:] = P
    Rb = np.kron(np.eye(N), E)
    D = np.eye(N * m) - np.eye(N * m, k=-m)  # du = D U - [u_prev, 0, ...]
    d0 = np.zeros(N * m)
    d0[:m] = u_prev
    Rdb = np.kron(np.eye(N), Rd)
    e = Phi @ x0 - xr.ravel()
    H = Gam.T @ Qb @ Gam + Rb + D.T @ Rdb @ D
    f = Gam.T @ Qb @ e - Rb @ ur.ravel() - D.T @ Rdb @ d0
    U = np.linalg.solve(H, -f)
    X = (Phi @ x0 + Gam @ U).reshape(N + 1, n)
    dx = X - xr
    du = (D @ U - d0).reshape(N, m)
    Ur = U.reshape(N, m)
    J = sum(dx[k] @ G @ dx[k] + (Ur[k] - ur[k]) @ E @ (Ur[k] - ur[k]) + du[k] @ Rd @ du[k] for k in range(N))
    J += dx[N] @ P @ dx[N]
    return Ur, J


@pytest.mark.parametrize("solver", SOLVERS)
def test_reference_trajectories_and_rate_penalty_match_hand_built(solver):
    rng = np.random.default_rng(2)
    n, m, N = 3, 2, 7
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    G, E, P = np.diag([1.0, 2.0, 0.5]), np.diag([0.3, 0.2]), 3 * np.eye(n)
    Rd = np.array([[1.0, 0.2], [0.2, 0.5]])
    mpc = L.LinearMPC((A, B), G, E, N, P, rate_weight=Rd, solver=solver)
    for _ in range(2):
        x0 = rng.normal(size=n)
        xr = rng.normal(size=(N + 1, n))
        ur = rng.normal(size=(N, m))
        up = rng.normal(size=m)
        U, J = hand_built_tracking(A, B, G, E, P, Rd, N, x0, xr, ur, up)
        r = mpc.solve(x0, x_ref=xr, u_ref=ur, u_prev=up)
        np.testing.assert_allclose(r.u, U, atol=1e-5)
        assert r.cost == pytest.approx(J, rel=1e-6)
    # constant references broadcast; default u_prev is the last planned first input
    x0 = rng.normal(size=n)
    last = mpc.solve(x0, x_ref=np.ones(n), u_ref=np.zeros(m)).u[0]
    U, _ = hand_built_tracking(A, B, G, E, P, Rd, N, x0, np.ones((N + 1, n)), np.zeros((N, m)), last)
    np.testing.assert_allclose(mpc.solve(x0, x_ref=np.ones(n)).u, U, atol=1e-5)


def test_rate_penalty_smooths_inputs():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    plain = L.LinearMPC((A, B), np.eye(2), 0.01 * np.eye(1), 20, "dare")
    smooth = L.LinearMPC((A, B), np.eye(2), 0.01 * np.eye(1), 20, "dare", rate_weight=10.0)
    x0 = np.array([1.0, 0.0])
    du_plain = np.abs(np.diff(np.r_[0.0, plain.solve(x0).u[:, 0]])).max()
    du_smooth = np.abs(np.diff(np.r_[0.0, smooth.solve(x0, u_prev=[0.0]).u[:, 0]])).max()
    assert du_smooth < 0.5 * du_plain


@pytest.mark.parametrize("solver", SOLVERS)
def test_soft_polytopic_rows(solver):
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.5], [1.0]])
    C = np.array([[1.0, 0.0]])
    D = np.zeros((1, 1))
    kw = dict(u_min=-1.0, u_max=1.0, constraints=(C, D, [-np.inf], [1.0]), solver=solver)
    soft = L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, "dare", soft_constraints=True, slack_weights=(1e4, 1.0), **kw)
    r = soft.solve([0.9, 2.0])
    assert r.slack_c.shape == (6, 1)
    assert r.slack_c[0, 0] == pytest.approx(0.0, abs=1e-6)  # step 0 holds: 0.9 <= 1
    assert r.slack_c[1, 0] == pytest.approx(1.4, abs=1e-3)  # x_1[0] = 2.4 at best
    feasible = soft.solve([0.0, 0.0])
    assert feasible.slack_c.max() <= 1e-6


def test_same_input_same_result_and_reset_clears_state():
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.5], [1.0]])
    mk = lambda: L.LinearMPC((A, B), np.eye(2), np.eye(1), 8, "dare", u_min=-0.5, u_max=0.5, rate_weight=1.0)  # noqa: E731
    a, b = mk(), mk()
    xs = [np.array([3.0, 0.0]), np.array([2.5, -0.4]), np.array([2.0, -0.6])]
    ra = [a.solve(x).u for x in xs]
    rb = [b.solve(x).u for x in xs]
    for u1, u2 in zip(ra, rb):
        np.testing.assert_array_equal(u1, u2)
    assert a.last_plan is not None
    a.reset(seed=0)
    assert a.last_plan is None
    # after reset the rate penalty starts again from u_prev = 0, like a fresh controller
    np.testing.assert_allclose(a.solve(xs[0]).u, ra[0], atol=1e-7)


def test_result_fields_and_timing():
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.5], [1.0]])
    for solver in SOLVERS:
        mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 4, u_min=-1, u_max=1, solver=solver)
        r = mpc.solve([1.0, 0.0])
        assert r.solver == solver and r.fallback is None and r.slack_x is None and r.slack_c is None
        # one status vocabulary on every backend; the solver's own text is kept apart
        assert r.solve_time > 0 and r.status == "optimal" and r.solver_status
        # iterations: a count where the solver reports one, None (never -1) on CasADi's osqp plugin
        assert (r.iterations is None) if solver == "casadi" else (isinstance(r.iterations, int) and r.iterations > 0)
        np.testing.assert_allclose(mpc.control([1.0, 0.0]), r.u[0], atol=1e-7)
        assert mpc.setup_time > 0


@pytest.mark.parametrize("solver", SOLVERS)
def test_ltv_nonzeros_outside_model_pattern_grow_the_structure(solver):
    A = np.diag([1.0, 0.9])  # sparse pattern: no off-diagonal entries
    B = np.array([[0.0], [1.0]])
    sparse = L.LinearMPC((A, B), np.eye(2), np.eye(1), 4, np.eye(2), u_min=-1, u_max=1, solver=solver)
    dense = L.LinearMPC((A, B), np.eye(2), np.eye(1), 4, np.eye(2), u_min=-1, u_max=1, solver=solver,
                        dynamics_sparsity="dense")
    assert sparse.qp.A.nnz < dense.qp.A.nnz
    x0 = np.array([1.0, -0.5])
    np.testing.assert_allclose(sparse.solve(x0).u, dense.solve(x0).u, atol=1e-6)
    A2 = np.array([[1.0, 0.1], [0.0, 1.0]])
    B2 = np.array([[0.05], [0.1]])
    r1 = sparse.solve(x0, dynamics=(A2, B2))
    assert sparse.qp.structure_version == 1  # pattern grew once
    r2 = dense.solve(x0, dynamics=(A2, B2))
    assert dense.qp.structure_version == 0
    np.testing.assert_allclose(r1.u, r2.u, atol=1e-6)
    np.testing.assert_allclose(r1.x[1:], r1.x[:-1] @ A2.T + r1.u @ B2.T, atol=1e-6)
    # back to the model's own matrices: same pattern, values only
    np.testing.assert_allclose(sparse.solve(x0, dynamics=(A, B)).u, dense.solve(x0, dynamics=(A, B)).u, atol=1e-6)
    assert sparse.qp.structure_version == 1


def test_per_solve_dynamics_and_constraints_do_not_carry_over():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    C, D = np.array([[1.0, 0.0]]), np.zeros((1, 1))
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 6, "dare", n_constraints=1)
    fresh = L.LinearMPC((A, B), np.eye(2), np.eye(1), 6, "dare")
    x0 = np.array([1.0, 0.0])
    base = fresh.solve(x0).u
    r = mpc.solve(x0, dynamics=(1.01 * A, B, [0.0, 0.05]), constraints=(C, D, [-np.inf], [1.05]))
    assert not np.allclose(r.u, base, atol=1e-3)
    np.testing.assert_allclose(mpc.solve(x0).u, base, atol=1e-6)  # model dynamics, inactive rows again


def test_polytopic_rows_store_only_their_nonzeros_and_grow_on_demand():
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.5], [1.0]])
    N, C = 10, np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    row = (C, np.zeros((3, 1)), -np.ones(3), np.ones(3))
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), N, u_min=-1, u_max=1, constraints=row)
    rows = mpc.qp.A[mpc.qp.rows_c]
    assert rows.nnz == (N + 1) * 3  # one nonzero per row and stage (a dense block would hold (N+1)*3*2 + N*3)
    ref = L.LinearMPC((A, B), np.eye(2), np.eye(1), N, u_min=-1, u_max=1, constraints=row, solver="daqp")
    np.testing.assert_allclose(mpc.solve([0.5, 0.2]).u, ref.solve([0.5, 0.2]).u, atol=1e-6)
    # per-solve values with a new nonzero (an input part) grow the pattern once and are honoured
    row2 = (C, np.array([[0.0], [0.0], [1.0]]), -np.ones(3), np.ones(3))
    version = mpc.qp.structure_version
    r, r_ref = mpc.solve([0.5, 0.2], constraints=row2), ref.solve([0.5, 0.2], constraints=row2)
    assert mpc.qp.structure_version == version + 1
    mpc.solve([0.5, 0.2], constraints=row2)
    assert mpc.qp.structure_version == version + 1  # once
    np.testing.assert_allclose(r.u, r_ref.u, atol=1e-6)
    assert np.all(np.abs(r.x[:-1, 0] + r.u[:, 0]) <= 1 + 1e-6)  # the mixed row holds from k = 0
