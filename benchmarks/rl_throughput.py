"""Env steps per second while training on Pendulum-v1: our DDPG, DDPG-MPC (N = 2, 3) and Stable-Baselines3 DDPG.

Same networks for all (actor and critic [400, 300], batch 256, one update per env step, one torch thread);
DDPG-MPC additionally trains its 128-128 model at every update and rolls it N - 1 steps for the target.
The rate is measured between the end of the first episode after learning starts and the end of the run,
so start-up and the random warm-up are excluded. Methods are interleaved over repeats and the median is
reported, because the machine is shared and noisy.

    python benchmarks/rl_throughput.py                 # 3 repeats of 2000 measured steps
    python benchmarks/rl_throughput.py --steps 5000 --repeats 5
"""

from __future__ import annotations

import argparse
import json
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


def run_ours(algo: str, horizon: int | None, steps: int, seed: int) -> float:
    """Steps/s of one of our runs (tuned Pendulum preset, [400, 300], batch 256)."""
    from learned_mpc.run import TrainOptions, train
    from mpc_bridge.io import read_csv

    with tempfile.TemporaryDirectory() as tmp:
        train(TrainOptions(env_id=ENV, algo=algo, out=Path(tmp) / "run", horizon=horizon, steps=START + 200 + steps,
                           seed=seed, eval_every=10**9, eval_episodes=1, progress=False,
                           overrides={"learning_starts": START, "torch_threads": 1}))
        rows = read_csv(Path(tmp) / "run" / "timing.csv")
    # episodes are 200 steps: first row after START ends at START + 200 (rounded up to an episode end)
    first = next(r for r in rows if int(r["step"]) > START)
    last = rows[-1]
    return (int(last["step"]) - int(first["step"])) / (float(last["wall_time"]) - float(first["wall_time"]))


def run_sb3(steps: int, seed: int) -> float:
    """Steps/s of Stable-Baselines3 DDPG with the same networks and schedule."""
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
                self.marks.append((self.num_timesteps, time.perf_counter()))
            return True

    env = gym.make(ENV)
    model = DDPG("MlpPolicy", env, learning_rate=1e-3, buffer_size=200_000, learning_starts=START, batch_size=256,
                 tau=0.005, gamma=0.98, train_freq=1, gradient_steps=1,
                 action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
                 policy_kwargs={"net_arch": [400, 300]}, seed=seed, device="cpu", verbose=0)
    clock = Clock()
    model.learn(START + 200 + steps, callback=clock)
    marks = [m for m in clock.marks if m[0] > START]
    return (marks[-1][0] - marks[0][0]) / (marks[-1][1] - marks[0][1])


def _mlp_gemms(dims: list[int], rows: int, weight_grads: bool, input_grad: bool, backward: bool) -> list:
    """The (m, k, n) matrix products of one MLP pass on ``rows`` rows: the forward and, with ``backward``,
    the weight gradients (``weight_grads``) and the input gradients (every layer but the first unless
    ``input_grad``)."""
    out = []
    for i in range(1, len(dims)):
        out.append((rows, dims[i - 1], dims[i]))
        if backward and weight_grads:
            out.append((dims[i], rows, dims[i - 1]))
        if backward and (i > 1 or input_grad):
            out.append((rows, dims[i], dims[i - 1]))
    return out


