"""Planning time per control step: the sampling planner (equ8) against LinearMPC (equ6) on one LQ problem.

Both control ``mpc_bridge/LinearQuadratic-v0`` in closed loop with the same model, weights, input bounds and
DARE terminal weight: ``LinearMPC(P="dare")`` on OSQP and DAQP, and ``LearnedMPC`` with the true model, reward
``-(s'Gs + a'Ea)`` and terminal value ``-s'Ps`` (CEM and MPPI, several sample budgets). Reported per
controller: median and 90th-percentile wall time of one ``act`` call, the ratio to DAQP's median, the largest
first-action error against DAQP at the same states (``|a - a_mpc|_inf / max(1, |a_mpc|_inf)``) and the
closed-loop return relative to DAQP's.

Also (written to the same section): the accuracy sweep over the planner's settings on the LQ checks of
``tests/test_planner_lq.py`` (N = 1..10, double integrator and two masses; the evidence behind the defaults),
CEM alone given the default's CPU time, and a Pendulum-v1 swing-up with the exact model (default, CEM alone,
CEM alone at the default's CPU time).

Run::

    .venv/bin/python benchmarks/planner_timing.py                 # writes the "planner_timing" section
    .venv/bin/python benchmarks/planner_timing.py --sweep-only    # the sweep and Pendulum only, prints only
    .venv/bin/python benchmarks/planner_timing.py --quick         # a smoke run, prints only
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import machine_line, update_section  # noqa: E402

import mpc_bridge  # noqa: E402,F401  (registers the env)
from learned_mpc.planner import LearnedMPC  # noqa: E402
from linear_mpc import LinearMPC  # noqa: E402
from mpc_bridge.dynamics import pendulum

PROBLEMS = {
    # name: (A, B, G, E, u_bound, noise_std)
    "double integrator (n=2, m=1)": (
        np.array([[1.0, 0.1], [0.0, 1.0]]),
        np.array([[0.005], [0.1]]),
        np.eye(2),
        np.array([[0.1]]),
        2.0,
        1.0,
    ),
    "two masses (n=4, m=2)": (
        np.array([[1.0, 0.1, 0.0, 0.0], [-0.1, 0.98, 0.1, 0.0], [0.0, 0.0, 1.0, 0.1], [0.1, 0.0, -0.1, 0.98]]),
        np.array([[0.005, 0.0], [0.1, 0.0], [0.0, 0.005], [0.0, 0.1]]),
        np.eye(4),
        0.1 * np.eye(2),
        2.0,
        1.0,
    ),
}

PLANNERS = {
    "CEM 128x4 + L-BFGS 15 float32 (default)": dict(),
    "CEM 256x6 float32 (old default)": dict(method="cem", samples=256, elites=32, iterations=6, keep_elites=False,
                                            grad_steps=0),
    "CEM 512x30 float64 (old LQ-exact)": dict(method="cem", samples=512, elites=32, iterations=30, momentum=0.3,
                                              dtype="float64", keep_elites=False, grad_steps=0),
    "MPPI 256x6 float32": dict(method="mppi", samples=256, iterations=6, temperature=0.01, noise_std=0.3,
                               grad_steps=0),
}

# The accuracy sweep (``--sweep``): the LQ checks of tests/test_planner_lq.py, N = 1..10, input bound 10 (not
# active from the test states), first action against LinearMPC(P="dare") after a reset (no shifted plan).
SWEEP_SYSTEMS = ("double integrator (n=2, m=1)", "two masses (n=4, m=2)")
SWEEP_BOUND = 10.0
SWEEP_CONFIGS = {
    "CEM 256x32x6 (old default)": dict(samples=256, elites=32, iterations=6, keep_elites=False, grad_steps=0),
    "CEM 256x32x15": dict(samples=256, elites=32, iterations=15, keep_elites=False, grad_steps=0),
    **{f"CEM {s}x16x{i}" + (f" + L-BFGS {g}" if g else ""): dict(samples=s, elites=16, iterations=i, grad_steps=g)
       for s in (64, 128, 256) for i in (2, 4, 8) for g in (0, 10, 15)},
    "CEM 128x16x30": dict(samples=128, elites=16, iterations=30, grad_steps=0),
    "CEM 128x16x4 + Adam 15": dict(samples=128, elites=16, iterations=4, grad_steps=15, grad_method="adam"),
    "CEM 128x16x4 + Adam 50": dict(samples=128, elites=16, iterations=4, grad_steps=50, grad_method="adam"),
}
DEFAULT_CONFIG = "CEM 128x16x4 + L-BFGS 15"


def lq_callables(problem, dtype):
    """Batched torch ``(dynamics, reward, terminal_value)`` of an LQ problem with the matrices converted once.

    ``LQProblem.torch_model`` converts its matrices on every call (about a third of the planner's time on
    these small problems), so the benchmark gives the planner pre-converted ones.
    """
    At, Bt, Gt, Et, Pt = (torch.as_tensor(M, dtype=dtype) for M in (problem.A, problem.B, problem.G, problem.E,
                                                                     problem.P))

    def dynamics(s, a):
        return s @ At.T + a @ Bt.T

    def reward(s, a):
        return -((s @ Gt) * s).sum(1) - ((a @ Et) * a).sum(1)

    def value(s):
        return -((s @ Pt) * s).sum(1)

    return dynamics, reward, value


def run_loop(env, ctrl, reference, x0s, steps):
    """Closed loop from each initial state; returns (wall times, CPU times, max action error, total return)."""
    times, cpu, errs, total = [], [], [], 0.0
    for i, x0 in enumerate(x0s):
        obs, _ = env.reset(seed=i, options={"state": x0})
        ctrl.reset(seed=i)
        for _ in range(steps):
            t0, c0 = time.perf_counter(), time.thread_time()
            a = ctrl.act(obs)
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            if reference is not None:
                ref = reference.control(obs)
                errs.append(np.max(np.abs(a - ref)) / max(1.0, np.max(np.abs(ref))))
            obs, r, terminated, truncated, _ = env.step(a)
            total += r
            if terminated or truncated:
                break
    return np.array(times), np.array(cpu), (max(errs) if errs else 0.0), total


def _lq_terminal_q(problem, dtype):
    """SPEC 4's terminal critic ``Q(s, a) = -(s'Gs + a'Ea + (As+Ba)'P(As+Ba))`` and the LQR policy ``-Ks``."""
    dyn, rew, value = lq_callables(problem, dtype)
    Kt = torch.as_tensor(problem.gain(), dtype=dtype)

    def q(s, a):
        return rew(s, a) + value(dyn(s, a))

    def pi(s):
        return -s @ Kt.T

    return dyn, rew, q, pi


def sweep_case(cfg, problem, horizon, states, reference, seed):
    """First-action errors and per-act CPU / wall ms of one planner configuration on one LQ case."""
    dyn, rew, q, pi = _lq_terminal_q(problem, torch.float32)
    space = gym.spaces.Box(-SWEEP_BOUND, SWEEP_BOUND, (problem.m,), np.float32)
    planner = LearnedMPC(dyn, rew, q, horizon, space, terminal_policy=pi, seed=seed, **cfg)
    errs, cpu, wall = [], [], []
    for x, ref in zip(states, reference):
        planner.reset()
        a = planner.act(x)
        cpu.append(planner.cpu_times[-1])
        wall.append(planner.solve_times[-1])
        errs.append(float(np.max(np.abs(a - ref)) / max(1.0, np.max(np.abs(ref)))))
    return errs, cpu, wall


def run_sweep(n_states):
    """The LQ accuracy sweep: every SWEEP_CONFIGS entry, plus CEM alone given the default's CPU time per case."""
    cases = []
    for pname in SWEEP_SYSTEMS:
        A, B, G, E = PROBLEMS[pname][:4]
        env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E, u_min=-SWEEP_BOUND, u_max=SWEEP_BOUND)
        problem = env.unwrapped.problem
        for N in range(1, 11):
            states = np.random.default_rng(100 + N).uniform(-1.0, 1.0, (n_states, A.shape[0]))
            mpc = LinearMPC((A, B), G, E, N, P="dare", u_min=-SWEEP_BOUND, u_max=SWEEP_BOUND, solver="daqp")
            reference = [mpc.control(x) for x in states]
            cases.append((pname, N, problem, states, reference))
    table = {}
    for name, cfg in SWEEP_CONFIGS.items():
        table[name] = {(p, N): sweep_case(cfg, prob, N, xs, ref, seed=N) for p, N, prob, xs, ref in cases}
        print(f"{name:32s} " + _sweep_line(table[name]), flush=True)
    # CEM alone at the default's time: per case, iterations = 4 x (default CPU time / CEM 128x16x4 CPU time)
    matched = {}
    for p, N, prob, xs, ref in cases:
        t_default = np.median(table[DEFAULT_CONFIG][(p, N)][1])
        t_cem = np.median(table["CEM 128x16x4"][(p, N)][1])
        iters = max(4, int(round(4 * t_default / t_cem)))
        matched[(p, N)] = sweep_case(dict(samples=128, elites=16, iterations=iters, grad_steps=0), prob, N, xs, ref,
                                     seed=N) + (iters,)
    table["CEM 128x16 alone, the default's CPU time"] = {k: v[:3] for k, v in matched.items()}
    print(f"{'CEM alone at equal time':32s} " + _sweep_line(table["CEM 128x16 alone, the default's CPU time"])
          + "  iterations " + " ".join(str(v[3]) for v in matched.values()), flush=True)
    return table, matched


