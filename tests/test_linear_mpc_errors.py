"""Infeasibility (typed, naming the bound), solver failures, the opt-in fallback, soft bounds, bad input."""

import control
import numpy as np
import pytest

import linear_mpc as L

SOLVERS = ["osqp", "daqp", "casadi"]
A = np.array([[1.0, 1.0], [0.0, 1.0]])
B = np.array([[0.5], [1.0]])


def di(solver="osqp", **kw):
    """Double integrator (position, velocity), |u| <= 1, position <= 1."""
    kw.setdefault("x_max", [1.0, np.inf])
    return L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, "dare", u_min=-1.0, u_max=1.0, solver=solver, **kw)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_names_bound_step_and_component(solver):
    mpc = di(solver)
    # position 0.9 and speed 2: x_1[0] >= 0.9 + 2 - 0.5 = 2.4 > 1 whatever the input
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([0.9, 2.0])
    err = info.value
    assert (err.bound, err.step, err.component) == ("x_max", 1, 0)
    assert err.violation == pytest.approx(1.4, abs=1e-4)
    assert "x_max[0]" in str(err) and "step 1" in str(err)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_lower_bound_later_step(solver):
    # speed must stay >= 0 from step 1 on; from speed -2.5 two full-throttle steps give -1.5, -0.5 ... step 1..2 fail
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, u_min=-1.0, u_max=1.0, x_min=[-np.inf, -1.0], solver=solver)
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([0.0, -2.5])
    assert (info.value.bound, info.value.step, info.value.component) == ("x_min", 1, 1)
    assert info.value.violation == pytest.approx(0.5, abs=1e-4)


def test_infeasible_polytopic_row_named():
    C = np.array([[0.0, 0.0], [1.0, 0.0]])
    D = np.zeros((2, 1))
    lb = np.array([-np.inf, -np.inf])
    ub = np.array([np.inf, 0.5])
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 4, u_min=-1, u_max=1, constraints=(C, D, lb, ub))
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([0.0, 2.0])  # x_1[0] >= 2 - 0.5 = 1.5 > 0.5 (row 1 at step 1); step 0 holds (0 <= 0.5)
    assert (info.value.bound, info.value.step, info.value.component) == ("ub", 1, 1)


def test_solver_stopping_early_raises_with_status(monkeypatch):
    # a feasible problem OSQP stops early on is answered by the stated recovery (issue 27: DAQP's active set)
    mpc = di("osqp", solver_options={"max_iter": 1, "polishing": False})
    r = mpc.solve([0.0, 0.5])
    assert r.status == "optimal" and r.path == "active-set fallback" and "maximum iterations" in r.solver_status
    np.testing.assert_allclose(r.u, di("daqp").solve([0.0, 0.5]).u, atol=1e-9)
    # where no recovery answers (here: the dense fallback refused as too large), it raises with the status
    from linear_mpc.backends import ActiveSetFallback

    monkeypatch.setattr(ActiveSetFallback, "MAX_ENTRIES", 0)
    mpc = di("osqp", solver_options={"max_iter": 1, "polishing": False})
    with pytest.raises(L.SolverError) as info:
        mpc.solve([0.0, 0.5])
    assert "maximum iterations" in info.value.status
    assert not isinstance(info.value, L.InfeasibleError)


@pytest.mark.parametrize("mode", ["hold", "shift"])
def test_fallback_is_opt_in_and_reported(mode):
    mpc = di(fallback=mode)
    ok = mpc.solve([0.0, 0.5])
    assert ok.fallback is None
    bad = mpc.solve([0.9, 2.0])
    assert bad.fallback == mode and "x_max[0]" in bad.error
    expected = np.tile(ok.u[0], (5, 1)) if mode == "hold" else np.vstack([ok.u[1:], ok.u[-1:]])
    np.testing.assert_allclose(bad.u, expected)
    np.testing.assert_allclose(bad.x[1], A @ [0.9, 2.0] + B @ bad.u[0])
    with pytest.raises(L.InfeasibleError):
        di().solve([0.9, 2.0])  # without fallback it raises
    mpc.reset()
    with pytest.raises(L.InfeasibleError):
        mpc.solve([0.9, 2.0])  # after reset there is no plan to fall back on


@pytest.mark.parametrize("solver", SOLVERS)
def test_soft_bounds_slack_positive_exactly_when_hard_is_infeasible(solver):
    hard = di(solver)
    soft = di(solver, soft_x=True, slack_weights=(1e3, 1e2))
    rng = np.random.default_rng(0)
    n_inf = 0
    for _ in range(12):
        x0 = np.array([rng.uniform(-1, 1), rng.uniform(-1, 3)])
        try:
            hard.solve(x0)
            feasible = True
        except L.InfeasibleError:
            feasible = False
            n_inf += 1
        r = soft.solve(x0)
        assert r.slack_x.shape == (5, 2)
        if feasible:
            assert r.slack_x.max() <= 1e-5
        else:
            assert r.slack_x.max() > 1e-3
        # inputs are never softened
        assert np.all(np.abs(r.u) <= 1 + 1e-6)
    assert 0 < n_inf < 12