def update_gemms(horizon: int | None, obs: int = 3, act: int = 1, batch: int = 256,
                 hidden: tuple = (400, 300), model_hidden: tuple = (128, 128)) -> list:
    """Every matrix product of one env step of training (one update plus the acting forward pass)."""
    actor, critic = [obs, *hidden, act], [obs + act, *hidden, 1]
    n = horizon or 1
    g = _mlp_gemms(actor, 1, False, False, False)  # acting
    g += _mlp_gemms(actor, batch, False, False, False) + _mlp_gemms(critic, batch, False, False, False)  # bootstrap
    g += _mlp_gemms(critic, batch * n, True, False, True)  # critic regression (B x N rows)
    g += _mlp_gemms(actor, batch, True, False, True) + _mlp_gemms(critic, batch, False, True, True)  # actor loss
    if horizon is not None:  # the model's training step and the N - 1 imagined steps
        p_net, r_net = [obs + act, *model_hidden, obs], [obs + act, *model_hidden, 1]
        g += _mlp_gemms(p_net, batch, True, False, True) + _mlp_gemms(r_net, batch, True, False, True)
        for _ in range(n - 1):
            g += _mlp_gemms(actor, batch, False, False, False)
            g += _mlp_gemms(p_net, batch, False, False, False) + _mlp_gemms(r_net, batch, False, False, False)
    return g


def gemm_floor(horizon: int | None, repeats: int = 200) -> float:
    """Steps/s if a step cost only its fp32 matrix products (timed here, one thread): the arithmetic bound."""
    mats = [(torch.randn(m, k), torch.randn(k, n)) for m, k, n in update_gemms(horizon)]
    for a, b in mats:
        torch.mm(a, b)
    t0 = time.perf_counter()
    for _ in range(repeats):
        for a, b in mats:
            torch.mm(a, b)
    return repeats / (time.perf_counter() - t0)


METHODS = {
    "ours DDPG": lambda steps, seed: run_ours("ddpg", None, steps, seed),
    "ours DDPG-MPC N=2": lambda steps, seed: run_ours("ddpg-mpc", 2, steps, seed),
    "ours DDPG-MPC N=3": lambda steps, seed: run_ours("ddpg-mpc", 3, steps, seed),
    "SB3 DDPG": run_sb3,
}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its section of ``benchmarks/RESULTS.md``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="measured env steps per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-write", action="store_true", help="print only, do not update RESULTS.md")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rates: dict[str, list[float]] = {name: [] for name in METHODS}
    for rep in range(args.repeats):
        for name, fn in METHODS.items():
            rates[name].append(fn(args.steps, rep))
            print(json.dumps({"method": name, "repeat": rep, "steps_per_s": rates[name][-1]}), flush=True)
    floors = {"ours DDPG": None, "ours DDPG-MPC N=2": 2, "ours DDPG-MPC N=3": 3}
    floor = {name: statistics.median(gemm_floor(h) for _ in range(3)) for name, h in floors.items()}
    med = {name: statistics.median(v) for name, v in rates.items()}
    sb3 = med["SB3 DDPG"]
    lines = [
        "## RL training throughput (Pendulum-v1)",
        "",
        f"`python benchmarks/rl_throughput.py --steps {args.steps} --repeats {args.repeats}`; {machine_line()}.",
        "",
        "Env steps per second while training: actor/critic [400, 300], batch 256, one update per env step, one "
        f"torch thread, learning from step {START}; measured over {args.steps} steps after the first episode "
        "past learning starts; median of the repeats (methods interleaved). DDPG-MPC also trains a 128-128 model "
        "at every update. Targets: our DDPG >= 1.5x SB3 DDPG, DDPG-MPC N = 2 >= 1.0x. 'fp32 GEMM bound': the "
        "steps/s if a step cost nothing but its matrix products (every forward, weight- and input-gradient "
        "product of the update and the acting pass, timed alone in this run), the most any implementation of "
        "the same arithmetic in fp32 on one thread can reach.",
        "",
        "| method | steps/s (median) | all repeats | vs SB3 DDPG | fp32 GEMM bound (steps/s) | bound vs SB3 |",
        "|---|---|---|---|---|---|",
    ]
    for name, v in rates.items():
        fl = f"{floor[name]:.0f} | {floor[name] / sb3:.2f}x" if name in floor else "- | -"
        lines.append(f"| {name} | {med[name]:.0f} | {', '.join(f'{x:.0f}' for x in v)} | {med[name] / sb3:.2f}x "
                     f"| {fl} |")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        update_section("rl_throughput", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
