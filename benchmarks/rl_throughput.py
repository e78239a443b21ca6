"""Env steps per second while training on Pendulum-v1: our DDPG and DDPG-MPC (N = 2, optionally 3) in fp32 and
in bf16-mixed precision, next to Stable-Baselines3 DDPG.

Same networks for all (actor and critic [400, 300], batch 256, one update per env step, one torch thread);
DDPG-MPC additionally trains its 128-128 model at every update and rolls it N - 1 steps for the target.
``bf16-mixed`` is ``--set precision=bf16-mixed`` (:data:`learned_mpc.models.PRECISIONS`). The rate is measured
between the end of the first episode after learning starts and the end of the run, so start-up and the
random warm-up are excluded. Methods are interleaved over repeats and the median is reported, because the
machine is shared and noisy. Each precision's GEMM bound times the step's matrix products alone, each in the
dtype that precision runs it in.

    python benchmarks/rl_throughput.py                      # 3 repeats of 600 measured steps
    python benchmarks/rl_throughput.py --steps 2000 --repeats 5 --horizons 2 3
    python benchmarks/rl_throughput.py --profile ddpg-mpc --precision bf16-mixed   # top costs of one step
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import machine_line, update_section  # noqa: E402

ENV = "Pendulum-v1"
START = 400  # learning starts (env steps of random actions before the first update)


CLOCK = {"cpu": time.process_time, "wall": time.perf_counter}
"""``--clock``: CPU seconds of this process (default: on a shared machine, time-slicing by other users'
processes does not count; with one torch thread this is the wall time of an unloaded core) or wall seconds."""


class _Clock:
    """``time`` as seen by :mod:`mpc_bridge.runs`, with ``perf_counter`` replaced by the benchmark's clock."""

    def __init__(self, clock) -> None:
        self.perf_counter = clock

    def __getattr__(self, name: str):
        return getattr(time, name)


def run_ours(algo: str, horizon: int | None, steps: int, seed: int, precision: str = "fp32",
             clock: str = "cpu") -> float:
    """Steps/s of one of our runs (tuned Pendulum preset, [400, 300], batch 256) at ``precision``, on the run's
    own ``timing.csv`` (whose clock is ``clock``)."""
    from unittest import mock

    import mpc_bridge.runs
    from learned_mpc.run import TrainOptions, train
    from mpc_bridge.io import read_csv

    with tempfile.TemporaryDirectory() as tmp, mock.patch.object(mpc_bridge.runs, "time", _Clock(CLOCK[clock])):
        total = START + 200 + steps  # evaluations (one episode) only at step 0 and the last step
        train(TrainOptions(env_id=ENV, algo=algo, out=Path(tmp) / "run", horizon=horizon, steps=total,
                           seed=seed, eval_every=total, eval_episodes=1, progress=False,
                           overrides={"learning_starts": START, "torch_threads": 1, "precision": precision}))
        rows = read_csv(Path(tmp) / "run" / "timing.csv")
    # episodes are 200 steps: first row after START ends at START + 200 (rounded up to an episode end)
    first = next(r for r in rows if int(r["step"]) > START)
    last = rows[-1]
    return (int(last["step"]) - int(first["step"])) / (float(last["wall_time"]) - float(first["wall_time"]))


def run_sb3(steps: int, seed: int, clock: str = "cpu") -> float:
    """Steps/s of Stable-Baselines3 DDPG with the same networks and schedule, on ``clock``."""
    now = CLOCK[clock]
    import gymnasium as gym
    from stable_baselines3 import DDPG
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    class Clock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.marks: list[tuple[int, float]] = []

        def _on_step(self) -> bool:
            if self.num_timesteps % 200 == 0:
                self.marks.append((self.num_timesteps, now()))
            return True

    env = gym.make(ENV)
    model = DDPG("MlpPolicy", env, learning_rate=1e-3, buffer_size=200_000, learning_starts=START, batch_size=256,
                 tau=0.005, gamma=0.98, train_freq=1, gradient_steps=1,
                 action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
                 policy_kwargs={"net_arch": [400, 300]}, seed=seed, device="cpu", verbose=0)
    marks_cb = Clock()
    model.learn(START + 200 + steps, callback=marks_cb)
    marks = [m for m in marks_cb.marks if m[0] > START]
    return (marks[-1][0] - marks[0][0]) / (marks[-1][1] - marks[0][1])