def test_soft_slack_equals_unavoidable_violation():
    soft = di(soft_x=True, slack_weights=(1e4, 1.0))
    r = soft.solve([0.9, 2.0])
    assert r.slack_x[0, 0] == pytest.approx(1.4, abs=1e-3)  # x_1[0] = 2.4 at best
    assert r.slack_x[:, 1].max() == 0.0  # velocity has no bound, so no slack


BAD = [
    (dict(G=np.array([[1.0, 1.0], [0.0, 1.0]])), "G must be symmetric"),
    (dict(G=-np.eye(2)), "G must be positive semidefinite"),
    (dict(G=np.eye(3)), r"G must have shape \(2, 2\)"),
    (dict(E=np.zeros((1, 1))), "E must be positive definite"),
    (dict(E=np.eye(2)), r"E must have shape \(1, 1\)"),
    (dict(P=np.ones((2, 2)) - 2 * np.eye(2)), "P must be positive semidefinite"),
    (dict(P="lyap"), "P must be None"),
    (dict(horizon=0), "horizon must be > 0"),
    (dict(horizon=2.5), "horizon must be an integer"),
    (dict(x_min=[2.0, 0.0], x_max=[1.0, 1.0]), "x_min must be <= x_max"),
    (dict(u_min=1.0, u_max=-1.0), "u_min must be <= u_max"),
    (dict(x_min=[0.0, 0.0, 0.0]), r"x_min must have shape \(2,?\)"),
    (dict(u_max=[np.nan]), "u_max must not contain NaN"),
    (dict(model=(np.array([[1.0, np.nan], [0, 1]]), B)), "A must have finite entries"),
    (dict(model=(np.ones((2, 3)), B)), "A must be square"),
    (dict(model=(A, np.ones((3, 1)))), r"B must have shape \(2, any\)"),
    (dict(model="plant"), "model must be a control.StateSpace or a tuple"),
    (dict(solver="gurobi"), "solver must be one of"),
    (dict(fallback="retry"), "fallback must be one of"),
    (dict(soft_x=[1, 0]), "soft_x must be a bool"),
]


@pytest.mark.parametrize("change,message", BAD, ids=[m for _, m in BAD])
def test_bad_input_raises_value_error_naming_argument(change, message):
    kw = dict(model=(A, B), G=np.eye(2), E=np.eye(1), horizon=3, P=None)
    kw.update(change)
    with pytest.raises(ValueError, match=message):
        L.LinearMPC(kw.pop("model"), kw.pop("G"), kw.pop("E"), kw.pop("horizon"), kw.pop("P"), **kw)


def test_dare_on_unstabilisable_pair_raises():
    An = np.diag([2.0, 0.5])
    Bn = np.array([[0.0], [1.0]])  # the unstable mode 2.0 is not reachable
    with pytest.raises(ValueError, match="stabilisable"):
        L.LinearMPC((An, Bn), np.eye(2), np.eye(1), 5, "dare")
    L.LinearMPC((An, Bn), np.eye(2), np.eye(1), 5)  # fine without the DARE


def test_bad_solve_arguments():
    mpc = di()
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\)"):
        mpc.solve([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="x0 must have finite"):
        mpc.solve([np.inf, 0.0])
    with pytest.raises(ValueError, match=r"dynamics A must have shape \(2, 2\) or \(5, 2, 2\)"):
        mpc.solve([0.0, 0.0], dynamics=(np.eye(3), B))
    with pytest.raises(ValueError, match=r"x_ref must have shape \(2,\) or \(6, 2\)"):
        mpc.solve([0.0, 0.0], x_ref=np.zeros((5, 2)))
    with pytest.raises(ValueError, match="none declared"):
        mpc.solve([0.0, 0.0], constraints=(np.zeros((1, 2)), np.zeros((1, 1)), [0.0], [1.0]))
    with pytest.raises(TypeError, match="unexpected keyword"):
        L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, x_mn=0.0)
    with pytest.raises(TypeError):
        mpc.solve([0.0, 0.0], xref=[0.0, 0.0])
    with pytest.raises(ValueError, match="plugin"):
        L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, solver="casadi", plugin="nonexistent")


def test_statespace_with_unknown_timebase_is_accepted_and_continuous_needs_dt():
    sys_true = control.ss(A, B, np.eye(2), 0, True)
    mpc = L.LinearMPC(sys_true, np.eye(2), np.eye(1), 3)
    assert mpc.dt is None  # unknown period: None, never True
    assert mpc.to_iosystem().dt is True  # python-control's "discrete, period unknown"
    with pytest.raises(ValueError, match="dt must equal"):
        L.LinearMPC(control.ss(A, B, np.eye(2), 0, 0.1), np.eye(2), np.eye(1), 3, dt=0.2)


