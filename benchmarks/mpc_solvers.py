"""Benchmark: linear MPC backends against a raw OSQP loop, CVXPY with a Parameter and do-mpc.

Problems: the OSQP documentation's quadcopter at N = 10 and N = 30, and the 4-state cart-pole (inverted
pendulum, CartPole-v1 constants, linearised upright, |F| <= 10 N, |x| <= 2.4, |theta| <= 0.21, P = DARE) at
N = 20, from theta = 0.1. For each, a closed loop on the
nominal model is generated once with an exactly solved QP (OSQP at eps 1e-10 with polishing, checked
against DAQP's active-set solution); every method then computes its first input at the same states in the
same order (so warm starts see a real closed-loop sequence). The steps are split into 4 rounds; in each round
every method runs its block of consecutive steps (hot caches, as in a real loop), the method order rotating
from round to round so that machine noise hits all methods alike (do-mpc, slow, runs the first
``dompc_steps / 4`` steps of each round). Reported: set-up time, median and p95 per-step time, and the largest
deviation of the first input from the exact one.

Run by hand (never in tests)::

    /work/venv/bin/python benchmarks/mpc_solvers.py [--steps 200] [--dompc-steps 40] [--no-write]

The table goes to ``benchmarks/RESULTS.md`` (section ``mpc_solvers``) with the command.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import osqp  # noqa: E402
import scipy.sparse as sp  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import linear_mpc as L  # noqa: E402
from benchmarks._results import machine_line, update_section  # noqa: E402
from linear_mpc.backends import OSQP_DEFAULTS  # noqa: E402
from linear_mpc.examples import cartpole, quadcopter  # noqa: E402


def problem(name: str) -> dict:
    """The benchmark problem ``name``: quadcopter (x_ref = e_3) or cartpole (regulate to 0)."""
    if name == "quadcopter":
        d = quadcopter()
        d["x_ref"] = d["x_ref"]
    else:
        d = cartpole()
        d["P"] = L.dare_terminal(d["A"], d["B"], d["G"], d["E"])  # a stabilising terminal cost
        d["x_ref"] = np.zeros(4)
    return d


# -- hand-written raw OSQP loop (the OSQP docs' MPC example, set up once, vectors updated) ------------------
class RawOSQP:
    """The OSQP documentation's MPC example as a loop: build the QP once, update l/u with x0, warm start."""

    def __init__(self, d: dict, N: int, settings: dict):
        A, B, G, E, P = d["A"], d["B"], d["G"], d["E"], d["P"]
        n, m = B.shape
        xr = d["x_ref"]
        # 1/2 z'Hz + q'z with H = 2 blkdiag(G.., P, E..): the same problem as J (no 1/2)
        H = sp.block_diag([sp.kron(sp.eye(N), 2 * G), 2 * P, sp.kron(sp.eye(N), 2 * E)], format="csc")
        q = np.hstack([np.kron(np.ones(N), -2 * G @ xr), -2 * P @ xr, np.zeros(N * m)])
        Ax = sp.kron(sp.eye(N + 1), -sp.eye(n)) + sp.kron(sp.eye(N + 1, k=-1), A)
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, N)), sp.eye(N)]), B)
        Aeq = sp.hstack([Ax, Bu])
        leq = np.hstack([-d["x0"], np.zeros(N * n)])
        xmin, xmax = d["x_min"], d["x_max"]
        # state bounds on x_1..x_N (x_0 is the measurement), input bounds on u_0..u_{N-1}
        Aineq = sp.block_diag([sp.csc_matrix((n, n)), sp.kron(sp.eye(N), sp.eye(n)), sp.eye(N * m)])
        lineq = np.hstack([np.full(n, -np.inf), np.kron(np.ones(N), xmin), np.kron(np.ones(N), d["u_min"])])
        uineq = np.hstack([np.full(n, np.inf), np.kron(np.ones(N), xmax), np.kron(np.ones(N), d["u_max"])])
        self.A = sp.vstack([Aeq, Aineq], format="csc")
        self.l = np.hstack([leq, lineq])
        self.u = np.hstack([leq, uineq])
        self.prob = osqp.OSQP()
        self.prob.setup(sp.triu(H, format="csc"), q, self.A, self.l, self.u, **settings)
        self.n, self.m, self.N = n, m, N
        self.iu0 = (N + 1) * n

    def __call__(self, x0: np.ndarray) -> np.ndarray:
        self.l[: self.n] = -x0
        self.u[: self.n] = -x0
        self.prob.update(l=self.l, u=self.u)
        res = self.prob.solve(raise_error=False)
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            raise RuntimeError(f"raw OSQP: {res.info.status}")
        return res.x[self.iu0 : self.iu0 + self.m]


