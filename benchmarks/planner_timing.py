"""Planning time per control step: the sampling planner (equ8) against LinearMPC (equ6) on one LQ problem.

Both control ``mpc_bridge/LinearQuadratic-v0`` in closed loop with the same model, weights, input bounds and
DARE terminal weight: ``LinearMPC(P="dare")`` on OSQP and DAQP, and ``LearnedMPC`` with the true model, reward
``-(s'Gs + a'Ea)`` and terminal value ``-s'Ps`` (CEM and MPPI, several sample budgets). Reported per
controller: median and 90th-percentile wall time of one ``act`` call, the ratio to DAQP's median, the largest
first-action error against DAQP at the same states (``|a - a_mpc|_inf / max(1, |a_mpc|_inf)``) and the
closed-loop return relative to DAQP's.

Run::

    /work/venv/bin/python benchmarks/planner_timing.py            # writes the "planner_timing" section
    /work/venv/bin/python benchmarks/planner_timing.py --quick    # a smoke run, prints only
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
    "CEM 256x6 float32 (default)": dict(method="cem", samples=256, elites=32, iterations=6),
    "CEM 512x30 float64 (LQ-exact)": dict(method="cem", samples=512, elites=32, iterations=30, momentum=0.3,
                                          dtype="float64"),
    "MPPI 256x6 float32": dict(method="mppi", samples=256, iterations=6, temperature=0.01, noise_std=0.3),
}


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
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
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
    cmd = "/work/venv/bin/python benchmarks/planner_timing.py " + " ".join(argv if argv is not None else sys.argv[1:])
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
    update_section("planner_timing", "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