def _sweep_stats(cases):
    errs = np.concatenate([v[0] for v in cases.values()])
    cpu = np.concatenate([v[1] for v in cases.values()])
    wall = np.concatenate([v[2] for v in cases.values()])
    n10 = [v for (p, N), v in cases.items() if N == 10]
    worst_by_sys = {p: max(max(v[0]) for (q, N), v in cases.items() if q == p) for p in SWEEP_SYSTEMS}
    return dict(worst=errs.max(), median=np.median(errs), within=np.mean(errs <= 0.01), cpu=np.median(cpu) * 1e3,
                wall=np.median(wall) * 1e3, cpu10=np.median(np.concatenate([v[1] for v in n10])) * 1e3,
                worst_di=worst_by_sys[SWEEP_SYSTEMS[0]], worst_tm=worst_by_sys[SWEEP_SYSTEMS[1]])


def _sweep_line(cases):
    st = _sweep_stats(cases)
    return (f"worst err {st['worst']:.1e} (n=2 {st['worst_di']:.1e}, n=4 {st['worst_tm']:.1e}) "
            f"median {st['median']:.1e} within 1% {st['within']:.0%}  CPU ms/act median {st['cpu']:.2f} "
            f"(N=10: {st['cpu10']:.2f})")


def pendulum_step(s, a):
    """Pendulum-v1's exact step on observations ``(cos th, sin th, th_dot)``, batched torch: ``(s', r)``
    (the known model of :mod:`mpc_bridge.dynamics.pendulum`)."""
    return pendulum.step_obs(s, a), pendulum.reward_obs(s, a)


