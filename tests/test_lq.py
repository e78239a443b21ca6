"""LQ ground truth (mpc_bridge.lq) against python-control, closed-loop simulation and a condensed QP."""

import control
import numpy as np
import pytest
import torch

from mpc_bridge.lq import LQProblem

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
G = np.diag([1.0, 0.5])
E = np.array([[0.1]])


def random_problem(seed, n=3, m=2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    L = rng.normal(size=(n, n))
    G = L @ L.T + 0.1 * np.eye(n)
    M = rng.normal(size=(m, m))
    E = M @ M.T + 0.5 * np.eye(m)
    return A, B, G, E


@pytest.mark.parametrize("seed", range(5))
def test_dare_and_gain_match_python_control(seed):
    A, B, G, E = random_problem(seed)
    p = LQProblem(A, B, G, E)
    K, S, _ = control.dlqr(A, B, G, E)
    X, _, _ = control.dare(A, B, G, E)
    np.testing.assert_allclose(p.discounted_dare(), X, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(p.discounted_dare(), S, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(p.gain(), K, rtol=1e-8, atol=1e-8)
    # closed loop is stable
    assert np.max(np.abs(np.linalg.eigvals(p.closed_loop()))) < 1


@pytest.mark.parametrize("gamma", [0.5, 0.9, 0.99])
def test_discounted_gain_matches_dlqr_of_scaled_system(gamma):
    # dlqr(sqrt(g)A, sqrt(g)B) has gain (E + g B'PB)^-1 g B'PA: the discounted gain
    p = LQProblem(A, B, G, E, gamma=gamma)
    g = np.sqrt(gamma)
    K, S, _ = control.dlqr(g * A, g * B, G, E)
    np.testing.assert_allclose(p.discounted_dare(), S, rtol=1e-8)
    np.testing.assert_allclose(p.gain(), K, rtol=1e-8)


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_cost_to_go_equals_simulated_discounted_cost(gamma):
    p = LQProblem(A, B, G, E, gamma=gamma)
    K = p.gain()
    x0 = np.array([1.0, -0.5])
    x, total = x0.copy(), 0.0
    for k in range(3000):
        u = -K @ x
        total += gamma**k * (x @ G @ x + u @ E @ u)
        x = A @ x + B @ u
    assert p.cost_to_go(x0) == pytest.approx(total, rel=1e-9)
    assert p.v_star(x0) == pytest.approx(-total, rel=1e-9)


@pytest.mark.parametrize("gamma", [0.8, 1.0])
def test_q_star_bellman_and_argmax(gamma):
    A3, B3, G3, E3 = random_problem(7)
    p = LQProblem(A3, B3, G3, E3, gamma=gamma)
    rng = np.random.default_rng(0)
    s = rng.normal(size=(20, 3))
    a = rng.normal(size=(20, 2))
    P = p.discounted_dare()
    # definition, by hand
    nxt = s @ A3.T + a @ B3.T
    hand = -(np.einsum("bi,ij,bj->b", s, G3, s) + np.einsum("bi,ij,bj->b", a, E3, a))
    hand -= gamma * np.einsum("bi,ij,bj->b", nxt, P, nxt)
    np.testing.assert_allclose(p.q_star(s, a), hand, rtol=1e-12)
    # Q*(s, a) = r(s, a) + gamma V*(s')
    np.testing.assert_allclose(p.q_star(s, a), p.reward(s, a) + gamma * p.v_star(p.step(s, a)), rtol=1e-12)
    # max_a Q* = V* at a = -Ks (the Bellman equation of the DARE), and any other action is worse
    a_star = p.optimal_action(s)
    np.testing.assert_allclose(a_star, -s @ p.gain().T)
    np.testing.assert_allclose(p.q_star(s, a_star), p.v_star(s), rtol=1e-9)
    assert np.all(p.q_star(s, a_star + 0.1 * rng.normal(size=a.shape)) < p.q_star(s, a_star))
    # scalar shapes
    assert isinstance(p.q_star(s[0], a[0]), float)
    assert isinstance(p.v_star(s[0]), float)


def condensed_first_action(A, B, G, E, P, x0, N):
    """Minimise sum_{k<N} x'Gx + u'Eu + x_N'P x_N by the condensed normal equations (independent of Riccati)."""
    n, m = B.shape
    # x_k = A^k x0 + sum_{j<k} A^{k-1-j} B u_j
    Phi = np.vstack([np.linalg.matrix_power(A, k) for k in range(N + 1)])
    Gam = np.zeros(((N + 1) * n, N * m))
    for k in range(1, N + 1):
        for j in range(k):
            Gam[k * n : (k + 1) * n, j * m : (j + 1) * m] = np.linalg.matrix_power(A, k - 1 - j) @ B
    Qbar = np.kron(np.eye(N + 1), G)
    Qbar[N * n :, N * n :] = P
    Rbar = np.kron(np.eye(N), E)
    H = Gam.T @ Qbar @ Gam + Rbar
    f = Gam.T @ Qbar @ Phi @ x0
    U = np.linalg.solve(H, -f)
    return U.reshape(N, m), Phi, Gam


@pytest.mark.parametrize("N", [1, 2, 5, 12])
def test_equ8_with_true_model_and_terminal_q_picks_equ6_first_action(N):
    """SPEC section 4: reward form with terminal -s'Ps (= max_a Q) gives the equ6 plan, first action -K x0."""
    A3, B3, G3, E3 = random_problem(3)
    p = LQProblem(A3, B3, G3, E3)
    P = p.discounted_dare()
    x0 = np.array([0.7, -1.2, 0.4])
    U, _, _ = condensed_first_action(A3, B3, G3, E3, P, x0, N)
    K_ctrl, _, _ = control.dlqr(A3, B3, G3, E3)
    np.testing.assert_allclose(U[0], -K_ctrl @ x0, rtol=1e-7, atol=1e-9)
    # equ8 objective with the torch callables: the equ6 plan maximises it
    dyn, rew, term = p.torch_model()

    def equ8(useq):
        s = torch.tensor(x0[None, :])
        total = torch.zeros(1, dtype=torch.float64)
        for k in range(N):
            a = useq[:, k, :]
            total = total + rew(s, a)
            s = dyn(s, a)
        return total + term(s)

    u_opt = torch.tensor(U[None])
    best = equ8(u_opt)
    rng = np.random.default_rng(1)
    for _ in range(10):
        pert = u_opt + 0.05 * torch.tensor(rng.normal(size=u_opt.shape))
        assert equ8(pert) < best
    # with the Bellman equation the optimum of equ8 equals V*(x0) = -x0'Px0
    assert float(best) == pytest.approx(p.v_star(x0), rel=1e-8)


def test_torch_model_matches_numpy_and_keeps_dtype():
    p = LQProblem(A, B, G, E, gamma=0.95)
    dyn, rew, term = p.torch_model()
    rng = np.random.default_rng(0)
    s = rng.normal(size=(8, 2))
    a = rng.normal(size=(8, 1))
    ts, ta = torch.tensor(s, dtype=torch.float32), torch.tensor(a, dtype=torch.float32)
    out = dyn(ts, ta)
    assert out.dtype == torch.float32 and out.shape == (8, 2)
    np.testing.assert_allclose(out.numpy(), p.step(s, a), rtol=1e-5, atol=1e-6)
    assert rew(ts, ta).shape == (8,)
    np.testing.assert_allclose(rew(ts, ta).numpy(), p.reward(s, a), rtol=1e-5)
    np.testing.assert_allclose(term(ts).numpy(), p.v_star(s), rtol=1e-5)
    np.testing.assert_allclose(term(torch.tensor(s)).numpy(), p.v_star(s), rtol=1e-12)


def test_validation_errors():
    with pytest.raises(ValueError, match="A must be square"):
        LQProblem(np.ones((2, 3)), B, G, E)
    with pytest.raises(ValueError, match="B must have shape"):
        LQProblem(A, np.ones((3, 1)), G, E)
    with pytest.raises(ValueError, match="G must"):
        LQProblem(A, B, np.array([[1.0, 2.0], [0.0, 1.0]]), E)
    with pytest.raises(ValueError, match="E must be positive definite"):
        LQProblem(A, B, G, np.zeros((1, 1)))
    with pytest.raises(ValueError, match="gamma"):
        LQProblem(A, B, G, E, gamma=1.5)
    with pytest.raises(ValueError, match="gamma"):
        LQProblem(A, B, G, E, gamma=0.0)
    with pytest.raises(ValueError, match="finite"):
        LQProblem(np.array([[np.nan, 0], [0, 1]]), B, G, E)
    # not stabilisable: an unstable mode the input cannot reach
    with pytest.raises(ValueError, match="stabilisable"):
        LQProblem(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), E).discounted_dare()
    p = LQProblem(A, B, G, E)
    with pytest.raises(ValueError, match="s must have shape"):
        p.q_star(np.zeros(3), np.zeros(1))
    with pytest.raises(ValueError, match="a must have shape"):
        p.q_star(np.zeros(2), np.zeros(2))


def test_discount_makes_unstabilisable_problem_solvable():
    # with gamma < 1/4 the unreachable mode 2 becomes sqrt(g)*2 < 1: the discounted DARE exists
    p = LQProblem(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1), gamma=0.2)
    x0 = np.array([1.0, 0.0])
    expected = sum((0.2 * 4.0) ** k for k in range(2000))  # cost of the uncontrolled mode: sum g^k 4^k
    assert p.cost_to_go(x0) == pytest.approx(expected, rel=1e-9)
