"""LinearMPC against closed forms: dlqr equivalence with P = DARE, the DARE cost-to-go, exact ZOH."""

import control
import numpy as np
import pytest

import linear_mpc as L

SOLVERS = ["osqp", "daqp", "casadi"]


def random_stabilizable(seed: int, n: int, m: int):
    """A random (A, B) with unstable modes, checked stabilisable by the PBH test (independent of linear_mpc)."""
    rng = np.random.default_rng(seed)
    while True:
        A = rng.normal(size=(n, n)) * (1.2 / np.sqrt(n))
        B = rng.normal(size=(n, m))
        ok = True
        for lam in np.linalg.eigvals(A):
            if abs(lam) >= 1:
                ok &= np.linalg.matrix_rank(np.hstack([A - lam * np.eye(n), B]), tol=1e-8) == n
        if ok and np.max(np.abs(np.linalg.eigvals(A))) > 1:
            return A, B


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("horizon", [1, 5, 20])
def test_first_input_equals_dlqr(solver, horizon):
    for seed in range(3):
        n, m = 3 + seed % 2, 1 + seed % 2
        A, B = random_stabilizable(seed, n, m)
        rng = np.random.default_rng(100 + seed)
        Gh = rng.normal(size=(n, n))
        G = Gh @ Gh.T + 0.1 * np.eye(n)
        E = np.diag(rng.uniform(0.5, 2.0, size=m))
        K, S, _ = control.dlqr(A, B, G, E)
        mpc = L.LinearMPC((A, B), G, E, horizon, "dare", solver=solver)
        for _ in range(2):
            x0 = rng.normal(size=n)
            res = mpc.solve(x0)
            np.testing.assert_allclose(res.u[0], -K @ x0, atol=1e-5)
            # with P the DARE solution, the optimal cost is the infinite-horizon cost-to-go x0' S x0 (no 1/2)
            np.testing.assert_allclose(res.cost, x0 @ S @ x0, rtol=1e-5, atol=1e-6)
            assert res.x.shape == (horizon + 1, n) and res.u.shape == (horizon, m)
            np.testing.assert_allclose(res.x[0], x0)


def test_dare_terminal_matches_control_dare():
    A, B = random_stabilizable(7, 4, 2)
    G, E = np.eye(4), np.eye(2)
    X, _, _ = control.dare(A, B, G, E)
    mpc = L.LinearMPC((A, B), G, E, 3, "dare")
    np.testing.assert_allclose(mpc.P, X, rtol=1e-10, atol=1e-10)


def test_equ5_without_terminal_cost_is_finite_horizon_lqr():
    # P=None: the first input is the finite-horizon Riccati recursion's gain with P_N = 0.
    A, B = random_stabilizable(3, 3, 1)
    G, E, N = np.eye(3), np.eye(1), 4
    Pk = np.zeros((3, 3))
    for _ in range(N):
        K = np.linalg.solve(E + B.T @ Pk @ B, B.T @ Pk @ A)
        Pk = G + A.T @ Pk @ (A - B @ K)
    x0 = np.array([0.3, -1.0, 0.5])
    for solver in SOLVERS:
        res = L.LinearMPC((A, B), G, E, N, solver=solver).solve(x0)
        np.testing.assert_allclose(res.u[0], -K @ x0, atol=1e-6)
        np.testing.assert_allclose(res.cost, x0 @ Pk @ x0, rtol=1e-6)


def test_discretize_double_integrator_closed_form():
    dt = 0.3
    Ad, Bd = L.discretize([[0, 1], [0, 0]], [[0], [1]], dt)
    np.testing.assert_allclose(Ad, [[1, dt], [0, 1]], atol=1e-14)
    np.testing.assert_allclose(Bd, [[dt**2 / 2], [dt]], atol=1e-14)


def test_discretize_matches_control_c2d_and_statespace_models():
    rng = np.random.default_rng(0)
    Ac, Bc = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    sysc = control.ss(Ac, Bc, np.eye(4), 0)
    sysd = control.c2d(sysc, 0.1, method="zoh")
    Ad, Bd = L.discretize(Ac, Bc, 0.1)
    np.testing.assert_allclose(Ad, sysd.A, atol=1e-12)
    np.testing.assert_allclose(Bd, sysd.B, atol=1e-12)
    # continuous StateSpace with dt is discretised exactly; discrete StateSpace used as is
    m1 = L.LinearMPC(sysc, np.eye(4), np.eye(2), 3, dt=0.1)
    np.testing.assert_allclose(m1.A, sysd.A, atol=1e-12)
    assert m1.dt == 0.1
    m2 = L.LinearMPC(sysd, np.eye(4), np.eye(2), 3)
    np.testing.assert_allclose(m2.B, sysd.B, atol=0)
    assert m2.dt == pytest.approx(0.1)
    with pytest.raises(ValueError, match="dt"):
        L.LinearMPC(sysc, np.eye(4), np.eye(2), 3)


def test_q_r_aliases():
    A, B = random_stabilizable(1, 2, 1)
    a = L.LinearMPC((A, B), Q=np.eye(2), R=np.eye(1), horizon=5).solve([1.0, 0.0])
    b = L.LinearMPC((A, B), np.eye(2), np.eye(1), 5).solve([1.0, 0.0])
    np.testing.assert_allclose(a.u, b.u, atol=1e-7)
    with pytest.raises(ValueError, match="alias"):
        L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, Q=np.eye(2))
