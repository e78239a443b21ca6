"""Benchmark: the MPC step against the solver call inside it (the Python overhead around the solve).

For each backend (osqp, daqp, casadi) and problem, a fresh :class:`linear_mpc.LinearMPC` computes its first input
at the states of one closed loop (the same states, in the same order, for every backend: warm starts see a real
closed-loop sequence). Three passes per round, each on a fresh controller:

- ``control()``: ``mpc.control(x)`` timed per step (wall clock, what a closed loop pays);
- the solver call: the same steps with the backend's own solver call timed inside the step (``OSQP.solve()``,
  ``daqp.Model.solve()``, the CasADi ``conic`` function's evaluation: its ``FunctionBuffer`` call, or at
  revisions before the buffer its ``Function.__call__``), by wrapping it for this pass only;
- ``solve()``: ``mpc.solve(x)`` and reading the whole result (``res.x``, ``res.cost``): the trajectory path.

Reported: the median step, the median solver call and their ratio, and the median ``solve()`` + read-out.

Problems: the OSQP documentation's quadcopter (12 states, 4 inputs) at N = 10 and N = 30 (closed loop toward
``x_ref = e_3`` from 0); a double integrator (2 states, 1 input, dt = 0.1, ``|u| <= 1``, ``|v| <= 2``) at N = 20
from (5, 0); a chain of 10 masses (20 states, 3 tension inputs between neighbours, springs k = 1, dt = 0.5,
``|p| <= 4``, ``|u| <= 0.5``) at N = 20 from a seeded random start. The double integrator and the chain get a
seeded input disturbance in their closed loop so that the bounds stay active.

``--against REV`` also runs the code of git revision ``REV`` (checked out with ``git worktree add --detach`` into a
temporary folder, removed afterwards; no change to the checkout), rounds alternating between the two in child
processes (ABBA order: old-new, new-old, ...), so the before/after ratios come from one run on the same machine
state. Per round, each pass's median now / then is a paired ratio; the table gives the median of those ratios
over the rounds and their range (min-max), and the number of rounds in which the new code was slower.

Run by hand (never in tests)::

    .venv/bin/python benchmarks/step_overhead.py [--steps 200] [--rounds 3] [--against REV] [--backends osqp,casadi]
        [--no-write]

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

#: The clock of every timing: wall time (``--clock wall``, default: what a closed loop pays) or this process's CPU
#: time (``--clock cpu``, ``time.process_time``: on a machine shared with other work, the time the code itself
#: ran, not the time it waited for a core).
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = [time.perf_counter]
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

        clock = _clock[0]

        def timed(*args, **kwargs):
            t0 = clock()
            out = fn(*args, **kwargs)
            times.append(clock() - t0)
            return out

        timed.__wrapped__ = fn
        return timed


class _DaqpShim:
    """Stands in for the ``daqp`` module inside a DAQP backend: its ``Model``s time their ``solve`` (and their
    ``update`` when ``update_timer`` is given); ``raw`` is the last model itself."""

    def __init__(self, daqp: Any, timer: _Timed, update_timer: _Timed | None = None) -> None:
        self._daqp, self._timer, self._update_timer = daqp, timer, update_timer
        self.raw: Any = None

    def Model(self):  # noqa: N802 (daqp's name)
        timer, inner = self._timer, self._daqp.Model()
        self.raw = inner
        up = inner.update if self._update_timer is None else self._update_timer.wrap(inner.update)

        class TimedModel:
            settings = property(lambda _s: inner.settings, lambda _s, v: setattr(inner, "settings", v))
            setup = staticmethod(inner.setup)
            update = staticmethod(up)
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
    elif getattr(mpc.backend, "_eval", None) is not None:  # the conic function evaluated through its buffer
        be = mpc.backend
        build = be._build

        def timed_build():
            build()
            be._eval = timer.wrap(be._eval)

        be._eval = timer.wrap(be._eval)
        be._build = timed_build  # (a rebuild makes a new buffer)

        def undo():
            del be._build
            be._eval = getattr(be._eval, "__wrapped__", be._eval)
    else:  # revisions that call the function with a dict of arguments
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
    perf = _clock[0]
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


def breakdown(name: str, steps: int, rounds: int) -> list[str]:
    """Where a DAQP and an OSQP ``control()`` step goes on problem ``name``: markdown rows (medians, µs).

    Timed inside the closed-loop step (the binding calls wrapped, as for the solver-call pass): DAQP's
    ``Model.update`` and ``Model.solve``, OSQP's vector update (the extension's ``update_data_vec``) and
    ``OSQP.solve()``; the rest of the step is this package's Python. The floor of each binding: the same call with
    nothing to do (``Model.update()`` without arrays; ``update_data_vec`` without vectors), in a loop of its own.

    Parameters
    ----------
    name : str
        Problem.
    steps, rounds : int
        Closed-loop steps and rounds (a fresh controller each).

    Returns
    -------
    list of str
    """
    perf = _clock[0]
    xs = closed_loop_states(name, steps)
    empty = []
    for _ in range(1000):  # the clock's own cost inside an interval (4 µs for the CPU clock on this VM), subtracted
        t0 = perf()
        empty.append(perf() - t0)
    zero = float(np.median(empty)) * 1e6
    rows = ["| backend | piece | median µs |", "|---|---|---:|"]
    for solver in ("daqp", "osqp"):
        step, calls = [], {"update": _Timed(), "solve": _Timed()}
        floor, rest, upd, sol, plain = [], [], [], [], []
        for _ in range(rounds):
            mpc = make_mpc(name, solver)  # the step without instrumentation (the wrappers cost a few µs)
            for x in xs:
                t0 = perf()
                mpc.control(x)
                plain.append(perf() - t0)
            mpc = make_mpc(name, solver)
            be = mpc.backend
            if solver == "daqp":
                shim = be._daqp = _DaqpShim(be._daqp, calls["solve"], calls["update"])
            else:
                mpc.control(xs[0])  # set up (the first solve sets OSQP up on its data)
                be._update_vec = calls["update"].wrap(be._update_vec)
                be.prob.solve = calls["solve"].wrap(be.prob.solve)
            tu, ts = calls["update"].times, calls["solve"].times
            for x in xs:
                iu, js = len(tu), len(ts)
                t0 = perf()
                mpc.control(x)
                step.append(perf() - t0)
                upd.append(sum(tu[iu:]))  # this step's calls (a cold step sets up instead of updating)
                sol.append(sum(ts[js:]))
                rest.append(step[-1] - upd[-1] - sol[-1])
            if solver == "daqp":
                empty = shim.raw.update
            else:
                raw_update = be.prob._solver.update_data_vec

                def empty(f=raw_update):
                    return f(q=None, l=None, u=None)
            for _ in xs:
                t0 = perf()
                empty()
                floor.append(perf() - t0)
        c, u, v, p = (float(np.median(a)) * 1e6 - zero for a in (step, upd, sol, plain))
        r = float(np.median(rest)) * 1e6 + zero  # step - update - solve: three intervals
        names = (("`Model.update`", "`Model.solve`", "`Model.update()` with nothing to update") if solver == "daqp"
                 else ("`update_data_vec(l, u)`", "`OSQP.solve()`", "`update_data_vec()` with nothing to update"))
        rows += [f"| {solver} | `control()`, no instrumentation | {p:.1f} |",
                 f"| {solver} | `control()` with the two calls timed inside | {c:.1f} |",
                 f"| {solver} | {names[0]} | {u:.1f} |", f"| {solver} | {names[1]} | {v:.1f} |",
                 f"| {solver} | rest, per instrumented step (step - update - solve) | {r:.1f} |",
                 f"| {solver} | rest without the instrumentation (plain step - update - solve) | {p - u - v:.1f} |",
                 f"| {solver} | binding floor: {names[2]} | {float(np.median(floor)) * 1e6 - zero:.2f} |",
                 f"| {solver} | plain step / solve; plain step / (update + solve) | {p / v:.2f}; {p / (u + v):.2f} |"]
    rows.append(f"| | (the clock's own {zero:.2f} µs per interval subtracted) | |")
    return rows


def run(steps: int, rounds: int, only: str | None = None, backends: tuple[str, ...] = BACKENDS) -> dict:
    """All problems and backends for ``rounds`` rounds in this process.

    Parameters
    ----------
    steps : int
        Closed-loop steps per problem.
    rounds : int
        Rounds (each a fresh controller per pass).
    only : str, optional
        Run only the problems whose label contains this.
    backends : tuple of str, default all
        The backends to time.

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
        for solver in backends:
            acc: dict[str, list] = {"control": [], "solver": [], "solve": []}
            for _ in range(rounds):
                r = one_round(name, solver, xs)
                for k in acc:
                    acc[k] += r[k]
                acc["u0"] = r["u0"]
            out[name][solver] = acc
    return out


