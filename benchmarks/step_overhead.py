"""Benchmark: the MPC step against the solver call inside it (the Python overhead around the solve).

For each backend (osqp, daqp, casadi) and problem, a fresh :class:`linear_mpc.LinearMPC` computes its first input
at the states of one closed loop (the same states, in the same order, for every backend: warm starts see a real
closed-loop sequence). Three passes per round, each on a fresh controller:

- ``control()``: ``mpc.control(x)`` timed per step (wall clock, what a closed loop pays);
- the solver call: the same steps with the backend's own solver call timed inside the step (``OSQP.solve()``,
  ``daqp.Model.solve()``, the CasADi ``conic`` function's call), by wrapping it for this pass only;
- ``solve()``: ``mpc.solve(x)`` and reading the whole result (``res.x``, ``res.cost``): the trajectory path.

Reported: the median step, the median solver call and their ratio, and the median ``solve()`` + read-out.

Problems: the OSQP documentation's quadcopter (12 states, 4 inputs) at N = 10 and N = 30 (closed loop toward
``x_ref = e_3`` from 0); a double integrator (2 states, 1 input, dt = 0.1, ``|u| <= 1``, ``|v| <= 2``) at N = 20
from (5, 0); a chain of 10 masses (20 states, 3 tension inputs between neighbours, springs k = 1, dt = 0.5,
``|p| <= 4``, ``|u| <= 0.5``) at N = 20 from a seeded random start. The double integrator and the chain get a
seeded input disturbance in their closed loop so that the bounds stay active.

``--against REV`` also runs the code of git revision ``REV`` (``linear_mpc`` and ``mpc_bridge`` exported with
``git archive`` into a temporary folder, no change to the checkout), rounds alternating between the two in child
processes, so the before/after ratios come from one run on the same machine state.

Run by hand (never in tests)::

    .venv/bin/python benchmarks/step_overhead.py [--steps 200] [--rounds 3] [--against REV] [--no-write]

The table goes to ``benchmarks/RESULTS.md`` (section ``step_overhead``) with the command.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if os.environ.get("STEP_OVERHEAD_CODE"):
    sys.path.insert(0, os.environ["STEP_OVERHEAD_CODE"])  # the code under test (an exported revision)
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

BACKENDS = ("osqp", "daqp", "casadi")
PROBLEMS = ("quadcopter N=10", "quadcopter N=30", "double integrator N=20", "chain of masses N=20")


def chain_of_masses(masses: int = 10, dt: float = 0.5) -> dict:
    """A chain of ``masses`` unit masses joined by unit springs (walls at both ends), 3 tension inputs.

    Parameters
    ----------
    masses : int, default 10
        Number of masses (the state is positions then velocities, ``2 * masses`` entries).
    dt : float, default 0.5
        ZOH sample time.

    Returns
    -------
    dict
        ``A, B, G, E, P, x_min, x_max, u_min, u_max`` for :class:`linear_mpc.LinearMPC`.
    """
    from linear_mpc import discretize

    k = masses
    Kspring = 2 * np.eye(k) - np.eye(k, k=1) - np.eye(k, k=-1)
    Ac = np.block([[np.zeros((k, k)), np.eye(k)], [-Kspring, np.zeros((k, k))]])
    Bf = np.zeros((k, 3))
    for j, a in enumerate((0, k // 2 - 1, k - 2)):  # tension between masses a and a + 1
        Bf[a, j], Bf[a + 1, j] = 1.0, -1.0
    Bc = np.vstack([np.zeros((k, 3)), Bf])
    A, B = discretize(Ac, Bc, dt)
    n = 2 * k
    return {"A": A, "B": B, "G": np.eye(n), "E": np.eye(3), "P": np.eye(n),
            "x_min": np.r_[np.full(k, -4.0), np.full(k, -np.inf)], "x_max": np.r_[np.full(k, 4.0), np.full(k, np.inf)],
            "u_min": np.full(3, -0.5), "u_max": np.full(3, 0.5)}


def problem(name: str) -> tuple[dict, int, np.ndarray, float]:
    """The benchmark problem ``name``: (LinearMPC keywords with A, B, ..., horizon, x0, disturbance scale).

    Parameters
    ----------
    name : str
        One of :data:`PROBLEMS`.

    Returns
    -------
    tuple
        ``(data, N, x0, w)``: ``data`` holds ``A, B, G, E, P, x_min, x_max, u_min, u_max`` (and ``x_ref``),
        ``w`` the standard deviation of the closed loop's input disturbance.
    """
    from linear_mpc.examples import quadcopter

    if name.startswith("quadcopter"):
        d = quadcopter()
        x0 = d.pop("x0")
        return d, int(name.split("N=")[1]), x0, 0.0
    if name.startswith("double integrator"):
        dt = 0.1
        d = {"A": np.array([[1.0, dt], [0.0, 1.0]]), "B": np.array([[0.5 * dt * dt], [dt]]), "G": np.eye(2),
             "E": np.array([[0.1]]), "P": np.eye(2), "x_min": np.array([-np.inf, -2.0]),
             "x_max": np.array([np.inf, 2.0]), "u_min": np.array([-1.0]), "u_max": np.array([1.0])}
        return d, 20, np.array([5.0, 0.0]), 0.3
    if name.startswith("chain of masses"):
        d = chain_of_masses()
        rng = np.random.default_rng(0)
        x0 = np.r_[rng.uniform(-2.0, 2.0, 10), np.zeros(10)]
        return d, 20, x0, 0.3
    raise ValueError(f"unknown problem {name!r}")


def make_mpc(name: str, solver: str, **extra: Any):
    """A fresh LinearMPC for problem ``name`` on ``solver`` (keywords override the problem's).

    Parameters
    ----------
    name : str
        One of :data:`PROBLEMS`.
    solver : str
        Backend.
    **extra
        More LinearMPC keywords.

    Returns
    -------
    linear_mpc.LinearMPC
    """
    import linear_mpc as L

    d, N, _, _ = problem(name)
    d = {**d, **extra}
    A, B, G, E, P = (d.pop(k) for k in ("A", "B", "G", "E", "P"))
    return L.LinearMPC((A, B), G, E, N, P, solver=solver, **d)


def closed_loop_states(name: str, steps: int) -> np.ndarray:
    """The states of one closed loop of problem ``name`` (DAQP controller, seeded input disturbance).

    Parameters
    ----------
    name : str
        One of :data:`PROBLEMS`.
    steps : int
        Number of states.

    Returns
    -------
    numpy.ndarray, shape (steps, n)
    """
    d, _, x0, w = problem(name)
    mpc = make_mpc(name, "daqp")
    rng = np.random.default_rng(1)
    x = x0.copy()
    xs = []
    for _ in range(steps):
        xs.append(x.copy())
        u = mpc.control(x)
        x = d["A"] @ x + d["B"] @ (u + w * rng.standard_normal(u.shape))
    return np.array(xs)


class _Timed:
    """Collects the durations of the wrapped calls."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def wrap(self, fn: Callable) -> Callable:
        times = self.times

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            times.append(time.perf_counter() - t0)
            return out

        return timed


class _DaqpShim:
    """Stands in for the ``daqp`` module inside a DAQP backend: its ``Model``s time their ``solve``."""

    def __init__(self, daqp: Any, timer: _Timed) -> None:
        self._daqp, self._timer = daqp, timer

    def Model(self):  # noqa: N802 (daqp's name)
        timer, inner = self._timer, self._daqp.Model()

        class TimedModel:
            settings = property(lambda _s: inner.settings, lambda _s, v: setattr(inner, "settings", v))
            setup = staticmethod(inner.setup)
            update = staticmethod(inner.update)
            solve = staticmethod(timer.wrap(inner.solve))

        return TimedModel()


def _instrument(mpc, timer: _Timed) -> Callable[[], None]:
    """Wrap the solver call of ``mpc``'s backend with ``timer``; returns the undo."""
    if mpc.solver == "osqp":
        import osqp

        orig = osqp.OSQP.solve
        osqp.OSQP.solve = timer.wrap(orig)

        def undo():
            osqp.OSQP.solve = orig
    elif mpc.solver == "daqp":
        be = mpc.backend
        orig = be._daqp
        be._daqp = _DaqpShim(orig, timer)
        be._model = None  # the first solve sets a (timed) model up

        def undo():
            be._daqp = orig
    else:
        import casadi

        orig = casadi.Function.__call__
        casadi.Function.__call__ = timer.wrap(orig)

        def undo():
            casadi.Function.__call__ = orig
    return undo


def one_round(name: str, solver: str, xs: np.ndarray) -> dict[str, list[float]]:
    """Time the three passes (control, the solver call inside control, solve + read-out) once each.

    Parameters
    ----------
    name : str
        Problem.
    solver : str
        Backend.
    xs : numpy.ndarray
        The closed-loop states.

    Returns
    -------
    dict
        ``{"control": [...], "solver": [...], "solve": [...]}`` per-step seconds, and ``"u0"`` (the first inputs).
    """
    perf = time.perf_counter
    mpc = make_mpc(name, solver)
    control = mpc.control
    t_ctrl, us = [], []
    for x in xs:
        t0 = perf()
        u = control(x)
        t_ctrl.append(perf() - t0)
        us.append(u)
    mpc = make_mpc(name, solver)
    timer = _Timed()
    undo = _instrument(mpc, timer)
    try:
        for x in xs:
            mpc.control(x)
    finally:
        undo()
    mpc = make_mpc(name, solver)
    solve = mpc.solve
    t_solve = []
    for x in xs:
        t0 = perf()
        r = solve(x)
        _ = r.x, r.cost, r.u
        t_solve.append(perf() - t0)
    return {"control": t_ctrl, "solver": timer.times, "solve": t_solve, "u0": np.array(us).tolist()}


def run(steps: int, rounds: int, only: str | None = None) -> dict:
    """All problems and backends for ``rounds`` rounds in this process.

    Parameters
    ----------
    steps : int
        Closed-loop steps per problem.
    rounds : int
        Rounds (each a fresh controller per pass).
    only : str, optional
        Run only the problems whose label contains this.

    Returns
    -------
    dict
        ``{problem: {backend: {"control": [...], "solver": [...], "solve": [...], "u0": [...]}}}``.
    """
    out: dict = {}
    for name in PROBLEMS:
        if only and only not in name:
            continue
        xs = closed_loop_states(name, steps)
        out[name] = {}
        for solver in BACKENDS:
            acc: dict[str, list] = {"control": [], "solver": [], "solve": []}
            for _ in range(rounds):
                r = one_round(name, solver, xs)
                for k in acc:
                    acc[k] += r[k]
                acc["u0"] = r["u0"]
            out[name][solver] = acc
    return out


def _child(code: str, steps: int, only: str | None) -> dict:
    """One round of :func:`run` in a child process on the code at ``code`` (a folder on ``sys.path``)."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as fh:
        path = fh.name
    env = {**os.environ, "STEP_OVERHEAD_CODE": code, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__, "--child", path, "--steps", str(steps), "--rounds", "1"]
    if only:
        cmd += ["--only", only]
    subprocess.run(cmd, check=True, env=env)
    with open(path) as fh:
        data = json.load(fh)
    os.unlink(path)
    return data


def _merge(into: dict, new: dict) -> None:
    for name, per in new.items():
        for solver, r in per.items():
            slot = into.setdefault(name, {}).setdefault(solver, {"control": [], "solver": [], "solve": []})
            for k in ("control", "solver", "solve"):
                slot[k] += r[k]
            slot["u0"] = r["u0"]


def table(now: dict, before: dict | None, rev: str | None) -> list[str]:
    """The markdown rows of the results (medians in microseconds).

    Parameters
    ----------
    now : dict
        Results of the current code (:func:`run`'s layout).
    before : dict or None
        Results of the revision ``rev``, or None.
    rev : str or None
        The revision's name.

    Returns
    -------
    list of str
    """
    head = ("| problem | backend | control() µs | solver call µs | control / solver | overhead µs (control - solver) "
            "| solve() + read µs |")
    rule = "|---|---|---:|---:|---:|---:|---:|"
    if before is not None:
        head += (f" control() at {rev} µs | solver call at {rev} µs | control / solver at {rev} |"
                 f" overhead at {rev} µs | solve() + read at {rev} µs | max abs(u0 now - u0 then) |")
        rule += "---:|---:|---:|---:|---:|---:|"
    lines = [head, rule]
    for name, per in now.items():
        for solver, r in per.items():
            c, s, v = (float(np.median(r[k])) * 1e6 for k in ("control", "solver", "solve"))
            row = f"| {name} | {solver} | {c:.1f} | {s:.1f} | {c / s:.2f} | {c - s:.1f} | {v:.1f} |"
            if before is not None:
                b = before[name][solver]
                cb, sb, vb = (float(np.median(b[k])) * 1e6 for k in ("control", "solver", "solve"))
                du = float(np.abs(np.array(r["u0"]) - np.array(b["u0"])).max())
                row += f" {cb:.1f} | {sb:.1f} | {cb / sb:.2f} | {cb - sb:.1f} | {vb:.1f} | {du:.1e} |"
            lines.append(row)
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table and (unless ``--no-write``) write it to RESULTS.md.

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
    ap.add_argument("--steps", type=int, default=200, help="closed-loop steps per problem")
    ap.add_argument("--rounds", type=int, default=3, help="rounds (fresh controllers) per backend and problem")
    ap.add_argument("--against", default=None, help="also time the code of this git revision, rounds alternating")
    ap.add_argument("--only", default=None, help="only the problems whose label contains this (implies --no-write)")
    ap.add_argument("--no-write", action="store_true", help="print only; do not update RESULTS.md")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    if args.child:
        with open(args.child, "w") as fh:
            json.dump(run(args.steps, args.rounds, args.only), fh)
        return 0
    before = None
    if args.against:
        rev = subprocess.run(["git", "rev-parse", "--short", args.against], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
        with tempfile.TemporaryDirectory() as old:
            archive = subprocess.run(["git", "archive", rev, "linear_mpc", "mpc_bridge"], cwd=ROOT, check=True,
                                     capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", old], input=archive, check=True)
            now: dict = {}
            before = {}
            for _ in range(args.rounds):
                _merge(before, _child(old, args.steps, args.only))
                _merge(now, _child(str(ROOT), args.steps, args.only))
                print(f"round done ({time.strftime('%H:%M:%S')})", flush=True)
    else:
        rev = None
        now = run(args.steps, args.rounds, args.only)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    from benchmarks._results import machine_line, update_section

    cmd = " ".join([".venv/bin/python benchmarks/step_overhead.py", *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "## step_overhead: the MPC step against the solver call inside it",
        "",
        f"Command: `{cmd}` (HEAD {head}{', working tree' if _dirty() else ''})",
        f"Machine: {machine_line()}, one thread. Medians over {args.rounds} rounds x {args.steps} closed-loop "
        "steps, each pass on a fresh controller. `control()`: `mpc.control(x)`; solver call: the backend's own call "
        "inside that step (`OSQP.solve()`, `daqp.Model.solve()`, the CasADi conic function), timed in a separate "
        "pass; `solve() + read`: `mpc.solve(x)` and reading `res.x`, `res.cost`. Targets (issue 29): DAQP "
        "control / solver <= 3, OSQP <= 1.1 on the quadcopter N = 10.",
        "",
        *table(now, before, rev),
    ]
    md = "\n".join(lines)
    print(md)
    if not (args.no_write or args.only):
        update_section("step_overhead", md)
    return 0


def _dirty() -> bool:
    out = subprocess.run(["git", "status", "--porcelain", "linear_mpc"], cwd=ROOT, capture_output=True, text=True)
    return bool(out.stdout.strip())


if __name__ == "__main__":
    raise SystemExit(main())
