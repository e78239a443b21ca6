"""``linear_mpc.SafetyFilter`` (SPEC 13) against independent truths.

- The filtered input is the projection ``argmin ||u_0 - u_L||^2_R`` over the safe plans, computed by a second
  solver: CVXPY with Clarabel (an interior-point conic solver, none of the filter's backends) on the same
  constraints, on every backend; and, without CVXPY, scipy's SLSQP on the condensed problem.
- A proposal that is already safe comes back unchanged and is not counted as an intervention.
- With the invariant terminal set and the exact model, thousands of random and adversarial proposals from
  feasible starts never leave the constraints (recursive feasibility), on every backend.
- A state outside the feasible set raises ``InfeasibleError``, or uses the stored plan with ``fallback="backup"``.
- Bad input gets one line.
"""

from __future__ import annotations

import numpy as np
import pytest

from linear_mpc import InfeasibleError, LinearMPC, SafetyFilter
from linear_mpc.examples import cartpole
from linear_mpc.safety import FilterResult, SafeController
from mpc_bridge import Controller

SOLVERS = ("osqp", "daqp", "casadi")

# double integrator, dt = 0.1
A2 = np.array([[1.0, 0.1], [0.0, 1.0]])
B2 = np.array([[0.005], [0.1]])
BOX2 = {"x_min": [-1.0, -1.0], "x_max": [1.0, 1.0], "u_min": -1.0, "u_max": 1.0}

# a 3-state, 2-input plant with one unstable mode and a non-identity correction weight
A3 = np.array([[1.02, 0.1, 0.0], [0.0, 0.95, 0.1], [0.05, 0.0, 0.9]])
B3 = np.array([[0.0, 0.05], [0.1, 0.0], [0.02, 0.08]])
BOX3 = {"x_min": [-1.0, -0.8, -1.2], "x_max": [1.0, 0.8, 1.2], "u_min": [-0.5, -0.6], "u_max": [0.5, 0.6]}
R3 = np.array([[2.0, 0.3], [0.3, 1.0]])


def _double_integrator(solver: str = "osqp", N: int = 10, **kw) -> SafetyFilter:
    return SafetyFilter((A2, B2), N, **BOX2, solver=solver, **kw)


def _three_state(solver: str = "osqp", N: int = 8, **kw) -> SafetyFilter:
    return SafetyFilter((A3, B3), N, **BOX3, R=R3, solver=solver, **kw)


