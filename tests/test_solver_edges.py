"""Solvers at their edges (issue 27, part 2): a feasible problem is solved on every backend, or fails with a typed
error naming the cause; the recovery that answered is named in ``MPCResult.path``.

The edge problem: the gym cart-pole linearised upright (ZOH 0.02 s, ``|x| <= 2.4``, ``|theta| <= 0.21``,
``|F| <= 10``, ``P = "dare"``, N = 10, ``terminal_set="invariant"``: 98 rows at stage N), in closed loop from
recursively feasible starts near the angle bound (each start's 25 closed-loop states are all feasible: an exact
DAQP loop from it never fails). Before the recovery, warm-started OSQP stopped there with "solved inaccurate"
after 40000 iterations (and so did ``solver_options="strict"`` and the CasADi backends); DAQP and Clarabel solve
every step. Each backend's first input is checked against Clarabel's interior-point solution of the same QP
(``QPData``, tolerances 1e-12), to 1e-5.
"""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest
import scipy.sparse as sp

import linear_mpc as L
from linear_mpc.backends import RECOVERIES
from linear_mpc.examples import cartpole

STEPS = 25
CONFIGS = [("osqp", {}), ("osqp", {"solver_options": "strict"}), ("daqp", {}), ("casadi", {}),
           ("casadi", {"plugin": "qrqp"})]


@functools.lru_cache(maxsize=1)
def invariant_rows() -> tuple[np.ndarray, np.ndarray]:
    """``(H, h)`` of the edge problem's ``terminal_set="invariant"`` (the LP iteration runs once per process:
    it took seconds per controller on a loaded 2-core machine).

    Returns
    -------
    tuple of numpy.ndarray
    """
    d = cartpole()
    mpc = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], 10, "dare", x_min=d["x_min"], x_max=d["x_max"],
                      u_min=d["u_min"], u_max=d["u_max"], terminal_set="invariant", solver="daqp")
    H, _, h = mpc.terminal_rows
    return H, h


def cartpole_invariant(solver: str = "daqp", **kw) -> L.LinearMPC:
    """The edge problem on ``solver``: its terminal rows are those of ``terminal_set="invariant"``
    (:func:`invariant_rows`, given as ``(H, h)``: the same QP, row for row).

    Parameters
    ----------
    solver : str
        Backend.
    **kw
        More LinearMPC keywords.

    Returns
    -------
    linear_mpc.LinearMPC
    """
    d = cartpole()
    return L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], 10, "dare", x_min=d["x_min"], x_max=d["x_max"],
                       u_min=d["u_min"], u_max=d["u_max"], terminal_set=invariant_rows(), solver=solver, **kw)


def feasible_starts(count: int, seed: int = 0) -> np.ndarray:
    """``count`` closed-loop runs of 25 states from random starts near the angle bound, all of them feasible.

    Parameters
    ----------
    count : int
        Number of starts.
    seed : int, default 0
        Seed of the starts.

    Returns
    -------
    numpy.ndarray, shape (count, 25, 4)
    """
    d = cartpole()
    rng = np.random.default_rng(seed)
    exact = cartpole_invariant("daqp")
    runs = []
    while len(runs) < count:
        x = np.array([rng.uniform(-2.2, 2.2), rng.uniform(-1.0, 1.0),
                      rng.choice([-1.0, 1.0]) * rng.uniform(0.17, 0.209),
                      rng.uniform(-0.6, 0.6)])
        exact.reset()
        xs = []
        try:
            for _ in range(STEPS):
                xs.append(x.copy())
                x = d["A"] @ x + d["B"] @ exact.control(x)
        except L.MPCError:
            continue
        runs.append(np.array(xs))
    return np.array(runs)


