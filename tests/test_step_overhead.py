"""The fast MPC step gives the previous implementation's answers (issue 29).

``tests/step_reference.npz`` holds the plans of the implementation before the per-step path was rebuilt
(commit 4a2053d, written by ``python tests/test_step_overhead.py``, which runs :func:`reference` on whatever code
is installed): on the problems of ``benchmarks/step_overhead.py``, with references, rate weights, soft box and
polytopic constraints and terminal sets, each backend solved a sequence of closed-loop states warm (one
controller) and cold (``reset()`` before each solve). The new code must give the same inputs, trajectories,
costs and slacks: to 1e-10 on DAQP (an exact active-set solution) and to the solver tolerance on OSQP and CasADi
(1e-6 against eps 1e-8 / 1e-9), through ``solve()`` and through ``control()``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(__file__).with_name("step_reference.npz")
BACKENDS = ("osqp", "daqp", "casadi")
TOL = {"daqp": 1e-10, "osqp": 1e-6, "casadi": 1e-6}
#: The settings the reference was made at, where today's defaults differ: OSQP's eps went from 1e-8 to 1e-9 and the
#: CasADi osqp plugin's from 1e-9 to 1e-10 after the reference (closer answers: OSQP's up to 4.1e-6 from the eps 1e-8
#: one on the chain's soft polytopic case), so the comparison runs at the reference's own eps: the step's code, not
#: the tolerance, is under test.
REFERENCE_SETTINGS = {"osqp": {"solver_options": {"eps_abs": 1e-8, "eps_rel": 1e-8}},
                      "casadi": {"solver_options": {"osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9}}}}
STEPS = 12


def _bench():
    spec = importlib.util.spec_from_file_location("bench_step_overhead", ROOT / "benchmarks" / "step_overhead.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _chain_polytope(n: int, lim: float) -> tuple:
    """Rows ``|p_1 - p_0| <= lim`` and ``|p_9 - p_8| <= lim`` on the chain's positions, plus ``|u_0 + u_1| <= 0.6``."""
    C = np.zeros((3, n))
    C[0, 0], C[0, 1] = -1.0, 1.0
    C[1, 8], C[1, 9] = -1.0, 1.0
    D = np.zeros((3, 3))
    D[2, 0] = D[2, 1] = 1.0
    b = np.array([lim, lim, 0.6])
    return C, D, -b, b


#: case name -> (benchmark problem, LinearMPC keywords, per-solve keywords given to every solve[, x0, disturbance])
CASES = {
    "quadcopter N=10": ("quadcopter N=10", {}, {}),
    "quadcopter N=30": ("quadcopter N=30", {}, {}),
    "double integrator rate + refs": ("double integrator N=20", {"rate_weight": 0.5}, {"x_ref": np.array([1.0, 0.0])}),
    "double integrator invariant terminal": ("double integrator N=20", {"P": "dare", "terminal_set": "invariant"}, {},
                                             np.array([1.5, 0.0]), 0.05),
    "double integrator (H, h) terminal": (
        "double integrator N=20", {"terminal_set": (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 0.5))}, {},
        np.array([1.5, 0.0]), 0.05),
    "chain soft box + polytopic": ("chain of masses N=20", {"soft_x": True, "constraints": _chain_polytope(20, 4.0)},
                                   {}),
    "chain soft polytopic": ("chain of masses N=20",
                             {"constraints": _chain_polytope(20, 0.6), "soft_constraints": True}, {}),
}


def _states(bench, case: str) -> np.ndarray:
    name, kw, per, *start = CASES[case]
    d, _, x0, _ = bench.problem(name)
    x0, w = start if start else (x0, 0.3)
    mpc = bench.make_mpc(name, "daqp", **kw)
    rng = np.random.default_rng(2)
    xs, x = [], x0.copy()
    for _ in range(STEPS):
        xs.append(x.copy())
        u = mpc.control(x, **per)
        x = d["A"] @ x + d["B"] @ (u + w * rng.standard_normal(u.shape))
    return np.array(xs)


