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
    mpc = bench.make_mpc(name, solver, **kw)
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
    mpc = bench.make_mpc(name, solver, **kw)
    got = np.array([mpc.control(x, **per) for x in xs])
    np.testing.assert_allclose(got, want, atol=TOL[solver], rtol=0)
    # the lazy plan behind control() is the full plan solve() returns
    np.testing.assert_allclose(mpc.last_plan, ref[f"{case}|{solver}|warm|u"][-1], atol=TOL[solver], rtol=0)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    np.savez_compressed(REFERENCE, **reference())
    print(f"wrote {REFERENCE}")
