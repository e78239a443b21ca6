"""Terminal sets (SPEC 11): ``terminal_set=None | "equality" | "invariant" | (H, h)``.

Independent truths: the definition of the maximal positively invariant set checked by simulating the LQR closed
loop from sample points (inside: every constraint holds for 60 steps; a point the simulation keeps admissible is
inside); the fact that from a state inside the invariant set the constrained MPC with ``P = DARE`` applies the
LQR input ``-K x`` of ``control.dlqr``; recursive feasibility in closed loop; CVXPY with the CVXPY short course's
terminal-constrained control problem (in test_linear_mpc_third_party.py).
"""

import control
import numpy as np
import pytest

import linear_mpc as L
from linear_mpc.sets import max_invariant_set, remove_redundant_rows

SOLVERS = ["osqp", "daqp", "casadi"]
A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([[0.5], [1.0]])
BOUNDS = dict(x_min=-5.0, x_max=5.0, u_min=-1.0, u_max=1.0)


def admissible_forever(x, Acl, K, steps=60):
    for _ in range(steps):
        if np.any(np.abs(x) > 5 + 1e-9) or np.any(np.abs(K @ x) > 1 + 1e-9):
            return False
        x = Acl @ x
    return True


def test_invariant_set_is_the_maximal_admissible_set_of_the_lqr_loop():
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, "dare", terminal_set="invariant", **BOUNDS)
    H, lo, hi = mpc.terminal_rows
    assert np.all(np.isneginf(lo))
    K = control.dlqr(A, B, np.eye(2), np.eye(1))[0]
    np.testing.assert_allclose(mpc.terminal_gain, K, atol=1e-9)
    Acl = A - B @ K
    rng = np.random.default_rng(0)
    pts = rng.uniform(-6, 6, size=(2000, 2))
    inside = np.all(pts @ H.T <= hi + 1e-9, axis=1)
    truth = np.array([admissible_forever(x, Acl, K) for x in pts])
    # the set is exactly the points whose closed loop stays admissible (a band of 1e-6 at the boundary aside)
    margin = np.min(np.abs(pts @ H.T - hi) / np.linalg.norm(H, axis=1), axis=1)
    far = margin > 1e-6
    assert inside.sum() > 50 and (~inside).sum() > 50
    np.testing.assert_array_equal(inside[far], truth[far])
    # no redundant rows: removing any one row changes the set
    assert len(remove_redundant_rows(H, hi)[1]) == len(hi)


def test_max_invariant_set_of_a_scalar_loop_in_closed_form():
    # x+ = 0.5 x, |x| <= 2, |K x| <= 1 with K = 1: O_inf = {|x| <= 1}
    H, h = max_invariant_set(np.array([[0.5]]), np.array([[1.0], [-1.0], [1.0], [-1.0]]),
                             np.array([2.0, 2.0, 1.0, 1.0]))
    assert len(h) == 2
    np.testing.assert_allclose(np.sort(h / np.abs(H[:, 0])), [1.0, 1.0])
    with pytest.raises(ValueError, match="Schur"):
        max_invariant_set(np.array([[1.5]]), np.array([[1.0]]), np.array([1.0]))


@pytest.mark.parametrize("solver", SOLVERS)
def test_inside_the_invariant_set_mpc_applies_the_lqr_input(solver):
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, "dare", terminal_set="invariant", solver=solver, **BOUNDS)
    K = control.dlqr(A, B, np.eye(2), np.eye(1))[0]
    H, _, h = mpc.terminal_rows
    x0 = np.array([1.0, -0.5])
    assert np.all(H @ x0 <= h)
    r = mpc.solve(x0)
    np.testing.assert_allclose(r.u[0], -K @ x0, atol=1e-5)
    assert np.all(H @ r.x[-1] <= h + 1e-6)


def test_invariant_terminal_set_gives_recursive_feasibility():
    # N = 2 without a terminal set: some feasible starts lose feasibility along the closed loop; with the
    # invariant set none does (the textbook guarantee)
    rng = np.random.default_rng(1)
    starts = rng.uniform(-5, 5, size=(100, 2))

    def lost(ts):
        mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 2, "dare", terminal_set=ts, solver="daqp", **BOUNDS)
        n_feasible = n_lost = 0
        for x in starts:
            try:
                mpc.solve(x)
            except L.InfeasibleError:
                continue
            n_feasible += 1
            for _ in range(30):
                try:
                    x = A @ x + B @ mpc.control(x)
                except L.InfeasibleError:
                    n_lost += 1
                    break
        return n_feasible, n_lost

    f_none, l_none = lost(None)
    f_inv, l_inv = lost("invariant")
    assert l_none > 0 and f_none > f_inv > 20
    assert l_inv == 0


@pytest.mark.parametrize("solver", SOLVERS)
def test_equality_terminal_set_reaches_the_reference(solver):
    m = L.LinearMPC((A, B), np.eye(2), np.eye(1), 8, terminal_set="equality", u_min=-1, u_max=1, solver=solver)
    r = m.solve([3.0, 0.0])
    np.testing.assert_allclose(r.x[-1], 0.0, atol=1e-6)
    ref = np.array([1.0, 0.0])
    r = m.solve([3.0, 0.0], x_ref=ref)  # x_N follows the state reference
    np.testing.assert_allclose(r.x[-1], ref, atol=1e-6)
    r = m.solve([3.0, 0.0])  # and back to the default
    np.testing.assert_allclose(r.x[-1], 0.0, atol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_given_terminal_polytope_holds_and_backends_agree(solver):
    H = np.array([[-1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    h = np.array([-0.5, 0.1, 0.8])  # p_N >= 0.5 while the cost pulls to 0: active
    ref = L.LinearMPC((A, B), np.eye(2), np.eye(1), 6, terminal_set=(H, h), u_min=-1, u_max=1, solver="daqp")
    m = L.LinearMPC((A, B), np.eye(2), np.eye(1), 6, terminal_set=(H, h), u_min=-1, u_max=1, solver=solver)
    r = m.solve([2.0, 0.5])
    assert np.all(H @ r.x[-1] <= h + 1e-6) and np.any(H @ r.x[-1] > h - 1e-4)  # active
    np.testing.assert_allclose(r.u, ref.solve([2.0, 0.5]).u, atol=1e-4)


def test_terminal_rows_are_stored_at_stage_n_only():
    # "equality" adds n rows (not (N+1) n as a polytopic x_N = 0 would), each with one nonzero
    N = 20
    base = L.LinearMPC((A, B), np.eye(2), np.eye(1), N, u_min=-1, u_max=1)
    eq = L.LinearMPC((A, B), np.eye(2), np.eye(1), N, u_min=-1, u_max=1, terminal_set="equality")
    assert eq.qp.n_con - base.qp.n_con == 2
    assert eq.qp.A.nnz - base.qp.A.nnz == 2


def test_terminal_set_errors():
    with pytest.raises(ValueError, match="terminal_set must be one of"):
        L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, terminal_set="box")
    with pytest.raises(ValueError, match=r"terminal_set H must have shape \(r, 2\)"):
        L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, terminal_set=(np.eye(3), np.ones(3)))
    with pytest.raises(ValueError, match="not finitely determined|finite state or input bounds"):
        L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, "dare", terminal_set="invariant")
