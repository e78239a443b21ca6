"""What a caught infeasibility costs: the failed solve alone, against the solve and its diagnosis.

Since 2026-12-25 :class:`linear_mpc.InfeasibleError` is diagnosed when its message or a field is first read
(:func:`linear_mpc.diagnose.defer_diagnosis`): a caller that catches the error (a fallback, the safety filter's
backup, a training loop counting failures) pays for the failed solve only. Before, every failure ran the elastic
linear program at once. For each problem and backend this times, alternating in one process (median of
``--reps`` rounds, wall clock):

- ``caught``: the infeasible ``solve`` caught and dropped (now);
- ``read``: the same, then ``str(err)`` read (what every failure cost before: the diagnosis ran in any case);
- ``feasible``: a feasible solve of the same problem, for scale.

Problems: the guide's double integrator (``docs/guide/classical_mpc.md``: N = 5, too fast to stop before x = 3)
and the safety-filter study's cart-pole filter (N = 10, the invariant terminal set's 126 rows) from a state that
leaves its angle bound. Writes the ``infeasible_cost`` section of ``benchmarks/RESULTS.md``::

    OMP_NUM_THREADS=1 python benchmarks/infeasible_cost.py [--reps 200]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import linear_mpc as L  # noqa: E402
from benchmarks._results import machine_line, update_section  # noqa: E402

BACKENDS = ("daqp", "osqp", "casadi")


def _problems(solver: str):
    from studies import safety_filter as sf
    from studies.safety import safety_filter_for

    Ad = np.array([[1.0, 0.1], [0.0, 1.0]])
    Bd = np.array([[0.005], [0.1]])
    weak = L.LinearMPC((Ad, Bd), np.eye(2), [[0.1]], 5, x_min=[-1, -0.5], x_max=[3, 0.5], u_min=-0.1, u_max=0.1,
                       solver=solver)
    yield "double integrator N=5", weak, np.array([2.9, 0.5]), np.array([0.0, 0.0])
    f = safety_filter_for(sf.CARTPOLE_C, horizon=sf.FILTER_HORIZON, solver=solver)
    yield "cart-pole filter N=10", f.mpc, np.array([0.0, 0.0, 0.19, 2.0]), np.array([0.1, 0.0, 0.02, 0.0])


def _time(f) -> float:
    t0 = time.perf_counter()
    f()
    return (time.perf_counter() - t0) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=200, help="rounds per problem and backend (default 200)")
    args = ap.parse_args()

    def caught(mpc, x, read):
        try:
            mpc.solve(x)
        except L.InfeasibleError as err:
            if read:
                str(err)
            return
        raise AssertionError("the benchmark's infeasible start solved")

    rows = []
    for solver in BACKENDS:
        for name, mpc, bad, good in _problems(solver):
            caught(mpc, bad, True)  # set-up and one diagnosis outside the timing
            mpc.solve(good)
            t = {"caught": [], "read": [], "feasible": []}
            for _ in range(args.reps):
                t["caught"].append(_time(lambda: caught(mpc, bad, False)))  # noqa: B023 (called at once)
                t["read"].append(_time(lambda: caught(mpc, bad, True)))  # noqa: B023
                t["feasible"].append(_time(lambda: mpc.solve(good)))  # noqa: B023
            med = {k: statistics.median(v) for k, v in t.items()}
            rows.append((name, solver, med["feasible"], med["caught"], med["read"], med["read"] / med["caught"]))
            print(f"{name:24s} {solver:7s} feasible {med['feasible']:.3f} caught {med['caught']:.3f} "
                  f"read {med['read']:.3f} ms  read/caught {med['read'] / med['caught']:.1f}", flush=True)
    lines = ["## infeasible_cost: a caught infeasibility, with and without reading its diagnosis", "",
             f"`OMP_NUM_THREADS=1 python benchmarks/infeasible_cost.py --reps {args.reps}` ({machine_line()}). "
             "Median wall ms of a solve; `caught`: an infeasible solve whose error is caught and dropped (the "
             "diagnosis deferred, never run); `read`: the same and `str(err)` (the diagnosis, a HiGHS linear "
             "program: what every failure cost before the deferral); `feasible`: a feasible solve for scale.", "",
             "| problem | backend | feasible ms | caught ms | read ms | read / caught |", "|---|---|---|---|---|---|"]
    lines += [f"| {n} | {s} | {f:.3f} | {c:.3f} | {r:.3f} | {q:.1f} |" for n, s, f, c, r, q in rows]
    qs = [q for *_, q in rows]
    lines += ["", f"A caught infeasibility is {min(qs):.1f}-{max(qs):.1f}x cheaper than one diagnosed at once."]
    update_section("infeasible_cost", "\n".join(lines))


if __name__ == "__main__":
    main()