# -- CVXPY with a Parameter (DPP: quad forms of variables only, reference terms linear) ---------------------
class CvxpyParam:
    """CVXPY problem built once with ``x0`` a Parameter, written DPP-compliant; solved with OSQP."""

    def __init__(self, d: dict, N: int, settings: dict):
        import cvxpy as cp

        A, B, G, E, P = d["A"], d["B"], d["G"], d["E"], d["P"]
        n, m = B.shape
        xr = d["x_ref"]
        self.x0 = cp.Parameter(n)
        x = cp.Variable((N + 1, n))
        u = cp.Variable((N, m))
        cost = 0
        cons = [x[0] == self.x0]
        fin_lo, fin_hi = np.isfinite(d["x_min"]), np.isfinite(d["x_max"])
        for k in range(N):
            cost += cp.quad_form(x[k], G) - 2 * (G @ xr) @ x[k] + cp.quad_form(u[k], E)
            cons += [x[k + 1] == A @ x[k] + B @ u[k], u[k] >= d["u_min"], u[k] <= d["u_max"]]
            if fin_lo.any():
                cons.append(x[k + 1][fin_lo] >= d["x_min"][fin_lo])
            if fin_hi.any():
                cons.append(x[k + 1][fin_hi] <= d["x_max"][fin_hi])
        cost += cp.quad_form(x[N], P) - 2 * (P @ xr) @ x[N]
        self.prob = cp.Problem(cp.Minimize(cost), cons)
        assert self.prob.is_dpp(), "CVXPY problem is not DPP"
        self.u = u
        self.cp = cp
        self.settings = {k: v for k, v in settings.items() if k in ("eps_abs", "eps_rel", "max_iter", "polishing")}
        self.x0.value = d["x0"]
        self.prob.solve(solver=cp.OSQP, warm_start=True, **self.settings)

    def __call__(self, x0: np.ndarray) -> np.ndarray:
        self.x0.value = x0
        self.prob.solve(solver=self.cp.OSQP, warm_start=True, **self.settings)
        if self.prob.status != "optimal":
            raise RuntimeError(f"cvxpy: {self.prob.status}")
        return self.u.value[0]


# -- do-mpc (IPOPT on the discrete linear model) -------------------------------------------------------------
class DoMPC:
    """do-mpc MPC on the same discrete model, cost and bounds (IPOPT, tol 1e-10)."""

    def __init__(self, d: dict, N: int):
        import casadi as ca
        import do_mpc

        A, B, G, E, P = d["A"], d["B"], d["G"], d["E"], d["P"]
        n, m = B.shape
        xr = d["x_ref"]
        model = do_mpc.model.Model("discrete")
        x = model.set_variable("_x", "x", shape=(n, 1))
        u = model.set_variable("_u", "u", shape=(m, 1))
        model.set_rhs("x", ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = float(d.get("dt", 0.1))
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0, "ipopt.tol": 1e-10}
        dx = x - ca.DM(xr)
        lterm = ca.mtimes([dx.T, ca.DM(G), dx]) + ca.mtimes([u.T, ca.DM(E), u])
        mterm = ca.mtimes([dx.T, ca.DM(P), dx])
        mpc.set_objective(lterm=lterm, mterm=mterm)
        mpc.set_rterm(u=0.0)
        lo, hi = d["x_min"].copy(), d["x_max"].copy()
        lo[~np.isfinite(lo)] = -1e20
        hi[~np.isfinite(hi)] = 1e20
        mpc.bounds["lower", "_x", "x"] = lo
        mpc.bounds["upper", "_x", "x"] = hi
        mpc.bounds["lower", "_u", "u"] = d["u_min"]
        mpc.bounds["upper", "_u", "u"] = d["u_max"]
        mpc.setup()
        mpc.x0 = d["x0"]
        mpc.set_initial_guess()
        self.mpc = mpc

    def __call__(self, x0: np.ndarray) -> np.ndarray:
        return np.asarray(self.mpc.make_step(x0.reshape(-1, 1))).ravel()


def ours(d: dict, N: int, solver: str, **kw):
    mpc = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], N, d["P"], x_min=d["x_min"], x_max=d["x_max"],
                      u_min=d["u_min"], u_max=d["u_max"], solver=solver, x_ref=d["x_ref"], **kw)
    return mpc.control