def _plans(bench, case: str, solver: str, xs: np.ndarray, warm: bool) -> dict[str, np.ndarray]:
    name, kw, per, *_ = CASES[case]
    mpc = bench.make_mpc(name, solver, **kw, **REFERENCE_SETTINGS.get(solver, {}))
    out: dict[str, list] = {"u": [], "x": [], "cost": [], "slack_x": [], "slack_c": []}
    for x in xs:
        if not warm:
            mpc.reset()
        r = mpc.solve(x, **per)
        assert r.status == "optimal", (case, solver, r.status)
        out["u"].append(r.u)
        out["x"].append(r.x)
        out["cost"].append(r.cost)
        out["slack_x"].append(r.slack_x if r.slack_x is not None else np.zeros(0))
        out["slack_c"].append(r.slack_c if r.slack_c is not None else np.zeros(0))
    return {k: np.array(v) for k, v in out.items()}


def reference() -> dict[str, np.ndarray]:
    """The plans of the installed code on every case, backend and warm/cold sequence (the stored reference).

    Returns
    -------
    dict
        ``"<case>|states"`` and ``"<case>|<solver>|<warm|cold>|<u|x|cost|slack_x|slack_c>"`` arrays.
    """
    bench = _bench()
    data = {}
    for case in CASES:
        xs = _states(bench, case)
        data[f"{case}|states"] = xs
        for solver in BACKENDS:
            for warm in (True, False):
                for k, v in _plans(bench, case, solver, xs, warm).items():
                    data[f"{case}|{solver}|{'warm' if warm else 'cold'}|{k}"] = v
    return data


@pytest.fixture(scope="module")
def ref():
    with np.load(REFERENCE) as f:
        return dict(f)


@pytest.fixture(scope="module")
def bench():
    return _bench()


@pytest.mark.parametrize("solver", BACKENDS)
@pytest.mark.parametrize("case", list(CASES))
def test_solve_gives_the_previous_plans_warm_and_cold(ref, bench, case, solver):
    xs = ref[f"{case}|states"]
    tol = TOL[solver]
    for warm in (True, False):
        got = _plans(bench, case, solver, xs, warm)
        for k, v in got.items():
            want = ref[f"{case}|{solver}|{'warm' if warm else 'cold'}|{k}"]
            assert v.shape == want.shape, (case, solver, warm, k)
            scale = 1.0 if k != "cost" else np.maximum(1.0, np.abs(want))
            err = float(np.max(np.abs(v - want) / scale, initial=0.0))
            assert err <= tol, f"{case} {solver} {'warm' if warm else 'cold'} {k}: {err:.2e} > {tol:.0e}"


@pytest.mark.parametrize("solver", BACKENDS)
@pytest.mark.parametrize("case", list(CASES))
def test_control_gives_the_previous_first_inputs(ref, bench, case, solver):
    name, kw, per, *_ = CASES[case]
    xs = ref[f"{case}|states"]
    want = ref[f"{case}|{solver}|warm|u"][:, 0]
    mpc = bench.make_mpc(name, solver, **kw, **REFERENCE_SETTINGS.get(solver, {}))
    got = np.array([mpc.control(x, **per) for x in xs])
    np.testing.assert_allclose(got, want, atol=TOL[solver], rtol=0)
    # the lazy plan behind control() is the full plan solve() returns
    np.testing.assert_allclose(mpc.last_plan, ref[f"{case}|{solver}|warm|u"][-1], atol=TOL[solver], rtol=0)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    np.savez_compressed(REFERENCE, **reference())
    print(f"wrote {REFERENCE}")