def clarabel_u0(qp) -> np.ndarray:
    """The first input of the QP ``qp`` solved by Clarabel (interior point, tolerances 1e-12: at 1e-10 its answer at
    start 170, step 15 of the 200 starts was 1.7e-5 from the optimum in u_0, its objective 2.4e-9 above DAQP's
    feasible point; at 1e-12 it agrees with DAQP to 1e-8).

    Parameters
    ----------
    qp : linear_mpc.qp.QPData
        The stacked QP (``1/2 z'Hz + q'z``, ``l <= Az <= u``).

    Returns
    -------
    numpy.ndarray, shape (m,)
    """
    clarabel = pytest.importorskip("clarabel")
    A = qp.A.tocsr()
    eq = qp.l == qp.u
    up = ~eq & np.isfinite(qp.u)
    lo = ~eq & np.isfinite(qp.l)
    M = sp.vstack([A[eq], A[up], -A[lo]]).tocsc()
    b = np.r_[qp.u[eq], qp.u[up], -qp.l[lo]]
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + lo.sum()))]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-12
    sol = clarabel.DefaultSolver(sp.triu(qp.H, format="csc"), qp.q, M, b, cones, st).solve()
    assert str(sol.status) == "Solved", sol.status
    return np.array(sol.x)[qp.nX : qp.nX + qp.m]


def clarabel_reference(runs: np.ndarray) -> np.ndarray:
    """Clarabel's first input at every state of ``runs``.

    Parameters
    ----------
    runs : numpy.ndarray, shape (starts, 25, 4)
        Closed-loop states.

    Returns
    -------
    numpy.ndarray, shape (starts, 25, 1)
    """
    ref = cartpole_invariant("daqp")
    out = np.zeros((*runs.shape[:2], 1))
    for i, run in enumerate(runs):
        for k, x in enumerate(run):
            ref.solve(x)  # writes this state's QP (x0 rows) into ref.qp
            out[i, k] = clarabel_u0(ref.qp)
    return out


@pytest.fixture(scope="module")
def runs():
    return feasible_starts(12)


@pytest.fixture(scope="module")
def reference(runs):
    return clarabel_reference(runs)


IDS = [f"{s}-{'-'.join(map(str, k.values())) or 'default'}" for s, k in CONFIGS]


@pytest.mark.parametrize(("solver", "kw"), CONFIGS, ids=IDS)
def test_cartpole_invariant_set_near_the_angle_bound_every_backend(runs, reference, solver, kw):
    check_every_step(runs, reference, solver, kw)


def test_daqp_default_meets_a_small_norm_row_as_clarabel_does():
    """A state of the 200 starts (start 82, step 9) where the unscaled condensed rows failed at DAQP's default
    primal tolerance 1e-6: a stage-1 state row has a norm of 2e-4 in the inputs (B of the 0.02 s cart-pole), so a
    violation within the tolerance was 5e-3 away, and u_0 came out 2.1e-3 from Clarabel's (cold, and warm along
    the run). With each row scaled to unit norm the tolerance is a distance in the inputs."""
    x = np.array([-1.5953554958998197, -1.9607795578356936e-02, 2.0999178443588840e-01, 7.5764322866256339e-04])
    mpc = cartpole_invariant("daqp")
    r = mpc.solve(x)
    assert r.status == "optimal"
    assert float(np.abs(r.u[0] - clarabel_u0(mpc.qp)).max()) <= 1e-5


# The 1e-5 target over the 200 starts is met at every backend's defaults: OSQP's eps is 1e-9 (at 1e-8 it stopped
# "solved" up to 8.6e-5 from Clarabel on 34 of 5000 steps, start 68 step 12 cold the worst; at 1e-9 none beyond
# 8.5e-6) and the CasADi osqp plugin's 1e-10 (at 1e-9, polished, 3 of 5000 up to 2.3e-5, start 170 step 14 cold;
# at 1e-10 none beyond 5.0e-6).
@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("MPC_BRIDGE_LONG_CHECKS"),
                    reason="a measurement, not a test (~1-10 min a backend): MPC_BRIDGE_LONG_CHECKS=1 runs it")
@pytest.mark.parametrize(("solver", "kw"), CONFIGS, ids=IDS)
def test_cartpole_invariant_set_200_starts(solver, kw):
    """The issue's target: 0 failures over 200 starts x 25 steps (1-10 minutes a backend on 2 loaded cores;
    outside `make test`, whose whole run must stay under 20 minutes on 2 cores)."""
    runs = feasible_starts(200)
    check_every_step(runs, clarabel_reference(runs), solver, kw)