def _mlp_gemms(dims: list[int], rows: int, weight_grads: bool, input_grad: bool, backward: bool,
               autocast: bool) -> list:
    """The ``(m, k, n, bf16)`` matrix products of one MLP pass on ``rows`` rows: the forward and, with
    ``backward``, the weight gradients (``weight_grads``) and the input gradients (every layer but the first
    unless ``input_grad``). ``bf16``: the product runs in bf16 under bf16-mixed (a pass under autocast, a
    hidden-to-hidden layer: the first and last layers stay fp32, :class:`learned_mpc.models.FP32Linear`)."""
    out = []
    last = len(dims) - 1
    for i in range(1, len(dims)):
        bf16 = autocast and 1 < i < last
        out.append((rows, dims[i - 1], dims[i], bf16))
        if backward and weight_grads:
            out.append((dims[i], rows, dims[i - 1], bf16))
        if backward and (i > 1 or input_grad):
            out.append((rows, dims[i], dims[i - 1], bf16))
    return out


def update_gemms(horizon: int | None, obs: int = 3, act: int = 1, batch: int = 256,
                 hidden: tuple = (400, 300), model_hidden: tuple = (128, 128)) -> list:
    """Every matrix product of one env step of training (one update plus the acting forward pass), as
    ``(m, k, n, bf16)``: ``bf16`` where bf16-mixed runs it in bf16 (the critic, actor and model updates'
    hidden layers; acting, the bootstrap and the model rollout of the target are fp32)."""
    actor, critic = [obs, *hidden, act], [obs + act, *hidden, 1]
    n = horizon or 1
    g = _mlp_gemms(actor, 1, False, False, False, False)  # acting
    g += _mlp_gemms(actor, batch, False, False, False, False)  # bootstrap: target networks, fp32
    g += _mlp_gemms(critic, batch, False, False, False, False)
    g += _mlp_gemms(critic, batch * n, True, False, True, True)  # critic regression (B x N rows)
    g += _mlp_gemms(actor, batch, True, False, True, True) + _mlp_gemms(critic, batch, False, True, True, True)
    if horizon is not None:  # the model's training step and the N - 1 imagined steps (fp32)
        p_net, r_net = [obs + act, *model_hidden, obs], [obs + act, *model_hidden, 1]
        g += _mlp_gemms(p_net, batch, True, False, True, True) + _mlp_gemms(r_net, batch, True, False, True, True)
        for _ in range(n - 1):
            g += _mlp_gemms(actor, batch, False, False, False, False)
            g += _mlp_gemms(p_net, batch, False, False, False, False)
            g += _mlp_gemms(r_net, batch, False, False, False, False)
    return g


def gemm_floor(horizon: int | None, precision: str = "fp32", repeats: int = 100, clock: str = "cpu") -> float:
    """Steps/s if a step cost only its matrix products, each in the dtype ``precision`` runs it in (timed here,
    one thread, on ``clock``): the arithmetic bound of that precision."""
    mats = []
    for m, k, n, bf16 in update_gemms(horizon):
        dtype = torch.bfloat16 if bf16 and precision == "bf16-mixed" else torch.float32
        mats.append((torch.randn(m, k).to(dtype), torch.randn(k, n).to(dtype)))
    for a, b in mats:
        torch.mm(a, b)
    t0 = CLOCK[clock]()
    for _ in range(repeats):
        for a, b in mats:
            torch.mm(a, b)
    return repeats / (CLOCK[clock]() - t0)


def profile(algo: str, precision: str, steps: int = 100, rows: int = 15) -> str:
    """The top costs (torch.profiler, self CPU time) of ``steps`` env steps of training (update + acting) of
    ``algo`` (``ddpg`` or ``ddpg-mpc`` N = 2, gate open) on a random-action Pendulum buffer."""
    import gymnasium as gym
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    from learned_mpc.agents.ddpg import DDPGAgent, DDPGConfig
    from learned_mpc.buffer import ReplayBuffer

    env = gym.make(ENV)
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(2000, 3, 1, False, 0.1, seed=0)
    obs, _ = env.reset(seed=0)
    while len(buf) < 2000:
        a = rng.uniform(-2.0, 2.0, 1)
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(obs, a, r, nxt, term, trunc)
        obs = env.reset()[0] if term or trunc else nxt
    kw: dict = dict(hidden=(400, 300), batch_size=256, gamma=0.98, precision=precision)
    if algo == "ddpg-mpc":
        kw.update(use_model=True, horizon=2, model_hidden=(128, 128), gate_every=50, eps_m=10.0, ramp_updates=0)
    agent = DDPGAgent(3, [-2.0], [2.0], DDPGConfig(**kw), seed=0)
    for _ in range(60):
        agent.update(buf)
        agent.act(obs)
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            agent.update(buf)
            agent.act(obs)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


PRECISION_LABEL = {"fp32": "fp32", "bf16-mixed": "bf16"}