# -- the step's hooks (issue 28's safety filter uses them): stage weights, a per-solve linear term, warm_start --
def _riccati_u0(A, B, Gs, Es, P, x0):
    """u_0 of the unconstrained finite-horizon LQ problem with stage weights, by the backward Riccati recursion."""
    X = P
    K = None
    for G, E in zip(reversed(Gs), reversed(Es), strict=True):
        K = np.linalg.solve(E + B.T @ X @ B, B.T @ X @ A)
        X = G + A.T @ X @ (A - B @ K)
    return -K @ x0


@pytest.mark.parametrize("solver", BACKENDS)
def test_stage_weights_give_the_riccati_recursions_input(solver):
    import linear_mpc as L

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    N = 6
    Gs = np.array([np.diag([1.0 + k, 0.1 * k]) for k in range(N)])
    Es = np.array([[[0.5 + 0.3 * k]] for k in range(N)])
    P = np.diag([3.0, 1.0])
    x0 = np.array([1.0, -0.5])
    mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), N, P, solver=solver, stage_weights=(Gs, Es))
    np.testing.assert_allclose(mpc.solve(x0).u[0], _riccati_u0(A, B, Gs, Es, P, x0), atol=1e-6)
    with pytest.raises(ValueError, match="stage_weights E_k"):
        L.LinearMPC((A, B), np.eye(2), np.eye(1), N, P, stage_weights=(Gs, np.zeros((N, 1, 1))))


@pytest.mark.parametrize("unstable", [False, True], ids=["plain", "prestabilised"])
def test_u_linear_is_the_input_reference_it_stands_for(unstable):
    """``u_linear = -2 E r`` on u_0 gives the plan of ``u_ref = r`` at stage 0 (cost lower by r'E r), on DAQP
    (condensed, also pre-stabilised: an unstable model) to 1e-10; the next solve without it is a plain one."""
    import linear_mpc as L

    A = np.array([[1.0, 0.1], [0.0, 1.0 + (0.2 if unstable else 0.0)]])
    B = np.array([[0.005], [0.1]])
    N, E = 8, np.array([[0.4]])
    kw = dict(x_min=[-1.0, -1.5], x_max=[1.0, 1.5], u_min=-1.0, u_max=1.0, solver="daqp")
    r = np.array([0.7])
    u_ref = np.zeros((N, 1))
    u_ref[0] = r
    xs = [np.array([0.5, 0.3]), np.array([0.3, -0.4]), np.array([-0.2, 0.5])]
    lin, ref, plain = (L.LinearMPC((A, B), np.eye(2), E, N, "dare", **kw) for _ in range(3))
    for x in xs:  # warm along the sequence
        a, b = lin.solve(x, u_linear=-2.0 * E @ r), ref.solve(x, u_ref=u_ref)
        np.testing.assert_allclose(a.u, b.u, atol=1e-10)
        np.testing.assert_allclose(a.cost + float(r @ E @ r), b.cost, atol=1e-9)
        np.testing.assert_allclose(lin.control(x), plain.control(x), atol=1e-12)  # cleared again
    full = np.zeros((N, 1))
    full[0] = -2.0 * E @ r
    np.testing.assert_allclose(lin.solve(xs[0], u_linear=full).u, ref.solve(xs[0], u_ref=u_ref).u, atol=1e-10)
    with pytest.raises(ValueError, match=r"u_linear must have shape \(1,\)"):
        lin.solve(xs[0], u_linear=np.zeros(3))


def test_backend_warm_start_is_used_only_where_the_next_solve_is_warm():
    import linear_mpc as L

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    for solver, after_solve in (("osqp", True), ("daqp", False), ("casadi", False)):
        mpc = L.LinearMPC((A, B), np.eye(2), np.eye(1), 5, "dare", u_min=-1, u_max=1, solver=solver)
        z = np.zeros(mpc.qp.nz)
        assert mpc.backend.warm_start(z) is False  # set up, not solved: it starts afresh anyway
        mpc.solve(np.array([1.0, 0.0]))
        assert mpc.backend.warm_start(z) is after_solve
        mpc.reset()
        assert mpc.backend.warm_start(z) is False