def exact_loop(d: dict, N: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """States of the closed loop and the exact first inputs (OSQP eps 1e-10 + polish, DAQP cross-check)."""
    tight = {**OSQP_DEFAULTS, "eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000}
    ref = RawOSQP(d, N, tight)
    dq = ours(d, N, "daqp")
    x = d["x0"].copy()
    xs, us = [], []
    for _ in range(steps):
        u = ref(x)
        gap = np.abs(dq(x) - u).max()
        if gap > 1e-6:
            raise RuntimeError(f"exact references disagree by {gap:.2e}")
        xs.append(x.copy())
        us.append(u.copy())
        x = d["A"] @ x + d["B"] @ u
    return np.array(xs), np.array(us)


def run_case(name: str, N: int, steps: int, dompc_steps: int, rounds: int = 4) -> list[dict]:
    d = problem(name)
    xs, us_exact = exact_loop(d, N, steps)
    makers = {
        "linear_mpc osqp": lambda: ours(d, N, "osqp"),
        "linear_mpc daqp": lambda: ours(d, N, "daqp"),
        "linear_mpc casadi (osqp plugin)": lambda: ours(d, N, "casadi"),
        "raw OSQP loop": lambda: RawOSQP(d, N, dict(OSQP_DEFAULTS)),
        "CVXPY + Parameter (OSQP)": lambda: CvxpyParam(d, N, dict(OSQP_DEFAULTS)),
        "do-mpc (IPOPT)": lambda: DoMPC(d, N),
    }
    methods, setup = {}, {}
    for key, make in makers.items():
        t0 = time.perf_counter()
        methods[key] = make()
        setup[key] = time.perf_counter() - t0
    times = {k: [] for k in methods}
    err = dict.fromkeys(methods, 0.0)
    # rounds of consecutive steps per method (a controller runs with hot caches), the method order rotated
    # from round to round so that slow phases of a shared machine hit every method alike
    keys = list(methods)
    bounds = np.linspace(0, len(xs), rounds + 1).astype(int)
    for r in range(rounds):
        for key in keys[r % len(keys):] + keys[: r % len(keys)]:
            f = methods[key]
            for k in range(bounds[r], bounds[r + 1]):
                if key.startswith("do-mpc") and k >= bounds[r] + dompc_steps // rounds:
                    break
                t0 = time.perf_counter()
                u = f(xs[k])
                times[key].append(time.perf_counter() - t0)
                err[key] = max(err[key], float(np.abs(np.asarray(u) - us_exact[k]).max()))
    rows = []
    for key in methods:
        t = np.array(times[key])
        rows.append(dict(problem=f"{name} N={N}", method=key, setup=setup[key], median=float(np.median(t)),
                         p95=float(np.percentile(t, 95)), err=err[key], n=len(t)))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="closed-loop steps per problem")
    ap.add_argument("--dompc-steps", type=int, default=40, help="steps timed for do-mpc (slow)")
    ap.add_argument("--no-write", action="store_true", help="print only; do not update RESULTS.md")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    cases = [("quadcopter", 10), ("quadcopter", 30), ("cartpole", 20)]
    rows = []
    for name, N in cases:
        rows += run_case(name, N, args.steps, args.dompc_steps)
        print(f"done {name} N={N}", flush=True)

    cmd = " ".join(["/work/venv/bin/python benchmarks/mpc_solvers.py", *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "## mpc_solvers: linear MPC backends vs raw OSQP, CVXPY and do-mpc",
        "",
        f"Command: `{cmd}`",
        f"Machine: {machine_line()}. OSQP settings for our backend, the raw loop and CVXPY: eps_abs = eps_rel = 1e-6,",
        "polishing on. Same closed-loop states for every method, in 4 rounds of consecutive steps per method (order",
        "rotated per round); do-mpc is timed on the first steps of each round. `max |u0 - u0*|` is against an exact",
        "QP solution (OSQP eps 1e-10 + polish, agreeing with DAQP's active set to 1e-6). Times per control step",
        "(wall clock, including each method's Python overhead).",
        "",
        "| problem | method | set-up ms | median ms | p95 ms | max abs(u0 - u0*) | steps |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['method']} | {1e3 * r['setup']:.1f} | {1e3 * r['median']:.4f} | "
                     f"{1e3 * r['p95']:.4f} | {r['err']:.1e} | {r['n']} |")
    lines += ["", "Ratios of median per-step times (targets: osqp/raw <= 1.2, daqp/raw <= 0.5 on quadcopter N=10,",
              "CVXPY/ours >= 20, do-mpc/ours >= 100):", "",
              "| problem | osqp / raw | daqp / raw | CVXPY / osqp | CVXPY / daqp | do-mpc / osqp | do-mpc / daqp |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    for name, N in cases:
        sel = {r["method"]: r["median"] for r in rows if r["problem"] == f"{name} N={N}"}
        o, q, raw = sel["linear_mpc osqp"], sel["linear_mpc daqp"], sel["raw OSQP loop"]
        cv, dm = sel["CVXPY + Parameter (OSQP)"], sel["do-mpc (IPOPT)"]
        lines.append(f"| {name} N={N} | {o / raw:.2f} | {q / raw:.2f} | {cv / o:.1f} | {cv / q:.1f} | "
                     f"{dm / o:.0f} | {dm / q:.0f} |")
    md = "\n".join(lines)
    print(md)
    if not args.no_write:
        update_section("mpc_solvers", md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
