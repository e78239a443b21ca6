"""Benchmark: the tail of the step time on the solvers' edge problem, per backend (what a stalled ADMM costs).

The edge problem is tests/test_solver_edges.py's: the gym cart-pole linearised upright (N = 10, ``P = "dare"``,
the LQR's invariant terminal set), in closed loop from recursively feasible starts near the angle bound, 25 steps
each (the states of an exact DAQP loop, the same for every backend). Each backend's controller is warm along each
start's 25 steps and reset between starts, as a controller runs episodes. Reported per backend: the median, p95,
p99 and largest ``LinearMPC.solve`` time (wall clock), the total over all steps, the paths that answered
(``MPCResult.path``) and the largest distance of the first input from Clarabel's interior-point solution of the
same QP (tolerances 1e-12).

``--against REV`` also runs the code of git revision ``REV`` (a temporary ``git worktree``, removed afterwards),
rounds alternating between the two in child processes (ABBA), so that both come from one run on the same machine.

Run by hand (never in tests)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/edge_tail.py [--starts 200] [--rounds 2] [--against REV]
        [--backends osqp,casadi] [--no-write]

The table goes to ``benchmarks/RESULTS.md`` (section ``edge_tail``) with the command.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))  # (benchmarks._results; the code under test goes first, see measure)
BACKENDS = ("osqp", "daqp", "casadi")


def measure(root: str, starts: int, backends: list[str]) -> dict[str, dict]:
    """Per backend: every step's solve time (s), the paths and the worst first-input error (code under ``root``)."""
    sys.path[:0] = [root, os.path.join(root, "tests")]
    from test_solver_edges import cartpole_invariant, clarabel_reference, feasible_starts

    runs = feasible_starts(starts)
    ref = clarabel_reference(runs)
    out: dict[str, dict] = {}
    for solver in backends:
        mpc = cartpole_invariant(solver)
        times: list[float] = []
        paths: dict[str, int] = {}
        worst = 0.0
        for i, run in enumerate(runs):
            mpc.reset()
            for k, x in enumerate(run):
                t0 = time.perf_counter()
                r = mpc.solve(x)
                times.append(time.perf_counter() - t0)
                paths[r.path] = paths.get(r.path, 0) + 1
                worst = max(worst, float(np.abs(r.u[0] - ref[i, k]).max()))
        out[solver] = {"times": times, "paths": paths, "worst": worst}
    return out


def _child(root: str, starts: int, backends: list[str]) -> dict[str, dict]:
    with tempfile.NamedTemporaryFile("r", suffix=".json") as fh:
        subprocess.run([sys.executable, str(ROOT / "benchmarks" / "edge_tail.py"), "--child", fh.name, "--code", root,
                        "--starts", str(starts), "--backends", ",".join(backends)], check=True)
        with open(fh.name) as result:
            return json.load(result)


def _merge(into: dict, new: dict) -> None:
    for solver, rec in new.items():
        acc = into.setdefault(solver, {"times": [], "paths": {}, "worst": 0.0})
        acc["times"] += rec["times"]
        for p, n in rec["paths"].items():
            acc["paths"][p] = acc["paths"].get(p, 0) + n
        acc["worst"] = max(acc["worst"], rec["worst"])


def _row(label: str, solver: str, rec: dict, rounds: int) -> str:
    t = np.asarray(rec["times"]) * 1e3
    paths = ", ".join(f"{p} {n}" for p, n in sorted(rec["paths"].items()))
    return (f"| {solver} | {label} | {np.median(t):.3f} | {np.percentile(t, 95):.2f} | {np.percentile(t, 99):.1f} | "
            f"{t.max():.0f} | {t.sum() / 1e3 / rounds:.1f} | {rec['worst']:.1e} | {paths} |")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=200, help="closed-loop starts (25 steps each)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds per code version (ABBA with --against)")
    ap.add_argument("--against", default=None, help="also time the code of this git revision, rounds alternating")
    ap.add_argument("--backends", default=",".join(BACKENDS), help="comma-separated backends (default all)")
    ap.add_argument("--no-write", action="store_true", help="print only; do not update RESULTS.md")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--code", default=str(ROOT), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    backends = [b for b in args.backends.split(",") if b]
    bad = sorted(set(backends) - set(BACKENDS))
    if bad or not backends:
        ap.error(f"--backends takes a comma-separated subset of {list(BACKENDS)}, got {args.backends!r}")
    if args.child:
        with open(args.child, "w") as fh:
            json.dump(measure(args.code, args.starts, backends), fh)
        return 0
    now: dict = {}
    before: dict = {}
    rev = None
    with tempfile.TemporaryDirectory() as tmp:
        old = os.path.join(tmp, "old")
        if args.against:
            rev = subprocess.run(["git", "rev-parse", "--short", args.against], cwd=ROOT, check=True,
                                 capture_output=True, text=True).stdout.strip()
            subprocess.run(["git", "worktree", "add", "--detach", old, rev], cwd=ROOT, check=True, capture_output=True)
        try:
            for i in range(args.rounds):
                order = [(str(ROOT), now)] + ([(old, before)] if rev else [])
                for code, acc in order if i % 2 == 0 else order[::-1]:
                    _merge(acc, _child(code, args.starts, backends))
                print(f"round {i + 1}/{args.rounds} done ({time.strftime('%H:%M:%S')})", flush=True)
        finally:
            if rev:
                subprocess.run(["git", "worktree", "remove", "--force", old], cwd=ROOT, capture_output=True)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    from benchmarks._results import machine_line, update_section

    cmd = " ".join(["OMP_NUM_THREADS=1 .venv/bin/python benchmarks/edge_tail.py",
                    *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "## edge_tail: the step time's tail on the solvers' edge problem",
        "",
        f"Command: `{cmd}` (HEAD {head})",
        f"Machine: {machine_line()}, one thread, wall clock. The cart-pole with its invariant terminal set "
        f"(tests/test_solver_edges.py), {args.starts} closed-loop starts x 25 steps near the angle bound, warm along "
        f"each start; {args.rounds} rounds per code version{' (ABBA)' if rev else ''}; total: seconds per round. "
        "Worst u0: the largest distance of the first input from Clarabel's (1e-12).",
        "",
        "| backend | code | median ms | p95 ms | p99 ms | max ms | total s | worst u0 | paths (steps, all rounds) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for solver in backends:
        lines.append(_row(f"HEAD {head}", solver, now[solver], args.rounds))
        if rev:
            lines.append(_row(rev, solver, before[solver], args.rounds))
    md = "\n".join(lines)
    print(md)
    if not args.no_write:
        update_section("edge_tail", md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