def run_pendulum(episodes, horizon=20):
    """Pendulum-v1 swing-up with the exact model: default vs CEM alone, and CEM alone at the default's time."""
    from mpc_bridge.evaluation import evaluate

    def zero(s):
        return torch.zeros(s.shape[0], dtype=s.dtype)

    space = gym.make("Pendulum-v1").action_space
    rows = {}

    def one(label, **kw):
        planner = LearnedMPC(pendulum_step, None, zero, horizon, space, seed=0, **kw)
        res = evaluate(planner, "Pendulum-v1", episodes, 0, label=label).summary()
        rows[label] = (res["return_mean"], res["return_std"], 1e3 * float(np.median(planner.cpu_times)),
                       1e3 * float(np.median(planner.solve_times)))
        print(f"pendulum {label:40s} return {rows[label][0]:8.1f} +- {rows[label][1]:6.1f}  CPU ms/act "
              f"{rows[label][2]:.2f}", flush=True)

    one("CEM 128x16x4 + L-BFGS 15 (default)")
    one("CEM 128x16x4", grad_steps=0)
    iters = max(4, int(round(4 * rows["CEM 128x16x4 + L-BFGS 15 (default)"][2] / rows["CEM 128x16x4"][2])))
    one(f"CEM 128x16x{iters} (the default's CPU time)", iterations=iters, grad_steps=0)
    return rows