def methods(horizons: list[int]) -> dict[str, tuple]:
    """``label -> (callable(steps, seed, clock), horizon or None, precision)`` of the benchmark, SB3 last."""
    out: dict[str, tuple] = {}
    for h in [None, *horizons]:
        for precision in ("fp32", "bf16-mixed"):
            name = ("ours DDPG" if h is None else f"ours DDPG-MPC N={h}") + f" {PRECISION_LABEL[precision]}"
            algo = "ddpg" if h is None else "ddpg-mpc"
            out[name] = (lambda steps, seed, clock, a=algo, hh=h, p=precision: run_ours(a, hh, steps, seed, p, clock),
                         h, precision)
    out["SB3 DDPG"] = (run_sb3, None, None)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its section of ``benchmarks/RESULTS.md``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600, help="measured env steps per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--horizons", type=int, nargs="*", default=[2], help="DDPG-MPC horizons N (default 2)")
    parser.add_argument("--no-write", action="store_true", help="print only, do not update RESULTS.md")
    parser.add_argument("--profile", choices=("ddpg", "ddpg-mpc"), default=None,
                        help="print the top costs of one training step of this algorithm and exit")
    parser.add_argument("--precision", choices=tuple(PRECISION_LABEL), default="fp32", help="with --profile")
    parser.add_argument("--clock", choices=tuple(CLOCK), default="cpu",
                        help="cpu: process CPU seconds (default, for a shared machine); wall: wall seconds")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.profile:
        print(profile(args.profile, args.precision))
        return 0
    table = methods(args.horizons)
    load = os.getloadavg()[0]
    rates: dict[str, list[float]] = {name: [] for name in table}
    bounds: dict[str, list[float]] = {name: [] for name, (_, _, p) in table.items() if p is not None}
    for rep in range(args.repeats):
        for name, (fn, _, _) in table.items():
            rates[name].append(fn(args.steps, rep, args.clock))
            print(json.dumps({"method": name, "repeat": rep, "steps_per_s": rates[name][-1]}), flush=True)
        for name, (_, h, p) in table.items():  # the bounds of this repeat, next to its runs
            if p is not None:
                bounds[name].append(gemm_floor(h, p, clock=args.clock))
        load = max(load, os.getloadavg()[0])
    sb3 = rates["SB3 DDPG"]
    med = {name: statistics.median(v) for name, v in rates.items()}
    # ratios within a repeat (the same minutes of the shared machine), then their median
    ratio = {name: statistics.median(x / y for x, y in zip(v, sb3)) for name, v in rates.items()}
    floor = {name: statistics.median(v) for name, v in bounds.items()}
    floor_ratio = {name: statistics.median(x / y for x, y in zip(v, sb3)) for name, v in bounds.items()}
    flags = f" --horizons {' '.join(map(str, args.horizons))}" if args.horizons != [2] else ""
    flags += " --clock wall" if args.clock == "wall" else ""
    clock_text = ("CPU seconds of the benchmark's process (`time.process_time`; time-slicing by other processes "
                  "does not count, contention for the cores' caches and units still does)" if args.clock == "cpu"
                  else "wall seconds")
    lines = [
        "## RL training throughput (Pendulum-v1)",
        "",
        f"`python benchmarks/rl_throughput.py --steps {args.steps} --repeats {args.repeats}{flags}`; {machine_line()}; "
        f"load average (1 min) up to {load:.1f} on the shared machine; clock: {clock_text}.",
        "",
        "Env steps per second while training: actor/critic [400, 300], batch 256, one update per env step, one "
        f"torch thread, learning from step {START}; measured over {args.steps} steps after the first episode "
        "past learning starts; median of the repeats (methods interleaved); 'vs SB3': the median over repeats of "
        "the ratio within a repeat. DDPG-MPC also trains a 128-128 model "
        "at every update. 'bf16' is `--set precision=bf16-mixed`: bf16 autocast for the hidden-to-hidden products "
        "of the critic, actor and model updates; fp32 weights, optimiser state, first and last layers, targets "
        "and model rollouts. Targets: our DDPG >= 1.5x SB3 DDPG, DDPG-MPC N = 2 >= 1.0x. 'GEMM bound': the "
        "steps/s if a step cost nothing but its matrix products (every forward, weight- and input-gradient "
        "product of the update and the acting pass, each in the dtype that precision runs it in, timed alone "
        "in this run), the most any implementation of the same arithmetic at that precision on one thread "
        "can reach.",
        "",
        "| method | steps/s (median) | all repeats | vs SB3 DDPG | GEMM bound (steps/s) | bound vs SB3 |",
        "|---|---|---|---|---|---|",
    ]
    for name, v in rates.items():
        fl = f"{floor[name]:.0f} | {floor_ratio[name]:.2f}x" if name in floor else "- | -"
        lines.append(f"| {name} | {med[name]:.0f} | {', '.join(f'{x:.0f}' for x in v)} | {ratio[name]:.2f}x "
                     f"| {fl} |")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        update_section("rl_throughput", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
