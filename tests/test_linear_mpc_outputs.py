"""Outputs (SPEC 11): ``C=``, ``D=``, ``Qy=``, ``y_ref=``, ``y_min=``, ``y_max=``; a ``StateSpace`` with a non-zero
``D``; ``E`` positive semidefinite (even zero) with a positive definite ``rate_weight``.

Independent truths: the same problem written out in CVXPY and solved by Clarabel (interior point, tolerance
1e-10); the state-weight identity ``G = C'Qy C`` without feedthrough.
"""

import control
import cvxpy as cp
import numpy as np
import pytest

import linear_mpc as L

SOLVERS = ["osqp", "daqp", "casadi"]
A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.9]])
B = np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.1]])
C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
D = np.array([[0.0, 0.0], [0.2, -0.1]])
N = 12


def cvxpy_plan(x0, G, E, P, Cy, Dy, Qy, y_ref, y_min, y_max, u_min, u_max, rate=None, u_prev=None):
    """The output MPC written out term by term (no 1/2), solved by Clarabel."""
    n, m = B.shape
    x = cp.Variable((N + 1, n))
    u = cp.Variable((N, m))
    cost = cp.quad_form(x[N], P)
    cons = [x[0] == x0]
    has_d = np.any(Dy != 0, axis=1)
    for k in range(N):
        y = Cy @ x[k] + Dy @ u[k]
        cost += cp.quad_form(x[k], G) + cp.quad_form(u[k], E) + cp.quad_form(y - y_ref, Qy)
        if rate is not None:
            cost += cp.quad_form(u[k] - (u_prev if k == 0 else u[k - 1]), rate)
        cons += [x[k + 1] == A @ x[k] + B @ u[k], u[k] >= u_min, u[k] <= u_max]
    for k in range(N + 1):  # output bounds: rows with D at k = 0..N-1, rows without D at k = 1..N
        for i in range(Cy.shape[0]):
            if (has_d[i] and k == N) or (not has_d[i] and k == 0):
                continue
            yi = Cy[i] @ x[k] + (Dy[i] @ u[k] if k < N else 0)
            cons += [yi <= y_max[i], yi >= y_min[i]]
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    return u.value, prob.value


@pytest.mark.parametrize("solver", SOLVERS)
def test_output_weight_reference_and_bounds_with_feedthrough_match_cvxpy(solver):
    G, E, P = 0.1 * np.eye(3), 0.01 * np.eye(2), np.eye(3)
    Qy, y_ref = np.diag([10.0, 1.0]), np.array([1.0, 0.0])
    y_min, y_max = np.array([-np.inf, -0.3]), np.array([0.3, 0.3])
    kw = dict(C=C, D=D, Qy=Qy, y_ref=y_ref, y_min=y_min, y_max=y_max, u_min=-2.0, u_max=2.0)
    mpc = L.LinearMPC((A, B), G, E, N, P, solver=solver, **kw)
    x0 = np.array([0.0, 0.2, -0.1])
    r = mpc.solve(x0)
    u_star, J_star = cvxpy_plan(x0, G, E, P, C, D, Qy, y_ref, y_min, y_max, -2.0, 2.0)
    np.testing.assert_allclose(r.u, u_star, atol=1e-4)
    assert r.cost == pytest.approx(J_star, rel=1e-6)
    y = r.x[1:] @ C.T
    assert np.max(y[:, 0]) <= 0.3 + 1e-6 and np.max(y[:, 0]) > 0.3 - 1e-4  # the y_max[0] bound is active
    # per-solve output reference
    r2 = mpc.solve(x0, y_ref=[0.5, 0.0])
    u2, _ = cvxpy_plan(x0, G, E, P, C, D, Qy, np.array([0.5, 0.0]), y_min, y_max, -2.0, 2.0)
    np.testing.assert_allclose(r2.u, u2, atol=1e-4)


def test_output_weight_without_feedthrough_is_the_state_weight_c_qy_c():
    Qy = np.diag([3.0, 0.5])
    a = L.LinearMPC((A, B), np.zeros((3, 3)), 0.1 * np.eye(2), N, C=C, Qy=Qy, u_min=-1, u_max=1, solver="daqp")
    b = L.LinearMPC((A, B), C.T @ Qy @ C, 0.1 * np.eye(2), N, u_min=-1, u_max=1, solver="daqp")
    x0 = np.array([1.0, -0.5, 0.3])
    ra, rb = a.solve(x0), b.solve(x0)
    np.testing.assert_allclose(ra.u, rb.u, atol=1e-9)
    assert ra.cost == pytest.approx(rb.cost, rel=1e-9)