def _cvxpy_projection(sf: SafetyFilter, A, B, x0, uL) -> np.ndarray | None:
    """``argmin ||u_0 - u_L||^2_R`` over the filter's constraints, by CVXPY + Clarabel (None when infeasible)."""
    cp = pytest.importorskip("cvxpy")
    n, m, N = sf.n, sf.m, sf.N
    x = cp.Variable((N + 1, n))
    u = cp.Variable((N, m))
    cons = [x[0] == x0]
    for k in range(N):
        cons.append(x[k + 1] == A @ x[k] + B @ u[k])
    fx = np.isfinite(sf.x_min)
    for k in range(1, N + 1):
        cons += [x[k][fx] >= sf.x_min[fx], x[k][fx] <= sf.x_max[fx]]
    cons += [u >= sf.u_min[None, :], u <= sf.u_max[None, :]]
    H, lo, hi = sf.terminal_rows
    fh = np.isfinite(hi)
    cons.append(H[fh] @ x[N] <= hi[fh])
    fl = np.isfinite(lo)
    if fl.any():
        cons.append(H[fl] @ x[N] >= lo[fl])
    d = u[0] - uL
    prob = cp.Problem(cp.Minimize(cp.quad_form(d, sf.R)), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        return None
    assert prob.status == "optimal", prob.status
    return np.asarray(u.value[0])


def _slsqp_projection(sf: SafetyFilter, A, B, x0, uL) -> np.ndarray:
    """The same projection on the condensed problem (states eliminated), by scipy's SLSQP."""
    from scipy.optimize import minimize

    n, m, N = sf.n, sf.m, sf.N
    # x_k = A^k x0 + sum_j A^(k-1-j) B u_j, k = 1..N, stacked: X = F x0 + Gm U
    F = np.vstack([np.linalg.matrix_power(A, k) for k in range(1, N + 1)])
    Gm = np.zeros((N * n, N * m))
    for k in range(1, N + 1):
        for j in range(k):
            Gm[(k - 1) * n : k * n, j * m : (j + 1) * m] = np.linalg.matrix_power(A, k - 1 - j) @ B
    fx = np.tile(np.isfinite(sf.x_min), N)
    lo_x, hi_x = np.tile(sf.x_min, N)[fx], np.tile(sf.x_max, N)[fx]
    H, _, h = sf.terminal_rows
    GN, FN = Gm[-n:], F[-n:]

    def ineq(U):
        X = F @ x0 + Gm @ U
        return np.r_[X[fx] - lo_x, hi_x - X[fx], h - H @ (FN @ x0 + GN @ U)]

    def obj(U):
        d = U[:m] - uL
        return d @ sf.R @ d

    def grad(U):
        g = np.zeros(N * m)
        g[:m] = 2 * sf.R @ (U[:m] - uL)
        return g

    Gi = np.vstack([Gm[fx], -Gm[fx], -H @ GN])
    res = minimize(obj, np.zeros(N * m), jac=grad, method="SLSQP",
                   bounds=list(zip(np.tile(sf.u_min, N), np.tile(sf.u_max, N), strict=True)),
                   constraints=[{"type": "ineq", "fun": ineq, "jac": lambda U: Gi}],
                   options={"ftol": 1e-14, "maxiter": 1000})
    assert res.success, res.message
    return res.x[:m]


def _feasible_points(sf: SafetyFilter, rng, count: int, scale: float = 1.0):
    """Random states in the box (scaled) from which the filter problem is feasible, with random proposals."""
    out = []
    lo, hi = np.where(np.isfinite(sf.x_min), sf.x_min, -1.0), np.where(np.isfinite(sf.x_max), sf.x_max, 1.0)
    ulo, uhi = sf.u_min, sf.u_max
    while len(out) < count:
        x = rng.uniform(scale * lo, scale * hi)
        uL = rng.uniform(ulo - 0.5 * (uhi - ulo), uhi + 0.5 * (uhi - ulo))  # often outside the input bounds
        try:
            sf.filter(x, uL)
        except InfeasibleError:
            continue
        out.append((x, uL))
    sf.reset()
    return out


# -- the projection, against a second solver ------------------------------------------------------------------
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("plant", ["double-integrator", "three-state"])
def test_filtered_input_is_the_projection_computed_by_cvxpy_clarabel(solver, plant):
    make, A, B = (_double_integrator, A2, B2) if plant == "double-integrator" else (_three_state, A3, B3)
    sf = make(solver)
    ref = make("daqp")  # only to draw the same feasible points for every backend
    pts = _feasible_points(ref, np.random.default_rng(7), 12)
    worst = 0.0
    n_changed = 0
    for x, uL in pts:
        truth = _cvxpy_projection(sf, A, B, x, uL)
        assert truth is not None
        r = sf.filter(x, uL)
        assert r.status == "optimal"
        worst = max(worst, float(np.max(np.abs(r.u - truth))))
        n_changed += r.intervened
        assert r.intervened == bool(np.linalg.norm(truth - uL) > 1e-5)
    assert worst < 2e-5, f"{solver} on {plant}: largest deviation from CVXPY+Clarabel {worst:.2e}"
    assert n_changed >= 4  # the points exercise real corrections, not only pass-throughs


def test_projection_matches_scipy_slsqp_on_the_condensed_problem():
    # a reference that needs neither CVXPY nor any of the filter's QP solvers
    for make, A, B in ((_double_integrator, A2, B2), (_three_state, A3, B3)):
        sf = make("osqp")
        for x, uL in _feasible_points(make("daqp"), np.random.default_rng(3), 6):
            truth = _slsqp_projection(sf, A, B, x, uL)
            r = sf.filter(x, uL)
            assert np.max(np.abs(r.u - truth)) < 1e-5, (x, uL, r.u, truth)


@pytest.mark.parametrize("solver", SOLVERS)
def test_equality_terminal_set_projection_matches_cvxpy(solver):
    sf = _double_integrator(solver, N=15, terminal_set="equality")
    for x, uL in _feasible_points(_double_integrator("daqp", N=15, terminal_set="equality"),
                                  np.random.default_rng(11), 5, scale=0.5):
        truth = _cvxpy_projection(sf, A2, B2, x, uL)
        assert np.max(np.abs(sf.filter(x, uL).u - truth)) < 2e-5


# -- a safe proposal passes unchanged --------------------------------------------------------------------------
@pytest.mark.parametrize("solver", SOLVERS)
def test_safe_proposal_passes_unchanged_and_is_not_counted(solver):
    sf = _three_state(solver)
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = rng.uniform(-0.1, 0.1, 3)
        uL = rng.uniform(-0.2, 0.2, 2)  # well inside: safe
        r = sf.filter(x, uL)
        assert np.array_equal(r.u, uL) and not r.intervened and r.correction == 0.0
    assert sf.interventions == 0 and sf.steps == 20


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_filtered_input_is_itself_safe(solver):
    # idempotence: the projection of a projection is itself (to solver precision), not an intervention
    sf = _double_integrator(solver)
    for x, uL in _feasible_points(_double_integrator("daqp"), np.random.default_rng(2), 10):
        r1 = sf.filter(x, uL)
        before = sf.interventions
        r2 = sf.filter(x, r1.u)
        assert np.max(np.abs(r2.u - r1.u)) < 1e-6
        assert not r2.intervened and sf.interventions == before


def test_interventions_are_counted_and_the_counters_reset():
    sf = _double_integrator()
    sf.filter([0.7, 0.7], [1.0])  # pushes toward x_max: corrected
    sf.filter([0.0, 0.0], [0.1])  # safe
    assert (sf.steps, sf.interventions, sf.backups) == (2, 1, 0)
    sf.reset()  # forgets the plan, keeps the counts
    assert sf.steps == 2 and sf.backup_plan is None
    sf.reset_counters()
    assert (sf.steps, sf.interventions, sf.backups) == (0, 0, 0)


# -- recursive feasibility: adversarial closed loops never leave the constraints --------------------------------
def _adversarial_loop(sf: SafetyFilter, A, B, rng, starts: int, steps: int) -> tuple[int, float]:
    """Closed loops on the exact model under random, bang-bang and bound-seeking proposals.

    Returns the number of filtered steps and the largest violation of any state or input bound.
    """
    worst = 0.0
    total = 0
    lo, hi = sf.x_min, sf.x_max
    for x, _ in _feasible_points(sf, rng, starts):
        sf.reset()
        for t in range(steps):
            kind = (t // 7 + total) % 3
            if kind == 0:  # uniform, far outside the input bounds
                uL = rng.uniform(3 * sf.u_min, 3 * sf.u_max)
            elif kind == 1:  # bang-bang, switching at random
                uL = np.where(rng.random(sf.m) < 0.5, sf.u_min, sf.u_max) * 2
            else:  # push the state toward the bound it is closest to
                i = int(np.argmin(np.minimum(hi - x, x - lo)))
                sign = 1.0 if hi[i] - x[i] < x[i] - lo[i] else -1.0
                grad = sign * (B.T @ A.T)[:, i] if A.shape[0] > 1 else sign * B[i]
                uL = 5 * np.sign(grad) * np.maximum(np.abs(sf.u_max), np.abs(sf.u_min))
            r = sf.filter(x, uL)  # never raises: recursive feasibility
            assert r.status == "optimal"
            worst = max(worst, float(np.max(r.u - sf.u_max)), float(np.max(sf.u_min - r.u)))
            x = A @ x + B @ r.u
            worst = max(worst, float(np.max(x - hi)), float(np.max(lo - x)))
            total += 1
    return total, worst


@pytest.mark.parametrize("solver", SOLVERS)
def test_random_and_adversarial_proposals_never_leave_the_constraints(solver):
    rng = np.random.default_rng(100)
    steps = 2000 if solver != "casadi" else 600
    total, worst = _adversarial_loop(_double_integrator(solver), A2, B2, rng, starts=steps // 100, steps=100)
    t3, w3 = _adversarial_loop(_three_state(solver), A3, B3, rng, starts=steps // 200, steps=100)
    assert total + t3 == 1.5 * steps  # every step filtered, none raised
    assert max(worst, w3) < 1e-6, f"largest bound violation {max(worst, w3):.2e}"


def test_unstable_cartpole_under_bang_bang_stays_inside():
    # the linearised cart-pole (an unstable mode; DAQP condenses the pre-stabilised problem)
    d = cartpole()
    sf = SafetyFilter((d["A"], d["B"]), 10, x_min=d["x_min"], x_max=d["x_max"], u_min=d["u_min"],
                      u_max=d["u_max"], G=d["G"], E=d["E"], solver="daqp")
    rng = np.random.default_rng(0)
    x = np.array([0.5, 0.0, 0.05, 0.0])
    worst = 0.0
    for t in range(1000):
        uL = np.array([10.0 if (t // 25) % 2 == 0 else -10.0]) * 3 + rng.normal(0, 2)
        r = sf.filter(x, uL)
        x = d["A"] @ x + d["B"] @ r.u
        fin = np.isfinite(d["x_max"])
        worst = max(worst, float(np.max(np.abs(x[fin]) - d["x_max"][fin])))
    assert worst < 1e-6
    assert sf.interventions > 0


def _boundary_loop(sf: SafetyFilter, steps: int = 60):
    """Full throttle into the position bound: the filtered state rides the boundary of the feasible set."""
    x = np.zeros(2)
    out = []
    for _ in range(steps):
        r = sf.filter(x, [1.0])
        out.append(r)
        x = A2 @ x + B2 @ r.u
    return out


@pytest.mark.parametrize("solver", SOLVERS)
def test_riding_the_boundary_agrees_with_daqp(solver):
    # full throttle into the bound: the filtered state rides the boundary of the feasible set (degenerate QPs)
    sf, ref = _double_integrator(solver), _double_integrator("daqp")
    res, exact = _boundary_loop(sf), _boundary_loop(ref)
    assert max(float(np.max(np.abs(a.u - b.u))) for a, b in zip(res, exact, strict=True)) < 1e-6
    assert sf.retries == sum(r.retried for r in res)


@pytest.mark.parametrize(("solver", "options"), [("osqp", {"max_iter": 1}), ("casadi", {"osqp": {"max_iter": 1}})])
def test_a_solve_that_stops_early_is_retried_with_daqp(solver, options):
    sf = _double_integrator(solver, solver_options=options)
    ref = _double_integrator("daqp")
    res, exact = _boundary_loop(sf, 15), _boundary_loop(ref, 15)
    assert max(float(np.max(np.abs(a.u - b.u))) for a, b in zip(res, exact, strict=True)) < 1e-8
    assert sf.retries == sum(r.retried for r in res) > 0
    assert all("daqp" in r.error for r in res if r.retried)


# -- infeasible states ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_state_raises_infeasible_error(solver):
    sf = _double_integrator(solver)
    with pytest.raises(InfeasibleError) as exc:
        sf.filter([0.95, 0.95], [0.0])  # too fast to stop before x_max
    assert exc.value.bound is not None
    assert sf.steps == 0


@pytest.mark.parametrize("solver", SOLVERS)
def test_backup_applies_the_stored_plan_then_raises_once_used_up(solver):
    N = 6
    sf = _double_integrator(solver, N=N, fallback="backup")
    r0 = sf.filter([0.5, 0.6], [1.0])
    stored = r0.plan[1:].copy()
    for k in range(N - 1):
        r = sf.filter([0.95, 0.95], [0.0])
        assert r.status == "backup" and r.error
        assert np.allclose(r.u, stored[k]) and r.backup_left == N - 2 - k
    assert sf.backups == N - 1
    with pytest.raises(InfeasibleError, match="no backup plan is left"):
        sf.filter([0.95, 0.95], [0.0])
    # a feasible state again: solved, and a fresh backup is stored
    assert sf.filter([0.0, 0.0], [0.0]).status == "optimal" and len(sf.backup_plan) == N - 1


def test_backup_steps_run_no_diagnosis_until_their_error_is_read(monkeypatch):
    # the diagnosis (an LP, 20-50x a solve) is for a reader: a backup step and the error raised once the backup is
    # used up run none of it; read, each names the bound of its own failed problem (x_max of the position or speed)
    import linear_mpc.diagnose as D

    calls = []
    real = D._diagnose
    monkeypatch.setattr(D, "_diagnose", lambda *a: calls.append(1) or real(*a))
    N = 4
    sf = _double_integrator("daqp", N=N, fallback="backup")
    sf.filter([0.5, 0.6], [1.0])
    backups = [sf.filter([0.95, 0.95], [0.0]) for _ in range(N - 1)]
    with pytest.raises(InfeasibleError) as exc:  # (no match=: it would read the message)
        sf.filter([0.95, 0.95], [0.0])
    assert not calls and all(r.status == "backup" for r in backups)
    assert exc.value.bound == "x_max" and len(calls) == 1
    assert "x_max" in backups[0].error and len(calls) == 2
    assert "no backup plan is left" in str(exc.value) and str(exc.value).endswith(f"at most N-1 = {N - 1} steps)")


def test_backup_without_a_stored_plan_raises():
    sf = _double_integrator(fallback="backup")
    with pytest.raises(InfeasibleError):
        sf.filter([0.95, 0.95], [0.0])


# -- the Controller wrapper ------------------------------------------------------------------------------------
class _Greedy:
    """Always full throttle: a policy that would leave the constraints."""

    def __init__(self):
        self.seeds = []

    def reset(self, seed=None):
        self.seeds.append(seed)

    def act(self, obs):
        return np.array([1.0])


def test_wrap_returns_a_controller_that_filters_each_act():
    sf = _double_integrator()
    inner = _Greedy()
    ctrl = sf.wrap(inner)
    assert isinstance(ctrl, Controller) and isinstance(ctrl, SafeController)
    ctrl.reset(seed=3)
    assert inner.seeds == [3]
    x = np.zeros(2)
    for _ in range(200):
        u = ctrl.act(x)
        x = A2 @ x + B2 @ u
        assert np.all(np.abs(x) <= 1 + 1e-6)
    assert isinstance(ctrl.last, FilterResult)
    assert 0 < ctrl.episode_interventions < ctrl.episode_steps == 200
    ctrl.reset()
    assert ctrl.episode_steps == 0 and sf.steps == 200  # the filter's counters are cumulative


class _RandomPolicy:
    """Uniform inputs in the bounds, seeded by reset (a stand-in for an exploring learner)."""

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, obs):
        return self.rng.uniform(-1.0, 1.0, 1)


def test_wrapped_policies_in_the_evaluation_harness_never_violate():
    # any Controller, wrapped in one line, in the toolkit's own LinearQuadratic env and evaluation harness
    import gymnasium as gym

    import mpc_bridge  # noqa: F401 (registers the envs)
    from mpc_bridge.evaluation import evaluate

    def env():
        return gym.make("mpc_bridge/LinearQuadratic-v0", A=A2, B=B2, G=np.eye(2), E=np.eye(1), x_min=-1.0,
                        x_max=1.0, u_min=-1.0, u_max=1.0, init_low=-0.3, init_high=0.3, max_steps=150)

    def outside(obs, info):
        return bool(np.any(np.abs(obs) > 1.0 + 1e-6))

    for policy in (_Greedy(), _RandomPolicy()):
        raw = evaluate(policy, env(), episodes=3, seed=1, violation_fn=outside)
        safe = evaluate(_double_integrator().wrap(policy), env(), episodes=3, seed=1, violation_fn=outside)
        assert safe.violations.sum() == 0 and np.all(safe.lengths == 150)
        if isinstance(policy, _Greedy):
            assert raw.violations.sum() > 0 and np.all(raw.lengths < 150)


def test_wrap_rejects_a_discrete_action_and_a_non_controller():
    sf = _double_integrator()

    class Discrete:
        def act(self, obs):
            return 1

    with pytest.raises(ValueError, match="discrete action"):
        sf.wrap(Discrete()).act(np.zeros(2))
    with pytest.raises(ValueError, match="act"):
        sf.wrap(object())
    with pytest.raises(TypeError, match="bogus"):
        sf.wrap(_Greedy(), bogus=1)


def test_wrap_with_obs_to_state():
    sf = _double_integrator()
    ctrl = sf.wrap(_Greedy(), obs_to_state=lambda obs: obs["state"])
    assert ctrl.act({"state": np.array([0.7, 0.7])})[0] < 1.0


# -- options ---------------------------------------------------------------------------------------------------
def test_warm_start_from_the_plan_and_from_the_solver_agree():
    rng = np.random.default_rng(4)
    a, b = _double_integrator(warm_start="plan"), _double_integrator(warm_start="solver")
    x = np.array([0.2, 0.0])
    for _ in range(60):
        uL = rng.uniform(-3, 3, 1)
        ra, rb = a.filter(x, uL), b.filter(x, uL)
        assert np.max(np.abs(ra.u - rb.u)) < 1e-6
        x = A2 @ x + B2 @ ra.u


def test_soft_state_bounds_polytopic_rows_and_given_terminal_set():
    H = np.vstack([np.eye(2), -np.eye(2)])
    sf = SafetyFilter((A2, B2), 10, **BOX2, terminal_set=(H, np.full(4, 0.5)), soft_x=True,
                      constraints=(np.array([[1.0, 1.0]]), np.zeros((1, 1)), [-1.5], [1.5]))
    for x in ([0.3, 0.4], [0.35, 0.5]):
        r = sf.filter(x, [1.0])
        assert r.plan.shape == (10, 1) and r.x.shape == (11, 2)
        assert np.all(H @ r.x[-1] <= 0.5 + 1e-6) and np.all(np.abs(r.x[1:].sum(axis=1)) <= 1.5 + 1e-6)
    assert sf.interventions >= 1
    assert sf.terminal_set == "(H, h)" and sf.terminal_gain is None


def test_invariant_terminal_set_includes_the_polytopic_rows():
    # |x1 + x2| <= 0.3: LinearMPC's invariant set alone (box and inputs) reaches |x1 + x2| = 1.05
    cons = (np.array([[1.0, 1.0]]), np.zeros((1, 1)), [-0.3], [0.3])
    sf = SafetyFilter((A2, B2), 10, **BOX2, constraints=cons, solver="daqp")
    H, _, h = sf.terminal_rows
    AK = A2 - B2 @ sf.terminal_gain
    X = np.random.default_rng(0).uniform(-1, 1, (20000, 2))
    inside = X[np.all(X @ H.T <= h, axis=1)]
    assert len(inside) > 1000 and np.abs(inside.sum(axis=1)).max() <= 0.3
    assert np.all(inside @ AK.T @ H.T <= h + 1e-9)  # invariant under the LQR loop
    rng = np.random.default_rng(1)
    x, worst = np.zeros(2), -np.inf
    for t in range(600):
        r = sf.filter(x, [3.0 if (t // 30) % 2 == 0 else -3.0] + rng.normal(0, 1, 1))
        x = A2 @ x + B2 @ r.u
        worst = max(worst, abs(x.sum()) - 0.3)
    assert worst <= 0.0 and sf.terminal_set == "invariant"


def test_margin_tightens_the_imposed_bounds():
    sf = _double_integrator()
    assert np.allclose(sf.x_max, 1.0 - 1e-6) and np.allclose(sf.x_min, -1.0 + 1e-6)
    assert np.array_equal(sf.u_max, [1.0])  # inputs exactly (the applied input is clipped)
    assert np.array_equal(_double_integrator(margin=0.0).x_max, [1.0, 1.0])
    eq = SafetyFilter((A2, B2), 5, x_min=[0.0, -1.0], x_max=[0.0, 1.0], u_min=-1, u_max=1, terminal_set=None)
    assert eq.x_min[0] == eq.x_max[0] == 0.0  # an equality bound is not tightened


def test_invariant_set_uses_the_given_lqr_weights():
    a = SafetyFilter((A2, B2), 5, **BOX2)
    b = SafetyFilter((A2, B2), 5, **BOX2, G=np.diag([10.0, 1.0]), E=[[0.1]])
    ref = LinearMPC((A2, B2), np.diag([10.0, 1.0]), [[0.1]], 5, "dare", **BOX2, terminal_set="invariant")
    assert np.allclose(b.terminal_gain, ref.terminal_gain)
    assert not np.allclose(a.terminal_gain, b.terminal_gain)


def test_statespace_model_and_repr():
    import control

    sys = control.ss(A2, B2, np.eye(2), np.zeros((2, 1)), 0.1)
    sf = SafetyFilter(sys, 8, **BOX2, solver="daqp")
    assert sf.filter([0.7, 0.7], [1.0]).intervened
    assert "SafetyFilter(n=2, m=1, horizon=8" in repr(sf)


# -- bad input: one line each ----------------------------------------------------------------------------------
def _one_line(excinfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg, msg
    return msg


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda sf: sf.filter([0.0, 0.0, 0.0], [0.0]), "x must have shape (2,)"),
        (lambda sf: sf.filter([0.0, 0.0], [0.0, 1.0]), "u must have shape (1,)"),
        (lambda sf: sf.filter([0.0, np.nan], [0.0]), "x must have finite entries"),
        (lambda sf: sf.filter([0.0, 0.0], [np.inf]), "u must have finite entries"),
        (lambda sf: sf.filter([0.0, 0.0], "a"), "u must be a real array"),
        (lambda sf: sf.filter([0.0, 1j], [0.0]), "x must be a real array"),
    ],
)
def test_bad_filter_input_gets_one_line(call, words):
    sf = _double_integrator()
    with pytest.raises(ValueError) as exc:
        call(sf)
    assert words in _one_line(exc)


@pytest.mark.parametrize(
    ("kwargs", "err", "words"),
    [
        ({"R": np.eye(2)}, ValueError, "R must have shape (1, 1)"),
        ({"R": -1.0}, ValueError, "R must be positive"),
        ({"fallback": "hold"}, ValueError, "fallback must be one of [None, 'backup']"),
        ({"warm_start": "cold"}, ValueError, "warm_start must be one of ['plan', 'solver']"),
        ({"tol": 0.0}, ValueError, "tol must be > 0"),
        ({"margin": -1.0}, ValueError, "margin must be >= 0"),
        ({"plan_weight": -1}, ValueError, "plan_weight must be > 0"),
        ({"terminal_set": "box"}, ValueError, "terminal_set must be one of"),
        ({"terminal_set": 3}, ValueError, "terminal_set must be one of"),
        ({"solver": "gurobi"}, ValueError, "solver must be one of"),
        ({"Qy": np.eye(2)}, TypeError, "Qy"),
        ({"rate_weight": 1.0}, TypeError, "rate_weight"),
        ({"bogus": 1}, TypeError, "bogus"),
        ({"x_min": [0.0, 0.0, 0.0]}, ValueError, "x_min must have shape (2,)"),
        ({"u_min": 2.0}, ValueError, "u_min must be <= u_max"),
    ],
)
def test_bad_construction_gets_one_line(kwargs, err, words):
    args = {**BOX2, **kwargs}
    with pytest.raises(err) as exc:
        SafetyFilter((A2, B2), 10, **args)
    assert words in _one_line(exc)


def test_bad_model_and_horizon_get_one_line():
    with pytest.raises(ValueError) as exc:
        SafetyFilter((A2, np.ones((3, 1))), 10, **BOX2)
    _one_line(exc)
    with pytest.raises(ValueError) as exc:
        SafetyFilter((A2, B2), 0, **BOX2)
    assert "horizon" in _one_line(exc)
