"""Infeasibility is honest on every backend, warm or cold, with one k = 0 rule for box and polytopic state rows.

The k = 0 rule (linear_mpc.qp): x_0 is the measurement, so a row on the state alone is not imposed at k = 0,
whether it is a box bound or a polytopic row. Independent truths: the plan of a polytopic state row equals the
plan of the same bound given as a box bound; infeasibility from k = 1 follows from the reachable set (|u| <= 1
moves position by at most 0.5 in one step), worked by hand in each test.
"""

import numpy as np
import pytest

import linear_mpc as L

SOLVERS = ["osqp", "daqp", "casadi"]
A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([[0.5], [1.0]])
ROW = (np.array([[1.0, 0.0]]), np.zeros((1, 1)), np.array([-1.0]), np.array([1.0]))  # |position| <= 1


def poly(solver, **kw):
    return L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, u_min=-1, u_max=1, constraints=ROW, solver=solver, **kw)


@pytest.mark.parametrize("solver", SOLVERS)
def test_measured_state_outside_a_polytopic_state_row_is_not_an_infeasibility(solver):
    # x0 = (1.3, -1): position 1.3 violates |p| <= 1 at k = 0 only; with u_0 = -1, p_1 = 1.3 - 1 - 0.5 = -0.2.
    # Box bounds never applied to x_0; the polytopic row now follows the same rule: same plan as the box form.
    x0 = np.array([1.3, -1.0])
    box = L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, u_min=-1, u_max=1, x_min=[-1, -np.inf], x_max=[1, np.inf],
                      solver="daqp")
    r = poly(solver).solve(x0)
    np.testing.assert_allclose(r.u, box.solve(x0).u, atol=1e-6)
    assert np.all(np.abs(r.x[1:, 0]) <= 1 + 1e-6)


@pytest.mark.parametrize("warm", [True, False], ids=["warm", "cold"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_polytopic_row_raises_on_every_backend_warm_or_cold(solver, warm):
    # from p = 3, v = 0: p_1 = 3 + 0.5 u_0 >= 2.5 > 1 whatever |u_0| <= 1: row 0 (upper) fails at step 1 (smallest
    # violation 1.5). Before: warm DAQP returned "optimal" with a plan violating the row, cold DAQP raised a raw
    # RuntimeError, OSQP and CasADi blamed step 0 (the measured state).
    mpc = poly(solver)
    mpc.solve([0.5, 0.0])  # a feasible solve first: the workspace is warm
    if not warm:
        mpc.reset()
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([3.0, 0.0])
    err = info.value
    assert (err.bound, err.step, err.component) == ("ub", 1, 0)
    assert err.violation == pytest.approx(1.5, abs=1e-5)
    assert "ub[0]" in str(err) and "step 1" in str(err)
    # the backend recovers: the next feasible problem solves
    assert mpc.solve([0.5, 0.0]).status == "optimal"


@pytest.mark.parametrize("warm", [True, False], ids=["warm", "cold"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_box_bound_raises_on_every_backend_warm_or_cold(solver, warm):
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, u_min=-1, u_max=1, x_max=[1.0, np.inf], solver=solver)
    mpc.solve([0.5, 0.0])
    if not warm:
        mpc.reset()
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([3.0, 0.0])
    assert (info.value.bound, info.value.step, info.value.component) == ("x_max", 1, 0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_mixed_row_at_step_zero_is_named(solver):
    # a row with an input part is a constraint on u_0 and applies at k = 0: p + u <= -2 with p = 0 needs u_0 <= -2,
    # impossible with |u| <= 1 (violation 1 at step 0)
    row = (np.array([[1.0, 0.0]]), np.array([[1.0]]), np.array([-np.inf]), np.array([-2.0]))
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, u_min=-1, u_max=1, constraints=row, solver=solver)
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([0.0, 0.0])
    assert (info.value.bound, info.value.step, info.value.component) == ("ub", 0, 0)
    assert info.value.violation == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("solver", SOLVERS)
def test_terminal_equality_out_of_reach_is_named(solver):
    # x_N = 0 in N = 2 steps from (4, 0) with |u| <= 1 cannot be met (two steps move p by at most 2): terminal row
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 2, u_min=-1, u_max=1, terminal_set="equality", solver=solver)
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([4.0, 0.0])
    assert info.value.bound in ("terminal_lo", "terminal_hi") and info.value.step == 2


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_output_bound_is_named(solver):
    # output y = p + v <= 1 (no feedthrough: applies from k = 1); from (3, 0): y_1 = 3 + 1.5 u_0 >= 1.5 > 1
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 4, u_min=-1, u_max=1, C=[[1.0, 1.0]], y_max=1.0, solver=solver)
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([3.0, 0.0])
    assert (info.value.bound, info.value.step, info.value.component) == ("y_max", 1, 0)
    assert info.value.violation == pytest.approx(0.5, abs=1e-5)


# ------------------------------------------------------------------------------------------------ deferred diagnosis
def _count_diagnoses(monkeypatch):
    import linear_mpc.diagnose as D

    calls = []
    real = D._diagnose

    def counted(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(D, "_diagnose", counted)
    return calls


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_caught_infeasibility_is_diagnosed_only_when_read_and_from_the_failed_problem(solver, monkeypatch):
    # the elastic LP costs 20-50 solves: an error caught and dropped must not run it; read later (after a feasible
    # solve changed x0 in the QP) it still names the failed problem's bound: ub[0] at step 1, violation 1.5 (hand
    # computation of test_infeasible_polytopic_row_raises_on_every_backend_warm_or_cold)
    calls = _count_diagnoses(monkeypatch)
    mpc = poly(solver)
    mpc.solve([0.5, 0.0])
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([3.0, 0.0])
    kind_known = len(calls)  # 0 where the backend itself reports infeasibility (DAQP; OSQP and CasADi may not)
    assert mpc.solve([0.5, 0.0]).status == "optimal"
    err = info.value
    assert "ub[0]" in err.args[0]  # the message, whichever is read first
    assert err.status is not None
    assert (err.bound, err.step, err.component) == ("ub", 1, 0)
    assert err.violation == pytest.approx(1.5, abs=1e-5)
    assert "ub[0]" in str(err) and "step 1" in str(err)
    assert err.args == (str(err),) and str(err) in repr(err)  # as a plain InfeasibleError's, once read
    assert len(calls) == (1 if kind_known == 0 else kind_known)  # one diagnosis in all, however often read
    if solver == "daqp":
        assert kind_known == 0


def test_a_deferred_infeasibility_pickles_as_a_plain_infeasible_error(monkeypatch):
    import pickle

    mpc = poly("daqp")
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([3.0, 0.0])
    back = pickle.loads(pickle.dumps(info.value))
    assert type(back) is L.InfeasibleError
    assert (back.bound, back.step, back.component, str(back)) == ("ub", 1, 0, str(info.value))
    assert back.violation == pytest.approx(1.5, abs=1e-5) and back.status == info.value.status


def test_the_fallback_plan_forms_its_error_text_only_when_read(monkeypatch):
    calls = _count_diagnoses(monkeypatch)
    mpc = poly("daqp", fallback="shift")
    mpc.solve([0.5, 0.0])
    res = mpc.solve([3.0, 0.0])
    assert res.fallback == "shift" and res.status == "infeasible" and not calls
    assert "ub[0]" in res.error and "step 1" in res.error and len(calls) == 1
    assert res.error is res.error and len(calls) == 1
