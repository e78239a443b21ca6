"""Problems written by others, solved by every backend and checked against their published or independent answers.

- python-control's finite-horizon MPT3 regulation test (``optimal_test.py::test_finite_horizon_simple``, from
  https://www.mpt3.org/UI/RegulationProblem): ``A = [[1, 1], [0, 1]]``, ``B = [[1], [0.5]]``, ``|x| <= 5``,
  ``|u| <= 1``, ``Q = I``, ``R = 1``, terminal cost ``Q``, 5 time points from ``x0 = (4, 0)``: published inputs
  ``(-1, -1, 0.1393, 0.3361)`` (4 decimals) and cost 32.4898 (relative 1e-5).
- The CVXPY short course's control example (n = 8, m = 2, T = 50, ``np.random.seed(1)``, ``A = I + 0.2 randn``,
  ``B = randn``, ``x0 = 3 randn``, ``||u||_inf <= 1``, ``x_T = 0``, cost ``sum ||x_{t+1}||^2 + ||u_t||^2``), solved
  by CVXPY + Clarabel: a terminal-equality problem.
- do-mpc's oscillating masses (its discrete example's ``A``, ``B``, ``sum x^2`` stage and terminal cost and
  rate-only input penalty) made tight and near-degenerate: ``|u| <= 0.3``, ``|x| <= 0.4853``.
- python-control's vehicle steering example (``steering-optimal.py``: bicycle model, wheelbase 3, ``Q = diag(0.1,
  10, 0.1)``, ``R = 0.1 I``, from (0, -2, 0) to (100, 2, 0) at 10 m/s, ``8 <= v <= 12``, ``|phi| <= 0.1``),
  successive linearisation on one reused backend, each step's QP re-solved exactly (cold DAQP active set).
"""

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

import linear_mpc as L
from linear_mpc.backends import DAQPBackend
from linear_mpc.examples import mpt3_regulation, oscillating_masses

SOLVERS = ["osqp", "daqp", "casadi"]


@pytest.mark.parametrize("solver", SOLVERS)
def test_mpt3_regulation_problem_published_values(solver):
    d = mpt3_regulation()
    mpc = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], d["N"], d["P"], x_min=d["x_min"], x_max=d["x_max"],
                      u_min=d["u_min"], u_max=d["u_max"], solver=solver)
    r = mpc.solve(d["x0"])
    np.testing.assert_almost_equal(r.u.ravel(), [-1, -1, 0.1393, 0.3361], decimal=4)  # published, as typed there
    np.testing.assert_almost_equal(r.u.ravel(), d["u_star"], decimal=4)
    assert r.cost == pytest.approx(32.4898, rel=1e-5)


@pytest.mark.parametrize("solver", SOLVERS)
def test_cvxpy_short_course_control_problem_with_terminal_equality(solver):
    rs = np.random.RandomState(1)  # the stream of the example's np.random.seed(1)
    n, m, T, alpha, beta = 8, 2, 50, 0.2, 3
    A = np.eye(n) + alpha * rs.randn(n, n)
    B = rs.randn(n, m)
    x0 = beta * rs.randn(n)
    x, u = cp.Variable((n, T + 1)), cp.Variable((m, T))
    cost, cons = 0, []
    for t in range(T):
        cost += cp.sum_squares(x[:, t + 1]) + cp.sum_squares(u[:, t])
        cons += [x[:, t + 1] == A @ x[:, t] + B @ u[:, t], cp.norm(u[:, t], "inf") <= 1]
    cons += [x[:, T] == 0, x[:, 0] == x0]
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    # J = sum_{k<N} x'x + u'u + x_N'x_N = CVXPY's cost + |x0|^2 (CVXPY sums x_1..x_T)
    mpc = L.LinearMPC((A, B), np.eye(n), np.eye(m), T, np.eye(n), u_min=-1, u_max=1, terminal_set="equality",
                      solver=solver)
    r = mpc.solve(x0)
    np.testing.assert_allclose(r.u, u.value.T, atol=1e-4)
    np.testing.assert_allclose(r.x[-1], 0.0, atol=1e-6)
    assert r.cost == pytest.approx(prob.value + x0 @ x0, rel=1e-6)


def masses(solver, **kw):
    d = oscillating_masses(tight=True)
    np.testing.assert_array_equal(d["A"][0], [0.763, 0.460, 0.115, 0.020])  # do-mpc's published model
    return L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], d["N"], d["P"], rate_weight=d["rate_weight"],
                       x_min=d["x_min"], x_max=d["x_max"], u_min=d["u_min"], u_max=d["u_max"], solver=solver, **kw)