def check_every_step(runs: np.ndarray, reference: np.ndarray, solver: str, kw: dict) -> None:
    """Every state of ``runs`` solved by ``solver`` (warm along each run), first input within 1e-5 of Clarabel's.

    Parameters
    ----------
    runs : numpy.ndarray, shape (starts, 25, 4)
        Closed-loop states.
    reference : numpy.ndarray, shape (starts, 25, 1)
        Clarabel's first inputs.
    solver : str
        Backend.
    kw : dict
        More LinearMPC keywords.
    """
    paths: dict[str, int] = {}
    worst = 0.0
    mpc = cartpole_invariant(solver, **kw)
    for i, run in enumerate(runs):
        mpc.reset()  # warm along each closed loop, as a controller runs episodes (reset: as a fresh controller)
        for k, x in enumerate(run):
            r = mpc.solve(x)  # never a SolverError: a feasible problem is solved
            assert r.status == "optimal"
            assert r.path in ("warm", "cold", *RECOVERIES)
            paths[r.path] = paths.get(r.path, 0) + 1
            worst = max(worst, float(np.abs(r.u[0] - reference[i, k]).max()))
    assert worst <= 1e-5, f"{solver} {kw}: first input {worst:.1e} from Clarabel's (paths {paths})"


def test_recoveries_are_named_and_the_next_solve_starts_afresh():
    from linear_mpc.backends import Outcome

    mpc = cartpole_invariant("osqp", solver_options={"max_iter": 5})  # too few iterations: every solve stops early
    r = mpc.solve(np.array([-1.1449, -0.2434, 0.2090, 0.0366]))
    assert r.status == "optimal" and r.path == "active-set fallback"
    assert "DAQP" in r.solver_status and "40000" not in r.solver_status
    exact = cartpole_invariant("daqp").solve(np.array([-1.1449, -0.2434, 0.2090, 0.0366]))
    np.testing.assert_allclose(r.u, exact.u, atol=1e-9)
    assert mpc.backend._stale  # the stalled workspace is not warm-started from
    assert isinstance(mpc.backend._exact.solve(Outcome(None, "failed", "x", 0)), Outcome)


def test_a_crawling_admm_hands_over_to_the_active_set_within_its_budget(runs, reference, monkeypatch):
    """With DAQP's exact fallback at hand, OSQP stops at ADMM_ITERATIONS_WITH_FALLBACK and a stalled warm solve goes
    to DAQP directly: before, the stalled steps of these starts ran 40000 iterations warm, then 40000 cold
    (0.4-0.7 s a step); the answers stay within 1e-5 of Clarabel's. Without the fallback (a problem too large to
    condense) the limit stays OSQP's max_iter."""
    from linear_mpc.backends import ADMM_ITERATIONS_WITH_FALLBACK, OSQP_DEFAULTS, ActiveSetFallback

    mpc = cartpole_invariant("osqp")
    assert mpc.backend.prob.settings.max_iter == ADMM_ITERATIONS_WITH_FALLBACK < OSQP_DEFAULTS["max_iter"]
    handed = []
    for i, run in enumerate(runs):
        mpc.reset()
        for k, x in enumerate(run):
            r = mpc.solve(x)
            if r.path == "active-set fallback":
                assert float(np.abs(r.u[0] - reference[i, k]).max()) <= 1e-5
                if not r.solver_status.startswith("handed over"):
                    handed.append(int(r.solver_status.split("(")[1].split(" iterations")[0]))
    assert handed and max(handed) <= ADMM_ITERATIONS_WITH_FALLBACK, handed  # no cold retry added to a stall
    monkeypatch.setattr(ActiveSetFallback, "MAX_ENTRIES", 0)
    assert cartpole_invariant("osqp").backend.prob.settings.max_iter == OSQP_DEFAULTS["max_iter"]


