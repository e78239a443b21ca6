"""Benchmark: linear MPC backends against a raw OSQP loop, CVXPY with a Parameter and do-mpc.

Problems: the OSQP documentation's quadcopter at N = 10 and N = 30, the 4-state cart-pole (inverted
pendulum, CartPole-v1 constants, linearised upright, |F| <= 10 N, |x| <= 2.4, |theta| <= 0.21, P = DARE) at
N = 20, from theta = 0.1; a terminal-constraint problem (the same cart-pole at N = 10 with
``terminal_set="invariant"``: the maximal positively invariant set of its LQR loop, 98 rows at stage N) and an
output-tracking problem (python-control's MPT3 aircraft at N = 10: outputs ``y = C x`` weighted by
``Qy = 10 I`` toward the steady-state output ``C xd`` of ``ud = (0.8, -0.3)``, ``|y_0| <= 0.5``, ``E = diag(3, 2)``
on ``u``, ``P = C'Qy C``). For each, a closed loop on the
nominal model is generated once with an exactly solved QP (OSQP at eps 1e-10 with polishing, checked
against DAQP's active-set solution); every method then computes its first input at the same states in the
same order (so warm starts see a real closed-loop sequence). The steps are split into 4 rounds; in each round
every method runs its block of consecutive steps (hot caches, as in a real loop), the method order rotating
from round to round so that machine noise hits all methods alike (do-mpc, slow, runs the first
``dompc_steps / 4`` steps of each round). Reported: set-up time, median and p95 per-step time, and the largest
deviation of the first input from the exact one.

The raw loop is the documented pattern with OSQP's polishing off (its default) at eps_abs = eps_rel = 1e-6; a
second raw loop runs at our default settings (eps 1e-9, no polishing), so the overhead of the backend shows apart
from the tolerance. do-mpc is not run on the terminal-set and output problems (it has no such rows).

Run by hand (never in tests)::

    .venv/bin/python benchmarks/mpc_solvers.py [--steps 200] [--dompc-steps 40] [--no-write]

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
from linear_mpc.examples import aircraft, cartpole, quadcopter  # noqa: E402

#: The raw documented loop's settings: OSQP's documented MPC pattern (no polishing) at eps 1e-6.
RAW_SETTINGS = {**OSQP_DEFAULTS, "eps_abs": 1e-6, "eps_rel": 1e-6, "eps_prim_inf": 1e-7, "eps_dual_inf": 1e-7,
                "polishing": False}


def problem(name: str, N: int) -> dict:
    """The benchmark problem ``name``: quadcopter (x_ref = e_3), cartpole (regulate to 0), cartpole-invariant
    (with the invariant terminal set), aircraft-outputs (output tracking with an output bound)."""
    if name == "quadcopter":
        d = quadcopter()
        d["ours"] = {}
    elif name.startswith("cartpole"):
        d = cartpole()
        d["P"] = L.dare_terminal(d["A"], d["B"], d["G"], d["E"])  # a stabilising terminal cost
        d["x_ref"] = np.zeros(4)
        d["ours"] = {}
        if name == "cartpole-invariant":
            d["ours"] = {"terminal_set": "invariant"}
            m = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], N, "dare", x_min=d["x_min"], x_max=d["x_max"],
                            u_min=d["u_min"], u_max=d["u_max"], terminal_set="invariant", solver="daqp")
            d["terminal"] = (m.terminal_rows[0], m.terminal_rows[2])
    elif name == "aircraft-outputs":
        a = aircraft()
        C, Qy = a["C"], 10.0 * np.eye(4)
        xd = a["x_ref"]
        yr = C @ xd
        d = {"A": a["A"], "B": a["B"], "E": a["E"], "P": C.T @ Qy @ C, "x_min": np.full(5, -np.inf),
             "x_max": np.full(5, np.inf), "u_min": a["u_min"], "u_max": a["u_max"], "x0": a["x0"], "dt": a["dt"],
             "G": C.T @ Qy @ C, "x_ref": xd}  # for the raw loop and CVXPY: G = C'Qy C, G xd = C'Qy y_ref
        y_max = np.array([0.5, np.inf, np.inf, np.inf])
        d["outputs"] = (C, -y_max, y_max)
        # ours: the output weight, reference and bound by name (G = 0; P keeps the terminal term toward xd)
        d["ours"] = {"G": np.zeros((5, 5)), "C": C, "Qy": Qy, "y_ref": yr, "y_min": -y_max, "y_max": y_max}
    else:
        raise ValueError(f"unknown problem {name!r}")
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
        blocks, lo, hi = [Aeq, Aineq], [leq, lineq], [leq, uineq]
        if "outputs" in d:  # y_min <= C x_k <= y_max, k = 1..N
            Cy, ymin, ymax = d["outputs"]
            py = Cy.shape[0]
            blocks.append(sp.hstack([sp.csc_matrix((N * py, n)), sp.kron(sp.eye(N), Cy),
                                     sp.csc_matrix((N * py, N * m))]))
            lo.append(np.kron(np.ones(N), ymin))
            hi.append(np.kron(np.ones(N), ymax))
        if "terminal" in d:  # H x_N <= h
            Ht, ht = d["terminal"]
            blocks.append(sp.hstack([sp.csc_matrix((len(ht), N * n)), sp.csc_matrix(Ht),
                                     sp.csc_matrix((len(ht), N * m))]))
            lo.append(np.full(len(ht), -np.inf))
            hi.append(ht)
        self.A = sp.vstack(blocks, format="csc")
        self.l = np.hstack(lo)
        self.u = np.hstack(hi)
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
        if "outputs" in d:
            Cy, ymin, ymax = d["outputs"]
            fin_lo, fin_hi = np.isfinite(ymin), np.isfinite(ymax)
            for k in range(1, N + 1):
                cons += [Cy[fin_lo] @ x[k] >= ymin[fin_lo], Cy[fin_hi] @ x[k] <= ymax[fin_hi]]
        if "terminal" in d:
            cons.append(d["terminal"][0] @ x[N] <= d["terminal"][1])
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
    opts = {**d["ours"], **kw}
    G = opts.pop("G", d["G"])
    mpc = L.LinearMPC((d["A"], d["B"]), G, d["E"], N, d["P"], x_min=d["x_min"], x_max=d["x_max"],
                      u_min=d["u_min"], u_max=d["u_max"], solver=solver, x_ref=d["x_ref"], **opts)
    return mpc.control


def exact_loop(d: dict, N: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """States of the closed loop and the exact first inputs (OSQP eps 1e-10 + polish, DAQP cross-check)."""
    tight = {**OSQP_DEFAULTS, "eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}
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
    d = problem(name, N)
    xs, us_exact = exact_loop(d, N, steps)
    makers = {
        "linear_mpc osqp": lambda: ours(d, N, "osqp"),
        "linear_mpc daqp": lambda: ours(d, N, "daqp"),
        "linear_mpc casadi (osqp plugin)": lambda: ours(d, N, "casadi"),
        "raw OSQP loop": lambda: RawOSQP(d, N, dict(RAW_SETTINGS)),
        "raw OSQP loop, our settings": lambda: RawOSQP(d, N, dict(OSQP_DEFAULTS)),
        "CVXPY + Parameter (OSQP)": lambda: CvxpyParam(d, N, dict(OSQP_DEFAULTS)),
    }
    if "outputs" not in d and "terminal" not in d:
        makers["do-mpc (IPOPT)"] = lambda: DoMPC(d, N)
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
    ap.add_argument("--only", default=None, help="run only the problems whose label contains this (implies --no-write)")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    cases = [("quadcopter", 10), ("quadcopter", 30), ("cartpole", 20), ("cartpole-invariant", 10),
             ("aircraft-outputs", 10)]
    if args.only:
        cases = [c for c in cases if args.only in f"{c[0]} N={c[1]}"]
        args.no_write = True
    rows = []
    for name, N in cases:
        rows += run_case(name, N, args.steps, args.dompc_steps)
        print(f"done {name} N={N}", flush=True)

    cmd = " ".join([".venv/bin/python benchmarks/mpc_solvers.py", *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "## mpc_solvers: linear MPC backends vs raw OSQP, CVXPY and do-mpc",
        "",
        f"Command: `{cmd}`",
        f"Machine: {machine_line()}. Our OSQP backend at its defaults (eps_abs = eps_rel = "
        f"{OSQP_DEFAULTS['eps_abs']:g}, no polishing);",
        "the raw loop is OSQP's documented set-up-once pattern at eps 1e-6 without polishing, the second raw loop",
        "and CVXPY use our settings. cartpole-invariant: the cart-pole at N = 10 with `terminal_set=\"invariant\"`",
        "(our set-up time includes computing the invariant set by LPs); aircraft-outputs: output tracking with",
        "`C, Qy, y_ref, y_max` (see the module docstring). Same closed-loop states for every method, in 4 rounds",
        "of consecutive steps per method (order rotated per round); do-mpc is timed on the first steps of each",
        "round and not run on the terminal-set and output problems. `max |u0 - u0*|` is against an exact QP",
        "solution (OSQP eps 1e-10 + polish, agreeing with DAQP's active set to 1e-6). Times per control step",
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
              "| problem | osqp / raw | osqp / raw (our settings) | daqp / raw | CVXPY / osqp | CVXPY / daqp | "
              "do-mpc / osqp | do-mpc / daqp |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, N in cases:
        sel = {r["method"]: r["median"] for r in rows if r["problem"] == f"{name} N={N}"}
        o, q, raw = sel["linear_mpc osqp"], sel["linear_mpc daqp"], sel["raw OSQP loop"]
        raw2, cv, dm = sel["raw OSQP loop, our settings"], sel["CVXPY + Parameter (OSQP)"], sel.get("do-mpc (IPOPT)")
        dmo = f"{dm / o:.0f}" if dm else "–"
        dmq = f"{dm / q:.0f}" if dm else "–"
        lines.append(f"| {name} N={N} | {o / raw:.2f} | {o / raw2:.2f} | {q / raw:.2f} | {cv / o:.1f} | "
                     f"{cv / q:.1f} | {dmo} | {dmq} |")
    md = "\n".join(lines)
    print(md)
    if not args.no_write:
        update_section("mpc_solvers", md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