def test_iteration_limit_on_an_infeasible_problem_is_reported_as_infeasible():
    # OSQP stops at its iteration limit before it can certify infeasibility; the diagnosis still proves it
    mpc = di("osqp", solver_options={"max_iter": 3, "polishing": False})
    with pytest.raises(L.InfeasibleError) as info:
        mpc.solve([0.9, 2.0])
    assert info.value.status == "maximum iterations reached"
    assert (info.value.bound, info.value.step, info.value.component) == ("x_max", 1, 0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_bad_solver_options_raise_value_error_listing_valid_ones(solver):
    with pytest.raises(ValueError, match="unknown .*settings \\['bogus'\\]; valid settings|refused.*bogus"):
        di(solver, solver_options={"bogus": 1})
    with pytest.raises(ValueError, match=r"preset name, one of \['default', 'strict'\]"):
        di(solver, solver_options="fastest")
    with pytest.raises(ValueError, match="solver_options must be None, a preset name"):
        di(solver, solver_options=3)
    # the strict preset by name agrees with the default
    np.testing.assert_allclose(di(solver, solver_options="strict").solve([0.2, 0.1]).u,
                               di(solver).solve([0.2, 0.1]).u, atol=1e-6)


LOOSE = {"osqp": {"polishing": False, "eps_abs": 1e-4, "eps_rel": 1e-4},
         "casadi": {"osqp": {"polish": False, "eps_abs": 1e-4, "eps_rel": 1e-4}}, "daqp": None}


@pytest.mark.parametrize("loose", [False, True], ids=["default", "loose"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_cost_is_the_cost_of_the_returned_plan(solver, loose):
    # before: OSQP and CasADi reported the solver's objective (6e-7 relative off the plan at eps 1e-4)
    G, E = np.diag([1.0, 2.0]), np.array([[0.5]])
    mpc = L.LinearMPC((A, B), G, E, 6, "dare", u_min=-1, u_max=1, x_max=[1.0, np.inf], solver=solver,
                      x_ref=[0.5, 0.0], rate_weight=0.3, solver_options=LOOSE[solver] if loose else None)
    r = mpc.solve([0.0, 0.0], u_prev=[0.2])
    dx, du = r.x - [0.5, 0.0], np.diff(np.r_[[[0.2]], r.u], axis=0)
    J = sum(dx[k] @ G @ dx[k] + r.u[k] @ E @ r.u[k] + du[k] @ (0.3 * du[k]) for k in range(6)) + dx[6] @ mpc.P @ dx[6]
    assert r.cost == pytest.approx(J, rel=1e-12, abs=1e-12)


def test_state_and_u_prev_shapes_and_complex_state():
    mpc = di("daqp", rate_weight=0.1)
    ref = mpc.solve([0.2, 0.1], u_prev=[0.3]).u
    for x0, up in (([[0.2, 0.1]], [[0.3]]), ([[[0.2, 0.1]]], np.array(0.3)), (np.array([[0.2], [0.1]]), (0.3,))):
        np.testing.assert_allclose(mpc.solve(x0, u_prev=up).u, ref, atol=1e-12)
    with pytest.raises(ValueError, match="u_prev must have shape \\(1,\\)"):
        mpc.solve([0.2, 0.1], u_prev=[0.3, 0.1])
    with pytest.raises(ValueError, match="x0 must be real"):
        mpc.solve(np.array([0.2 + 1e-3j, 0.1]))


def test_dt_with_continuous_matrices_is_discretised_and_dt_never_true():
    Ac, Bc = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    mpc = L.LinearMPC((Ac, Bc), np.eye(2), np.eye(1), 3, continuous=True, dt=0.1)
    np.testing.assert_allclose(mpc.A, [[1.0, 0.1], [0.0, 1.0]], atol=1e-14)  # ZOH of the double integrator
    np.testing.assert_allclose(mpc.B, [[0.005], [0.1]], atol=1e-14)
    assert mpc.dt == 0.1
    assert L.LinearMPC((A, B), np.eye(2), np.eye(1), 3).dt is None  # a tuple without dt: period unknown
    assert L.LinearMPC((A, B), np.eye(2), np.eye(1), 3, dt=0.2).dt == 0.2  # discrete tuple with its period
    with pytest.raises(ValueError, match="continuous=True needs dt"):
        L.LinearMPC((Ac, Bc), np.eye(2), np.eye(1), 3, continuous=True)
    sys_c = control.ss(Ac, Bc, np.eye(2), 0)
    np.testing.assert_allclose(L.LinearMPC(sys_c, np.eye(2), np.eye(1), 3, dt=0.1).A, mpc.A, atol=1e-14)