@pytest.mark.parametrize("solver", ["osqp", "casadi"])
def test_after_a_stall_daqp_answers_the_next_n_minus_1_solves_then_admm_again(runs, solver):
    """A stall answered by DAQP hands the next N - 1 = 9 solves to DAQP (each equal to the DAQP backend's own
    answer); the N-th is the ADMM backend's again; a reset, or a change of the QP's matrices, ends a hand-over."""
    mpc = cartpole_invariant(solver)
    exact = cartpole_invariant("daqp", solver_options={"primal_tol": 1e-9})
    steps = [(i, k, x) for i, run in enumerate(runs) for k, x in enumerate(run)]
    kinds = []
    for i, k, x in steps:
        if k == 0:
            mpc.reset()
        r = mpc.solve(x)
        over = r.solver_status.startswith("handed over")
        kinds.append((i, k, "over" if over else r.path))
        if over:
            exact.reset()
            np.testing.assert_allclose(r.u, exact.solve(x).u, atol=1e-9)
    stall = next(n for n, (i, k, p) in enumerate(kinds) if p == "active-set fallback" and k <= 25 - 11)
    assert [p for _, _, p in kinds[stall + 1 : stall + 10]] == ["over"] * 9
    assert kinds[stall + 10][2] != "over"  # ADMM's turn (it may stall again: a fallback with its iterations)
    i0, k0, _ = kinds[stall]

    def to_the_stall():
        mpc.reset()  # (a reset controller repeats a fresh one: the same stall)
        for x in runs[i0][: k0 + 1]:
            mpc.solve(x)
        assert mpc.backend._exact._left == 9

    to_the_stall()
    mpc.reset()
    assert mpc.backend._exact.hand_over() is None
    to_the_stall()
    mpc.qp.matrix_version += 1  # as an LTV step's new matrices do (QPData.set_dynamics)
    assert mpc.backend._exact.hand_over() is None


def test_casadi_osqp_plugin_gets_the_budget_only_with_the_fallback_at_hand(monkeypatch):
    import casadi

    from linear_mpc.backends import ADMM_ITERATIONS_WITH_FALLBACK, ActiveSetFallback

    given = []
    conic = casadi.conic
    monkeypatch.setattr(casadi, "conic", lambda *a: given.append(a[3]["osqp"]["max_iter"]) or conic(*a))
    cartpole_invariant("casadi")
    monkeypatch.setattr(ActiveSetFallback, "MAX_ENTRIES", 0)
    cartpole_invariant("casadi")
    cartpole_invariant("casadi", solver_options={"osqp": {"max_iter": 700}})
    assert given == [ADMM_ITERATIONS_WITH_FALLBACK, 100000, 700]


def test_fallback_asks_daqp_at_its_own_tolerance_when_the_strict_solve_stops():
    from linear_mpc.backends import Outcome

    x = np.array([-1.1449, -0.2434, 0.2090, 0.0366])
    mpc = cartpole_invariant("osqp", solver_options={"max_iter": 5})  # every OSQP solve stops: the fallback answers
    mpc.solve(x)
    # DAQP at 1e-9 stopped so (exit flag 4, not in DAQP's documented flags) inside a safety filter riding its
    # bounds on OSQP with retry=None (benchmarks/safety_filter.py, cart-pole push); DAQP at 1e-6 solved that QP
    mpc.backend._exact._daqp.solve = lambda: Outcome(None, "failed", "exitflag 4", 63)
    r = mpc.solve(x)
    assert r.status == "optimal" and r.path == "active-set fallback"
    np.testing.assert_allclose(r.u, cartpole_invariant("daqp").solve(x).u, atol=1e-9)


def test_casadi_qrqp_fallback_hold_reports_infeasible_as_the_error_does():
    d = cartpole()
    kw = dict(x_min=d["x_min"], x_max=d["x_max"], u_min=d["u_min"], u_max=d["u_max"], solver="casadi",
              plugin="qrqp")
    far = np.array([0.0, 0.0, 0.5, 3.0])  # the pole falls past the angle bound whatever the force
    plain = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], 10, "dare", **kw)
    with pytest.raises(L.InfeasibleError):
        plain.solve(far)
    held = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], 10, "dare", fallback="hold", **kw)
    held.solve(np.array([0.0, 0.0, 0.05, 0.0]))
    r = held.solve(far)
    assert r.fallback == "hold" and r.status == "infeasible", (r.status, r.error)
