"""Property-based tests (hypothesis) over random systems and bounds."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import linear_mpc as L

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def problems(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    n = draw(st.integers(1, 4))
    m = draw(st.integers(1, 2))
    N = draw(st.integers(1, 12))
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) * draw(st.floats(0.3, 1.1)) / np.sqrt(n)
    B = rng.normal(size=(n, m))
    Gh = rng.normal(size=(n, n))
    G = Gh @ Gh.T + 0.01 * np.eye(n)
    E = np.diag(rng.uniform(0.1, 2.0, size=m))
    umax = rng.uniform(0.05, 2.0, size=m)
    umin = -rng.uniform(0.05, 2.0, size=m)
    xbound = rng.uniform(0.5, 3.0, size=n)
    has_x = draw(st.booleans())
    x0 = rng.uniform(-0.4, 0.4, size=n) * (xbound if has_x else 1.0)
    return dict(A=A, B=B, G=G, E=E, N=N, umin=umin, umax=umax, xmax=xbound if has_x else None, x0=x0)


def build(p, solver, soft=False):
    xmax = p["xmax"]
    return L.LinearMPC((p["A"], p["B"]), p["G"], p["E"], p["N"], p["G"], u_min=p["umin"], u_max=p["umax"],
                       x_min=None if xmax is None else -xmax, x_max=xmax, solver=solver, soft_x=soft)


@SETTINGS
@given(problems())
def test_plans_are_feasible_consistent_and_backends_agree(p):
    results = {}
    for solver in ("osqp", "daqp"):
        try:
            results[solver] = build(p, solver).solve(p["x0"])
        except L.InfeasibleError as err:
            results[solver] = err
    kinds = {type(r).__name__ for r in results.values()}
    assert len(kinds) == 1, f"backends disagree on feasibility: {results}"
    r = results["osqp"]
    if isinstance(r, L.InfeasibleError):
        assert r.bound in ("x_min", "x_max") and 1 <= r.step <= p["N"]
        return
    for res in results.values():
        assert np.all(res.u <= p["umax"] + 1e-6) and np.all(res.u >= p["umin"] - 1e-6)
        if p["xmax"] is not None:
            assert np.all(np.abs(res.x[1:]) <= p["xmax"] + 1e-5)
        np.testing.assert_allclose(res.x[1:], res.x[:-1] @ p["A"].T + res.u @ p["B"].T, atol=1e-6)
        J = sum(res.x[k] @ p["G"] @ res.x[k] + res.u[k] @ p["E"] @ res.u[k] for k in range(p["N"]))
        J += res.x[-1] @ p["G"] @ res.x[-1]
        assert abs(res.cost - J) <= 1e-6 * max(1.0, J)
    np.testing.assert_allclose(results["daqp"].u, results["osqp"].u, atol=1e-4)
    assert abs(results["daqp"].cost - results["osqp"].cost) <= 1e-5 * max(1.0, results["osqp"].cost)


@SETTINGS
@given(problems())
def test_soft_bounds_never_worse_and_equal_when_hard_feasible(p):
    if p["xmax"] is None:
        p["xmax"] = np.full(len(p["x0"]), 0.3)
    soft = build(p, "daqp", soft=True).solve(p["x0"])
    assert np.all(soft.u <= p["umax"] + 1e-6) and np.all(soft.u >= p["umin"] - 1e-6)
    try:
        hard = build(p, "daqp").solve(p["x0"])
    except L.InfeasibleError:
        assert soft.slack_x.max() > 1e-7
        return
    assert soft.slack_x.max() <= 1e-5
    np.testing.assert_allclose(soft.u, hard.u, atol=1e-4)