def _child(code: str, steps: int, only: str | None, backends: str, clock: str = "wall") -> dict:
    """One round of :func:`run` in a child process on the code at ``code`` (a folder on ``sys.path``)."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as fh:
        path = fh.name
    env = {**os.environ, "STEP_OVERHEAD_CODE": code, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__, "--child", path, "--steps", str(steps), "--rounds", "1", "--backends", backends,
           "--clock", clock]
    if only:
        cmd += ["--only", only]
    subprocess.run(cmd, check=True, env=env)
    with open(path) as fh:
        data = json.load(fh)
    os.unlink(path)
    return data


def _medians(data: dict) -> dict:
    """``{problem: {backend: {pass: median seconds}}}`` of one round."""
    return {name: {solver: {k: float(np.median(r[k])) for k in ("control", "solver", "solve")}
                   for solver, r in per.items()} for name, per in data.items()}


def _merge(into: dict, new: dict) -> None:
    for name, per in new.items():
        for solver, r in per.items():
            slot = into.setdefault(name, {}).setdefault(solver, {"control": [], "solver": [], "solve": []})
            for k in ("control", "solver", "solve"):
                slot[k] += r[k]
            slot["u0"] = r["u0"]


def paired_ratios(now_rounds: list[dict], then_rounds: list[dict]) -> dict:
    """Per problem, backend and pass: the per-round ratios now / then of the medians (:func:`_medians` layout).

    Parameters
    ----------
    now_rounds, then_rounds : list of dict
        One :func:`_medians` dict per round, in the same order.

    Returns
    -------
    dict
        ``{problem: {backend: {pass: numpy.ndarray of ratios}}}``.
    """
    out: dict = {}
    for name, per in now_rounds[0].items():
        for solver in per:
            out.setdefault(name, {})[solver] = {
                k: np.array([a[name][solver][k] / b[name][solver][k] for a, b in zip(now_rounds, then_rounds,
                                                                                      strict=True)])
                for k in ("control", "solver", "solve")}
    return out


def _ratio_cell(r: np.ndarray) -> str:
    return f"{np.median(r):.2f} [{r.min():.2f}, {r.max():.2f}] ({int((r > 1).sum())}/{len(r)})"


def table(now: dict, before: dict | None, rev: str | None, ratios: dict | None = None) -> list[str]:
    """The markdown rows of the results (medians in microseconds).

    Parameters
    ----------
    now : dict
        Results of the current code (:func:`run`'s layout).
    before : dict or None
        Results of the revision ``rev``, or None.
    rev : str or None
        The revision's name.
    ratios : dict, optional
        :func:`paired_ratios` (the before/after columns per round) when ``before`` is given.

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
        if ratios is not None:
            head += (" control() now / then, per round: median [min, max] (rounds slower) |"
                     " solver call now / then | solve() + read now / then |")
            rule += "---:|---:|---:|"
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
                if ratios is not None:
                    rr = ratios[name][solver]
                    row += f" {_ratio_cell(rr['control'])} | {_ratio_cell(rr['solver'])} | {_ratio_cell(rr['solve'])} |"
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
    ap.add_argument("--backends", default=",".join(BACKENDS), help="comma-separated backends (default all)")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="wall", help="wall time or this process's CPU time")
    ap.add_argument("--breakdown", default=None, help="print where a DAQP and an OSQP step go on this problem")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    _clock[0] = CLOCKS[args.clock]
    backends = tuple(b for b in args.backends.split(",") if b)
    bad = sorted(set(backends) - set(BACKENDS))
    if bad or not backends:
        ap.error(f"--backends takes a comma-separated subset of {list(BACKENDS)}, got {args.backends!r}")
    if args.breakdown:
        print("\n".join(breakdown(args.breakdown, args.steps, args.rounds)))
        return 0
    if args.child:
        with open(args.child, "w") as fh:
            json.dump(run(args.steps, args.rounds, args.only, backends), fh)
        return 0
    before = ratios = None
    if args.against:
        rev = subprocess.run(["git", "rev-parse", "--short", args.against], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
        with tempfile.TemporaryDirectory() as tmp:
            old = os.path.join(tmp, "old")
            subprocess.run(["git", "worktree", "add", "--detach", old, rev], cwd=ROOT, check=True,
                           capture_output=True)
            try:
                now: dict = {}
                before = {}
                now_rounds: list[dict] = []
                then_rounds: list[dict] = []
                for i in range(args.rounds):
                    order = [(old, before, then_rounds), (str(ROOT), now, now_rounds)]
                    for code, acc, meds in order if i % 2 == 0 else order[::-1]:  # ABBA: drift cancels
                        data = _child(code, args.steps, args.only, ",".join(backends), args.clock)
                        _merge(acc, data)
                        meds.append(_medians(data))
                    print(f"round {i + 1}/{args.rounds} done ({time.strftime('%H:%M:%S')})", flush=True)
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", old], cwd=ROOT, capture_output=True)
            ratios = paired_ratios(now_rounds, then_rounds)
    else:
        rev = None
        now = run(args.steps, args.rounds, args.only, backends)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    from benchmarks._results import machine_line, update_section

    cmd = " ".join([".venv/bin/python benchmarks/step_overhead.py", *(argv if argv is not None else sys.argv[1:])])
    lines = [
        "## step_overhead: the MPC step against the solver call inside it",
        "",
        f"Command: `{cmd}` (HEAD {head}{', working tree' if _dirty() else ''})",
        f"Machine: {machine_line()}, one thread; clock: {args.clock} time. Medians over {args.rounds} rounds x "
        f"{args.steps} closed-loop steps, each pass on a fresh controller. `control()`: `mpc.control(x)`; solver "
        "call: the backend's own call inside that step (`OSQP.solve()`, `daqp.Model.solve()`, the CasADi conic "
        "function), timed in a separate pass; `solve() + read`: `mpc.solve(x)` and reading `res.x`, `res.cost`. "
        "Targets (issue 29): DAQP control / solver <= 3, OSQP <= 1.1 on the quadcopter N = 10.",
        "",
        *table(now, before, rev, ratios),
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