def main(argv=None) -> int:
    """Run the benchmark; write its section of ``benchmarks/RESULTS.md`` unless ``--quick``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=40, help="closed-loop steps per initial state")
    parser.add_argument("--starts", type=int, default=3, help="initial states per problem")
    parser.add_argument("--horizons", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--quick", action="store_true", help="a few steps, print only")
    parser.add_argument("--sweep-only", action="store_true",
                        help="only the accuracy sweep and the Pendulum comparison, print only")
    parser.add_argument("--sweep-states", type=int, default=5, help="states per (system, N) in the sweep")
    parser.add_argument("--pendulum-episodes", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.sweep_only:
        run_sweep(args.sweep_states)
        run_pendulum(args.pendulum_episodes)
        return 0
    if args.quick:
        args.steps, args.starts, args.horizons = 5, 1, [5]

    rows = []
    for pname, (A, B, G, E, ub, std) in PROBLEMS.items():
        env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E, u_min=-ub, u_max=ub,
                       max_steps=args.steps)
        problem = env.unwrapped.problem
        fns = {d: lq_callables(problem, getattr(torch, d)) for d in ("float32", "float64")}
        x0s = np.random.default_rng(0).uniform(-1.0, 1.0, (args.starts, A.shape[0]))
        for N in args.horizons:
            daqp = LinearMPC((A, B), G, E, N, P="dare", u_min=-ub, u_max=ub, solver="daqp")
            ref_mpc = LinearMPC((A, B), G, E, N, P="dare", u_min=-ub, u_max=ub, solver="daqp")
            ctrls = {
                "LinearMPC daqp": daqp,
                "LinearMPC osqp": LinearMPC((A, B), G, E, N, P="dare", u_min=-ub, u_max=ub, solver="osqp"),
            }
            for name, kw in PLANNERS.items():
                kw = {"noise_std": std, **kw}
                dyn, rew, value = fns[kw.get("dtype", "float32")]
                ctrls[f"LearnedMPC {name}"] = LearnedMPC(dyn, rew, value, N, env.action_space, seed=0, **kw)
            base_t, base_ret = None, None
            for cname, ctrl in ctrls.items():
                ref = None if cname == "LinearMPC daqp" else ref_mpc
                times, cpu, err, ret = run_loop(env, ctrl, ref, x0s, args.steps)
                med, p90, cmed = np.median(times), np.quantile(times, 0.9), np.median(cpu)
                if base_t is None:
                    base_t, base_c, base_ret = med, cmed, ret
                rows.append((pname, N, cname, med * 1e3, p90 * 1e3, cmed * 1e3, cmed / base_c, err, ret / base_ret))
                print(f"{pname:30s} N={N:3d} {cname:45s} median {med * 1e3:8.3f} ms  p90 {p90 * 1e3:8.3f} ms  "
                      f"cpu {cmed * 1e3:8.3f} ms  x{cmed / base_c:8.1f}  err {err:.1e}  "
                      f"return/daqp {ret / base_ret:.5f}", flush=True)
        env.close()

    if args.quick:
        return 0
    cmd = ".venv/bin/python benchmarks/planner_timing.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "## planner_timing: LearnedMPC (equ8, sampling) vs LinearMPC (equ6, QP) per control step",
        "",
        f"Command: `{cmd.strip()}`. Machine: {machine_line()}, one torch thread; load average at the end "
        f"{os.getloadavg()[0]:.1f} (the machine is shared: compare ratios within this table).",
        "",
        f"Closed loop on `mpc_bridge/LinearQuadratic-v0`, |u| <= bound, DARE terminal weight, {args.starts} "
        f"initial states x {args.steps} steps per row. The planner uses the true model, reward and terminal "
        "value `-s'Ps`. Time: wall and CPU (thread) time of one `act` call; `x daqp`: median CPU time over "
        "DAQP's. `err`: largest "
        "first-action error against DAQP at the same states, `|a - a_mpc|_inf / max(1, |a_mpc|_inf)`. "
        "`return`: closed-loop return over DAQP's (1 = equal, > 1 = worse, returns are negative).",
        "",
        "| problem | N | controller | wall median ms | wall p90 ms | CPU median ms | x daqp (CPU) | err "
        "| return / daqp |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p, N, c, med, p90, cmed, ratio, err, rr in rows:
        lines.append(f"| {p} | {N} | {c} | {med:.3f} | {p90:.3f} | {cmed:.3f} | {ratio:.1f} | {err:.1e} | {rr:.5f} |")

    table, matched = run_sweep(args.sweep_states)
    pend = run_pendulum(args.pendulum_episodes)
    lines += [
        "",
        "### Accuracy of the planner's settings on the LQ checks (how the defaults were chosen)",
        "",
        f"The checks of `tests/test_planner_lq.py`: double integrator and two masses, N = 1..10, {args.sweep_states} "
        "states per (system, N) from U(-1, 1)^n, |u| <= 10 (inactive), true model and reward, SPEC 4's terminal "
        "critic `Q*(s, a)` at the LQR policy, float32, first action after a reset (no shifted plan) against "
        "`LinearMPC(P=\"dare\")` (DAQP). Error `|a - a_mpc|_inf / max(1, |a_mpc|_inf)`. Config `CEM SxExI + "
        "L-BFGS G`: S samples, E elites, I iterations, then G L-BFGS iterations on the action sequence. CPU ms: "
        "the planner's thread time per `act`, median over all cases and over the N = 10 cases.",
        "",
        "| config | worst err n=2 | worst err n=4 | median err | within 1% | CPU ms/act | CPU ms/act N=10 |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, cases in table.items():
        st = _sweep_stats(cases)
        mark = " **(default)**" if name == DEFAULT_CONFIG else ""
        lines.append(f"| {name}{mark} | {st['worst_di']:.1e} | {st['worst_tm']:.1e} | {st['median']:.1e} | "
                     f"{st['within']:.0%} | {st['cpu']:.2f} | {st['cpu10']:.2f} |")
    iters = [v[3] for v in matched.values()]
    st_def = _sweep_stats(table[DEFAULT_CONFIG])
    st_eq = _sweep_stats(table["CEM 128x16 alone, the default's CPU time"])
    st_30 = _sweep_stats(table["CEM 128x16x30"])
    lines += [
        "",
        "Equal wall time: the last row gives CEM alone (128x16) as many iterations as the default's measured CPU "
        f"time per case affords ({min(iters)} to {max(iters)} iterations instead of 4 + L-BFGS); its realised median "
        f"was {st_eq['cpu']:.2f} ms against the default's {st_def['cpu']:.2f} ms (timings on a loaded machine), so "
        f"`CEM 128x16x30` ({st_30['cpu']:.2f} ms) is the other equal-time point. Worst errors of sampling alone at "
        f"about the default's cost: {max(st_eq['worst'], 0):.1e} and {st_30['worst']:.1e}, against "
        f"{st_def['worst']:.1e} for the default.",
        "",
        f"Pendulum-v1 swing-up with the exact model, N = 20, no terminal value, {args.pendulum_episodes} episodes "
        "(evaluation seed 0), mean ± std of the return:",
        "",
        "| planner | return | CPU ms/act | wall ms/act |",
        "|---|---|---|---|",
    ]
    for label, (mean, std_, cms, wms) in pend.items():
        lines.append(f"| {label} | {mean:.1f} ± {std_:.1f} | {cms:.2f} | {wms:.2f} |")
    (d_mean, _, d_cpu, _), (c_mean, _, c_cpu, _) = list(pend.values())[:2]
    lines += [
        "",
        f"Here the refinement moves the mean return by {d_mean - c_mean:+.1f} (well inside the spread over episodes) "
        f"for {d_cpu / c_cpu:.1f}x the CPU time per step of CEM alone: on a non-convex swing-up the sampling does "
        "the work, so pass `grad_steps=0` where the return, not the plan's optimality, is what counts.",
    ]
    update_section("planner_timing", "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
