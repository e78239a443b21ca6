"""Benchmark: ``SafetyFilter.filter`` per step against the ``LinearMPC`` solve of the same size, per backend.

Issue #28's target: the filter's solve per step within 1.5x of the ``LinearMPC`` solve of the same size on the
same backend. Both have exactly the same constraint rows: the same model, horizon, state and input bounds and
the same terminal set (the maximal positively invariant set of the LQR of ``(G, E)``, computed once and given to
both as ``(H, h)``); ``LinearMPC`` minimises its cost with ``P = DARE``, the filter ``||u_0 - u_L||^2``.

Problems: a double integrator (dt = 0.1, ``|x| <= 1``, ``|u| <= 1``, N = 20), the linearised cart-pole of
:func:`linear_mpc.examples.cartpole` (unstable, N = 10), do-mpc's oscillating masses with its own bounds
(:func:`linear_mpc.examples.oscillating_masses`, ``tight=False``, ``E = I`` for the terminal LQR, N = 10).
Scenarios for the proposals ``u_L``: ``noisy`` (the LQR input plus Gaussian noise of half the input range:
some proposals are unsafe) and ``push`` (bang-bang at twice the input bound, switching every 25 steps: the
filtered state rides the boundary of the feasible set, the hard case for first-order solvers). The closed loop
is generated once by the filter on DAQP on the nominal model; every method then works through the same states
and proposals in the same order (so warm starts see a real closed-loop sequence), in 4 rounds of consecutive
steps per method (each block starts cold), the order alternating per round. Reported: median and p95 wall-clock
per call (``LinearMPC.control`` (u_0 only), ``LinearMPC.solve(x).u`` (the plan read out, as the filter reads
its plan) and ``SafetyFilter.filter``, each with its Python overhead), the ratios of the medians, the share of
steps where the filter intervened and where DAQP answered (``retry``), and the largest deviation of the filtered
input from DAQP's.

Run by hand (never in tests)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/safety_filter.py [--steps 400] [--no-write]

The table goes to ``benchmarks/RESULTS.md`` (section ``safety_filter``) with the command.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks._results import machine_line, update_section  # noqa: E402
from linear_mpc import LinearMPC, SafetyFilter  # noqa: E402
from linear_mpc.examples import cartpole, oscillating_masses  # noqa: E402

#: (label, backend, filter options): each backend at the filter's defaults, and OSQP / CasADi without the DAQP
#: retry (retry=None: OSQP at the backend's own max_iter), to show what the backend alone costs.
BACKENDS = (("osqp", "osqp", {}), ("osqp, retry=None", "osqp", {"retry": None}), ("daqp", "daqp", {}),
            ("casadi", "casadi", {}), ("casadi, retry=None", "casadi", {"retry": None}))
SCENARIOS = ("noisy", "push")
TARGET = 1.5


def problems() -> dict[str, dict]:
    """The benchmark problems: model, weights, bounds, horizon and a start state."""
    di = {"A": np.array([[1.0, 0.1], [0.0, 1.0]]), "B": np.array([[0.005], [0.1]]), "G": np.eye(2),
          "E": np.eye(1), "x_min": np.array([-1.0, -1.0]), "x_max": np.array([1.0, 1.0]),
          "u_min": np.array([-1.0]), "u_max": np.array([1.0]), "N": 20, "x0": np.array([-0.5, 0.0])}
    cp = cartpole()
    cp["N"] = 10
    cp["x0"] = np.array([0.0, 0.0, 0.05, 0.0])
    om = oscillating_masses(tight=False)
    om.update(E=np.eye(1), N=10, x0=np.array([0.5, 0.0, -0.5, 0.0]))
    return {"double-integrator N=20": di, "cartpole N=10": cp, "oscillating-masses N=10": om}


def _box(d: dict) -> dict:
    return {k: d[k] for k in ("x_min", "x_max", "u_min", "u_max")}


def trajectory(d: dict, scenario: str, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                             tuple]:
    """States, proposals and DAQP-filtered inputs of one closed loop, and the terminal set ``(H, h)`` used."""
    # the invariant set of the stated bounds (margin 0), given as (H, h) to every filter (which all tighten it
    # by the same margin) and to LinearMPC
    design = SafetyFilter((d["A"], d["B"]), d["N"], **_box(d), G=d["G"], E=d["E"], solver="daqp", margin=0.0)
    H, _, h = design.terminal_rows
    K = design.terminal_gain
    ref = SafetyFilter((d["A"], d["B"]), d["N"], **_box(d), terminal_set=(H, h), solver="daqp")
    rng = np.random.default_rng(seed)
    half = 0.5 * (d["u_max"] - d["u_min"])
    xs, uLs, us = [], [], []
    x = d["x0"].astype(float)
    for t in range(steps):
        if scenario == "noisy":
            uL = -K @ x + rng.normal(0.0, 1.0, len(half)) * half
        else:
            uL = (2.0 if (t // 25) % 2 == 0 else -2.0) * d["u_max"]
        r = ref.filter(x, uL)
        xs.append(x.copy())
        uLs.append(uL)
        us.append(r.u)
        x = d["A"] @ x + d["B"] @ r.u
    return np.array(xs), np.array(uLs), np.array(us), (H, h)


def time_pair(d: dict, backend: str, xs: np.ndarray, uLs: np.ndarray, terminal: tuple, rounds: int = 4,
              **options) -> dict:
    """Per-call times of ``LinearMPC.solve`` and ``SafetyFilter.filter`` on the same states, and the filter's
    inputs, intervention and retry flags."""
    mpc = LinearMPC((d["A"], d["B"]), d["G"], d["E"], d["N"], "dare", **_box(d), terminal_set=terminal,
                    solver=backend)
    sf = SafetyFilter((d["A"], d["B"]), d["N"], **_box(d), terminal_set=terminal, solver=backend, **options)
    T = len(xs)
    t_ctl, t_mpc, t_sf = np.zeros(T), np.zeros(T), np.zeros(T)
    u_sf = np.zeros_like(uLs)
    inter = np.zeros(T, bool)
    retried = np.zeros(T, bool)
    mpc_fail = 0
    blocks = np.array_split(np.arange(T), rounds)
    for r, idx in enumerate(blocks):
        order = ("ctl", "mpc", "sf") if r % 2 == 0 else ("sf", "mpc", "ctl")
        for who in order:
            mpc.reset()
            sf.reset()
            for i in idx:
                t0 = time.perf_counter()
                if who == "sf":
                    res = sf.filter(xs[i], uLs[i])
                    t_sf[i] = time.perf_counter() - t0
                    u_sf[i], inter[i], retried[i] = res.u, res.intervened, res.retried
                    continue
                try:
                    if who == "ctl":
                        mpc.control(xs[i])
                    else:
                        mpc.solve(xs[i]).u  # noqa: B018 (the plan read out, as the filter reads its plan)
                except Exception:  # a LinearMPC failure is counted, not timed away
                    mpc_fail += who == "mpc"
                (t_ctl if who == "ctl" else t_mpc)[i] = time.perf_counter() - t0
    return {"t_ctl": t_ctl, "t_mpc": t_mpc, "t_sf": t_sf, "u": u_sf, "intervened": inter, "retried": retried,
            "mpc_fail": mpc_fail, "rows": sf.mpc.qp.n_con, "vars": sf.mpc.qp.nz}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its section of ``benchmarks/RESULTS.md``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (``--steps``, ``--no-write``).

    Returns
    -------
    int
        0.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="closed-loop steps per problem and scenario")
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    ap.add_argument("--backends", default=None,
                    help="comma-separated labels of BACKENDS to run, e.g. 'daqp,osqp, retry=None' (default all; "
                         "implies --no-write)")
    args = ap.parse_args(argv)
    labels = [b[0] for b in BACKENDS]
    # a label's own ", retry=None" is not a separator
    chosen = labels if args.backends is None else [b.strip() for b in re.split(r",(?!\s*retry=)", args.backends)]
    bad = [b for b in chosen if b not in labels]
    if bad:
        ap.error(f"--backends takes labels from {labels}, got {bad}")
    if args.backends is not None:
        args.no_write = True
    rows = []
    for name, d in problems().items():
        for scenario in SCENARIOS:
            xs, uLs, u_ref, terminal = trajectory(d, scenario, args.steps)
            for label, backend, options in BACKENDS:
                if label not in chosen:
                    continue
                r = time_pair(d, backend, xs, uLs, terminal, **options)
                med = {k: np.median(r[k]) * 1e3 for k in ("t_ctl", "t_mpc", "t_sf")}
                p95 = {k: np.percentile(r[k], 95) * 1e3 for k in ("t_ctl", "t_mpc", "t_sf")}
                row = (name, scenario, label, r["vars"], r["rows"], med["t_ctl"], med["t_mpc"], p95["t_mpc"],
                       med["t_sf"], p95["t_sf"], med["t_sf"] / med["t_mpc"], med["t_sf"] / med["t_ctl"],
                       100 * r["intervened"].mean(), 100 * r["retried"].mean(), float(np.max(np.abs(r["u"] - u_ref))),
                       r["mpc_fail"])
                rows.append(row)
                print(" | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row), flush=True)
    cols = ["problem", "proposals", "backend", "QP vars", "QP rows", "LinearMPC control() median ms",
            "LinearMPC solve().u median ms", "solve().u p95 ms", "filter median ms", "filter p95 ms",
            "filter / solve().u", "filter / control()", "intervened %", "retried with DAQP %",
            "max abs(u - u_daqp)", "LinearMPC failures"]
    head = "| " + " | ".join(cols) + " |\n|" + "---|" * 3 + "---:|" * (len(cols) - 3) + "\n"
    body = "".join(f"| {a} | {b} | {c} | {v} | {nr} | {c1:.4f} | {d:.4f} | {e:.4f} | {f:.4f} | {g:.4f} | {h:.2f} | "
                   f"{h2:.2f} | {i:.0f} | {j:.0f} | {k:.1e} | {fail} |\n"
                   for a, b, c, v, nr, c1, d, e, f, g, h, h2, i, j, k, fail in rows)
    met = sum(r[10] <= TARGET for r in rows)
    met_ctl = sum(r[11] <= TARGET for r in rows)
    per_label = []
    for label, _, _ in BACKENDS:
        mine = [r for r in rows if r[2] == label]
        if not mine:
            continue
        ratios = [r[10] for r in mine]
        daqp_share = [r[13] for r in mine]
        per_label.append(f"`{label}` {sum(x <= TARGET for x in ratios)} of {len(mine)} (filter / solve().u "
                         f"{min(ratios):.2f}-{max(ratios):.2f}, DAQP answered {min(daqp_share):.0f}-"
                         f"{max(daqp_share):.0f}% of the steps)")
    md = (
        "## safety_filter: SafetyFilter.filter vs the LinearMPC solve of the same size\n\n"
        f"Command: `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/safety_filter.py --steps {args.steps}`\n"
        f"Machine: {machine_line()}. Same constraint rows for both (model, horizon, bounds and the LQR invariant "
        "terminal set as (H, h)); LinearMPC minimises its cost with P = DARE, the filter ||u_0 - u_L||^2. "
        "Same closed-loop states and proposals for every method (generated once by the DAQP filter), 4 rounds "
        "of consecutive calls per method, order alternating. `noisy`: LQR input plus noise of half the input "
        "range; `push`: bang-bang at twice the bound (the filtered state rides the boundary of the feasible "
        "set). Wall clock per call, Python overhead included. The filter runs at its defaults (osqp: max_iter "
        "500 and retry='daqp', which hands a stalled solve and the next N to DAQP).\n\n"
        + head + body
        + f"\nTarget filter / LinearMPC <= {TARGET} (medians): against `solve().u` (the plan read out, as the "
        f"filter reads its plan) met on {met} of {len(rows)} rows; against `control()` (u_0 only) on {met_ctl} of "
        f"{len(rows)}.\n\nPer backend: " + "; ".join(per_label) + ". Where DAQP answered most steps the row "
        "times DAQP, not the named backend. `retry=None` takes the filter's own retry away, not the backend's "
        "active-set fallback: a stalled OSQP or CasADi solve still goes to DAQP, and the next N - 1 solves with it "
        "(LinearMPC's hand-over); the LinearMPC columns are the same backend under the same rules.\n"
    )
    print(md)
    if not args.no_write:
        path = update_section("safety_filter", md)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