def test_statespace_with_feedthrough_is_refused_unless_d_given():
    sys = control.ss(A, B, C, D, 0.1)
    with pytest.raises(ValueError, match="non-zero feedthrough D; pass D="):
        L.LinearMPC(sys, np.eye(3), np.eye(2), 5)
    mpc = L.LinearMPC(sys, 0.1 * np.eye(3), 0.01 * np.eye(2), N, np.eye(3), D=sys.D, Qy=np.eye(2), y_max=0.5,
                      u_min=-2, u_max=2, solver="daqp")
    np.testing.assert_array_equal(mpc.output[0], C)  # C taken from the model
    x0 = np.array([0.0, 0.2, -0.1])
    u_star, _ = cvxpy_plan(x0, 0.1 * np.eye(3), 0.01 * np.eye(2), np.eye(3), C, D, np.eye(2), np.zeros(2),
                           np.full(2, -np.inf), np.full(2, 0.5), -2.0, 2.0)
    np.testing.assert_allclose(mpc.solve(x0).u, u_star, atol=1e-4)
    # a StateSpace with D = 0 needs nothing
    L.LinearMPC(control.ss(A, B, C, 0, 0.1), np.eye(3), np.eye(2), 5)


@pytest.mark.parametrize("solver", SOLVERS)
def test_rate_only_penalty_with_zero_input_weight_matches_cvxpy(solver):
    # do-mpc's oscillating masses pose a rate-only input penalty (set_rterm(u=1e-4), no u'Ru term): E = 0
    Am = np.array([[0.763, 0.460, 0.115, 0.020], [-0.899, 0.763, 0.420, 0.115],
                   [0.115, 0.020, 0.763, 0.460], [0.420, 0.115, -0.899, 0.763]])
    Bm = np.array([[0.014], [0.063], [0.221], [0.367]])
    mpc = L.LinearMPC((Am, Bm), np.eye(4), np.zeros((1, 1)), 7, np.eye(4), rate_weight=1e-2, u_min=-0.5,
                      u_max=0.5, solver=solver)
    x0 = np.array([0.4, -0.3, 0.4, 0.2])
    r = mpc.solve(x0, u_prev=[[0.1]])  # u_prev accepts the shapes x0 does
    n, m = Bm.shape
    x, u = cp.Variable((8, n)), cp.Variable((7, m))
    cost = cp.sum_squares(x)
    cons = [x[0] == x0, cp.abs(u) <= 0.5]
    for k in range(7):
        cost += 1e-2 * cp.sum_squares(u[k] - (np.array([0.1]) if k == 0 else u[k - 1]))
        cons.append(x[k + 1] == Am @ x[k] + Bm @ u[k])
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    np.testing.assert_allclose(r.u, u.value, atol=1e-4)
    assert r.cost == pytest.approx(prob.value, rel=1e-6)


def test_input_weight_messages():
    Ai, Bi = np.eye(2), np.eye(2)
    bad = np.diag([1.0, -1.0])
    with pytest.raises(ValueError, match="E must be positive definite"):
        L.LinearMPC((Ai, Bi), np.eye(2), np.zeros((2, 2)), 3)
    with pytest.raises(ValueError, match="E must be positive definite"):
        L.LinearMPC((Ai, Bi), np.eye(2), bad, 3)
    with pytest.raises(ValueError, match="E must be positive semidefinite"):
        L.LinearMPC((Ai, Bi), np.eye(2), bad, 3, rate_weight=1.0)
    with pytest.raises(ValueError, match="E must be positive definite"):
        L.LinearMPC((Ai, Bi), np.eye(2), np.zeros((2, 2)), 3, rate_weight=[1.0, 0.0])  # rate only PSD
    with pytest.raises(ValueError, match="P='dare' needs a positive definite input weight"):
        L.LinearMPC((Ai, Bi), np.eye(2), np.zeros((2, 2)), 3, "dare", rate_weight=1.0)


def test_output_option_errors():
    with pytest.raises(ValueError, match="need the output map C="):
        L.LinearMPC((A, B), np.eye(3), np.eye(2), 3, y_max=1.0)
    with pytest.raises(ValueError, match=r"C must have shape \(py, 3\)"):
        L.LinearMPC((A, B), np.eye(3), np.eye(2), 3, C=np.eye(2))
    with pytest.raises(ValueError, match="y_min must be <= y_max"):
        L.LinearMPC((A, B), np.eye(3), np.eye(2), 3, C=C, y_min=1.0, y_max=0.0)
    with pytest.raises(ValueError, match="y_ref needs an output weight"):
        L.LinearMPC((A, B), np.eye(3), np.eye(2), 3, C=C).solve(np.zeros(3), y_ref=[1.0, 0.0])