def test_oscillating_masses_tight_near_degenerate_every_backend_agrees():
    exact = masses("osqp", solver_options="strict")
    ctrls = {s: masses(s) for s in SOLVERS}
    rng = np.random.default_rng(0)
    worst = dict.fromkeys(SOLVERS, 0.0)
    n_active = n_feasible = 0
    for x0 in rng.uniform(-0.4853, 0.4853, size=(60, 4)):
        try:
            ref = exact.solve(x0)
        except L.InfeasibleError:
            for c in ctrls.values():  # infeasible for every backend alike
                with pytest.raises(L.InfeasibleError):
                    c.solve(x0)
            continue
        n_feasible += 1
        n_active += bool(np.any(np.abs(ref.x[1:]) > 0.4853 - 1e-7) or np.any(np.abs(ref.u) > 0.3 - 1e-7))
        for s, c in ctrls.items():
            worst[s] = max(worst[s], float(np.abs(c.solve(x0).u - ref.u).max()))
    assert n_feasible > 20 and n_active > 10
    assert max(worst.values()) < 1e-4, worst
    assert worst["daqp"] < 1e-8  # the active-set solution is exact


def vehicle(x, u):
    return ca.vertcat(ca.cos(x[2]) * u[0], ca.sin(x[2]) * u[0], u[0] / 3.0 * ca.tan(u[1]))


@pytest.mark.parametrize("solver", ["casadi", "osqp"])
def test_steering_successive_linearisation_on_one_reused_backend_is_exact(solver):
    # before: CasADi's warm-started, polished eps 1e-7 osqp plugin was 8e-4 off, OSQP's polished eps 1e-6 1.3e-3
    xf, uf = np.array([100.0, 2.0, 0.0]), np.array([10.0, 0.0])
    sl = L.SuccessiveLinearizationMPC(vehicle, np.diag([0.1, 10.0, 0.1]), 0.1 * np.eye(2), 19, n=3, m=2,
                                      dt=10 / 19, continuous=True, u_min=[8, -0.1], u_max=[12, 0.1], x_ref=xf,
                                      u_ref=uf, u_lin=uf, solver=solver)
    x = np.array([0.0, -2.0, 0.0])
    worst = 0.0
    for _ in range(15):
        r = sl.solve(x)
        qp = sl.mpc.qp
        exact = DAQPBackend(qp, {"warm_start": False}).solve()
        worst = max(worst, float(np.abs(qp.split(exact.z)[1] - r.u).max()))
        assert r.cost == pytest.approx(qp.objective(exact.z), rel=1e-7, abs=1e-7)
        x = np.array(sl.F(x, r.u[0])).ravel()
    assert worst < 1e-4


def test_aircraft_output_tracking_every_backend_agrees_with_the_exact_solve():
    # python-control's MPT3 aircraft posed with outputs by name: y = C x weighted by Qy = 10 I toward C xd, the
    # input toward ud (E = diag(3, 2)), |y_0| <= 0.5 (active on the way), along a closed loop
    from linear_mpc.examples import aircraft

    d = aircraft()
    y_max = np.array([0.5, np.inf, np.inf, np.inf])
    kw = dict(C=d["C"], Qy=10.0 * np.eye(4), y_ref=d["C"] @ d["x_ref"], y_min=-y_max, y_max=y_max,
              u_ref=d["u_ref"], u_min=d["u_min"], u_max=d["u_max"])
    exact = L.LinearMPC((d["A"], d["B"]), np.zeros((5, 5)), d["E"], 10, solver="osqp", solver_options="strict", **kw)
    ctrls = {s: L.LinearMPC((d["A"], d["B"]), np.zeros((5, 5)), d["E"], 10, solver=s, **kw) for s in SOLVERS}
    x, worst, active = d["x0"].copy(), dict.fromkeys(SOLVERS, 0.0), 0
    for _ in range(40):
        ref = exact.solve(x)
        active += bool(np.any(np.abs(ref.x[1:] @ d["C"][0]) > 0.5 - 1e-7))
        for s, c in ctrls.items():
            worst[s] = max(worst[s], float(np.abs(c.solve(x).u - ref.u).max()))
        x = d["A"] @ x + d["B"] @ ref.u[0]
    assert active > 0
    assert max(worst.values()) < 1e-4, worst
