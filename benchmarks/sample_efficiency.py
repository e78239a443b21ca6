"""Env steps to a deterministic evaluation return threshold: our baselines, our MPC variants and Stable-Baselines3.

Pendulum-v1 (threshold -200): our DDPG and DDPG-MPC N = 2, 3 (tuned preset: [400, 300], batch 256,
noise 0.1, learning from 1000, buffer 200k; and every one of them with a 5k buffer), SB3 DDPG and TD3 (the
same settings). CartPole-v1 (threshold 475): our DQN and DQN-MPC N = 2, 3 (RL Zoo settings: [256, 256],
lr 2.3e-3, 128 updates every 256 steps, target every 10 updates, buffer 100k; and each with a 5k buffer) and
SB3 DQN with the RL Zoo settings. Every run evaluates the greedy policy every ``--eval-every`` steps over
``--eval-episodes`` episodes with the same reset seeds for every method. Reported per method: median
and range of the steps to the first evaluation at or above the threshold (runs that never reach it
count as never), the number of seeds reaching it, the mean evaluation return over the run and the final
one.

Each finished run is appended to ``--log`` (JSON lines) and skipped when the script is rerun, so an
interrupted benchmark resumes; ``--workers`` runs that many in parallel (one torch thread each).
``sample_efficiency_reduced_caps.jsonl`` keeps the earlier reduced-cap runs (seeds 0-4, 6000 / 30000 steps,
Pendulum eval every 1000, DDPG-MPC with the 3000-update ramp of the code before commit 2b110ec); tabulate them
with ``--log benchmarks/sample_efficiency_reduced_caps.jsonl --pendulum-steps 6000 --only none --no-write``.
``sample_efficiency_seeds0-4.jsonl`` holds our DQN and DQN-MPC N = 2 on CartPole under the full protocol on
seeds 0-4 (``--seeds 5 --first-seed 0 --pendulum-steps 20000 --cartpole-steps 50000 --env CartPole-v1``).

    python benchmarks/sample_efficiency.py --full --first-seed 100 --workers 2   # the committed full protocol
    python benchmarks/sample_efficiency.py --seeds 3 --pendulum-steps 10000 --cartpole-steps 30000
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shlex
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import machine_line, update_section  # noqa: E402

THRESHOLD = {"Pendulum-v1": -200.0, "CartPole-v1": 475.0}


class _SB3Policy:
    def __init__(self, model) -> None:
        self.model = model

    def act(self, obs):
        return self.model.predict(obs, deterministic=True)[0]


def run_ours(env_id: str, algo: str, horizon: int | None, buffer: int | None, steps: int, seed: int,
             eval_every: int, eval_episodes: int, extra: dict) -> list[tuple[int, float]]:
    """Our run with the tuned preset; returns the (step, eval return) curve."""
    from learned_mpc.run import TrainOptions, train
    from mpc_bridge.io import read_csv

    with tempfile.TemporaryDirectory() as tmp:
        s = train(TrainOptions(env_id=env_id, algo=algo, out=Path(tmp) / "run", horizon=horizon, buffer_size=buffer,
                               steps=steps, seed=seed, eval_every=eval_every, eval_episodes=eval_episodes,
                               progress=False, overrides=dict(extra)))
        return [(int(r["step"]), float(r["eval_return_mean"])) for r in read_csv(s["eval_csv"])]


def run_sb3(env_id: str, algo: str, steps: int, seed: int, eval_every: int, eval_episodes: int) -> list:
    """A Stable-Baselines3 run evaluated with our evaluation function (same reset seeds)."""
    import gymnasium as gym
    from stable_baselines3 import DDPG, DQN, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    from learned_mpc.training import evaluate

    eval_env = gym.make(env_id)
    curve: list[tuple[int, float]] = []

    class Eval(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every == 0:
                curve.append((self.num_timesteps, evaluate(_SB3Policy(self.model), eval_env, eval_episodes, seed)[0]))
            return True

    env = gym.make(env_id)
    if algo == "dqn":
        model = DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
                    gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                    exploration_fraction=0.16, exploration_final_eps=0.04, policy_kwargs={"net_arch": [256, 256]},
                    seed=seed, device="cpu", verbose=0)
    else:
        cls = DDPG if algo == "ddpg" else TD3
        model = cls("MlpPolicy", env, learning_rate=1e-3, buffer_size=200_000, learning_starts=1000, batch_size=256,
                    tau=0.005, gamma=0.98, train_freq=1, gradient_steps=1,
                    action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
                    policy_kwargs={"net_arch": [400, 300]}, seed=seed, device="cpu", verbose=0)
    curve.append((0, evaluate(_SB3Policy(model), eval_env, eval_episodes, seed)[0]))
    model.learn(steps, callback=Eval())
    return curve


def run_job(m: dict, seed: int, eval_every: int, eval_episodes: int) -> dict:
    """One (method, seed) run in a worker process; returns its log record."""
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if m["kind"] == "ours":
        curve = run_ours(m["env"], m["algo"], m["horizon"], m["buffer"], m["steps"], seed, eval_every,
                         eval_episodes, m.get("extra", {}))
    else:
        curve = run_sb3(m["env"], m["algo"], m["steps"], seed, eval_every, eval_episodes)
    return {"label": m["label"], "env": m["env"], "seed": seed, "steps": m["steps"], "eval_every": eval_every,
            "curve": curve, "wall_time": time.perf_counter() - t0}


def methods(pendulum_steps: int, cartpole_steps: int) -> list[dict]:
    """The method grid: (label, env, runner arguments)."""
    eps_decay = max(0, int(0.16 * cartpole_steps) - 1000)  # RL Zoo: exploration over 16% of the run
    cp = {"eps_decay_steps": eps_decay}
    grid = [
        dict(label="ours DDPG", env="Pendulum-v1", kind="ours", algo="ddpg", horizon=None, buffer=None),
        dict(label="ours DDPG buffer 5k", env="Pendulum-v1", kind="ours", algo="ddpg", horizon=None, buffer=5000),
        dict(label="ours DDPG-MPC N=2", env="Pendulum-v1", kind="ours", algo="ddpg-mpc", horizon=2, buffer=None),
        dict(label="ours DDPG-MPC N=3", env="Pendulum-v1", kind="ours", algo="ddpg-mpc", horizon=3, buffer=None),
        dict(label="ours DDPG-MPC N=2 buffer 5k", env="Pendulum-v1", kind="ours", algo="ddpg-mpc", horizon=2,
             buffer=5000),
        dict(label="ours DDPG-MPC N=3 buffer 5k", env="Pendulum-v1", kind="ours", algo="ddpg-mpc", horizon=3,
             buffer=5000),
        dict(label="SB3 DDPG", env="Pendulum-v1", kind="sb3", algo="ddpg"),
        dict(label="SB3 TD3", env="Pendulum-v1", kind="sb3", algo="td3"),
        dict(label="ours DQN", env="CartPole-v1", kind="ours", algo="dqn", horizon=None, buffer=None, extra=cp),
        dict(label="ours DQN buffer 5k", env="CartPole-v1", kind="ours", algo="dqn", horizon=None, buffer=5000,
             extra=cp),
        dict(label="ours DQN-MPC N=2", env="CartPole-v1", kind="ours", algo="dqn-mpc", horizon=2, buffer=None,
             extra=cp),
        dict(label="ours DQN-MPC N=3", env="CartPole-v1", kind="ours", algo="dqn-mpc", horizon=3, buffer=None,
             extra=cp),
        dict(label="ours DQN-MPC N=2 buffer 5k", env="CartPole-v1", kind="ours", algo="dqn-mpc", horizon=2,
             buffer=5000, extra=cp),
        dict(label="ours DQN-MPC N=3 buffer 5k", env="CartPole-v1", kind="ours", algo="dqn-mpc", horizon=3,
             buffer=5000, extra=cp),
        dict(label="SB3 DQN", env="CartPole-v1", kind="sb3", algo="dqn"),
    ]
    for m in grid:
        m["steps"] = pendulum_steps if m["env"] == "Pendulum-v1" else cartpole_steps
    return grid


def steps_to(curve: list, threshold: float) -> int | None:
    """First evaluation step at or above the threshold, or None."""
    return next((s for s, r in curve if r >= threshold), None)


def _median_steps(rs: list[dict], threshold: float) -> float:
    """Median over runs of the steps to the threshold, 'never' counted as infinitely late."""
    return statistics.median(h if h is not None else float("inf") for h in (steps_to(r["curve"], threshold)
                                                                             for r in rs))


def _ratio(num: float, den: float) -> str:
    if den == float("inf") or num == float("inf") or den == 0:
        return "-"
    return f"{num / den:.2f}x"


def summarise(records: list[dict], grid: list[dict]) -> str:
    """The markdown table of the records.

    The two ratio columns divide a method's median steps to the threshold by our baseline's (DDPG on
    Pendulum, DQN on CartPole): with the preset buffer, and with the same buffer as the row.
    """
    lines = ["| env | method | seeds | reached | steps to threshold: median [min, max] | vs our baseline | "
             "vs our baseline, same buffer | mean eval over run | final eval (median) |",
             "|---|---|---|---|---|---|---|---|---|"]
    runs = {id(m): [r for r in records if r["label"] == m["label"] and r["env"] == m["env"]] for m in grid}
    median = {id(m): _median_steps(rs, THRESHOLD[m["env"]]) for m in grid if (rs := runs[id(m)])}

    def baseline_ratio(m: dict, buffer: int | None) -> str:
        """The row's median over that of our baseline (DDPG / DQN, same env) with ``buffer``."""
        ref = next((b for b in grid if b["env"] == m["env"] and b["kind"] == "ours" and b["algo"] in ("ddpg", "dqn")
                    and b["buffer"] == buffer and id(b) in median), None)
        return _ratio(median[id(m)], median[id(ref)]) if ref is not None else "-"

    for m in grid:
        rs = runs[id(m)]
        if not rs:
            continue
        hits = [steps_to(r["curve"], THRESHOLD[m["env"]]) for r in rs]
        med = median[id(m)]
        reached = [h for h in hits if h is not None]
        rng = f"[{min(reached)}, {max(reached) if len(reached) == len(hits) else 'never'}]" if reached else "-"
        med_s = "never" if med == float("inf") else f"{med:.0f}"
        r1, r2 = baseline_ratio(m, None), baseline_ratio(m, m.get("buffer"))
        auc = statistics.mean(statistics.mean(v for _, v in r["curve"]) for r in rs)
        final = statistics.median(r["curve"][-1][1] for r in rs)
        lines.append(f"| {m['env']} | {m['label']} | {len(rs)} | {len(reached)}/{len(rs)} | {med_s} {rng} | "
                     f"{r1} | {r2} | {auc:.1f} | {final:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run (or resume) the benchmark and write its section of ``benchmarks/RESULTS.md``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--full", action="store_true", help="the full protocol: 5 seeds, 20k / 50k steps")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed .. first-seed + seeds - 1")
    parser.add_argument("--pendulum-steps", type=int, default=10_000)
    parser.add_argument("--cartpole-steps", type=int, default=30_000)
    parser.add_argument("--pendulum-eval-every", type=int, default=1000)
    parser.add_argument("--cartpole-eval-every", type=int, default=2000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--only", default=None, help="comma-separated method labels to run (default all)")
    parser.add_argument("--env", choices=("Pendulum-v1", "CartPole-v1"), default=None, help="run one env only")
    parser.add_argument("--log", default=str(Path(__file__).resolve().parent / "sample_efficiency.jsonl"))
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel (one torch thread each)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args(argv)
    if args.full:
        args.seeds, args.pendulum_steps, args.cartpole_steps = 5, 20_000, 50_000
        args.pendulum_eval_every = 500
    torch.set_num_threads(1)
    grid = methods(args.pendulum_steps, args.cartpole_steps)
    if args.env:
        grid = [m for m in grid if m["env"] == args.env]
    if args.only:
        wanted = {s.strip() for s in args.only.split(",")}
        grid = [m for m in grid if m["label"] in wanted]
    log = Path(args.log)
    records = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    done = {(r["label"], r["env"], r["seed"], r["steps"]) for r in records}
    jobs = [(m, seed) for seed in range(args.first_seed, args.first_seed + args.seeds)
            for m in grid if (m["label"], m["env"], seed, m["steps"]) not in done]  # seeds outermost
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx) as pool:
        futures = [pool.submit(run_job, m, seed, args.pendulum_eval_every if m["env"] == "Pendulum-v1"
                               else args.cartpole_eval_every, args.eval_episodes) for m, seed in jobs]
        for fut in as_completed(futures):
            try:
                rec = fut.result()
            except Exception as exc:  # one failed run must not lose the others: report it, keep going
                print(f"run failed: {exc!r}", file=sys.stderr, flush=True)
                continue
            records.append(rec)
            with open(log, "a") as fh:  # one line per finished run: a rerun skips it
                fh.write(json.dumps(rec) + "\n")
            print(json.dumps({k: rec[k] for k in ("label", "seed", "wall_time")}), "->",
                  steps_to(rec["curve"], THRESHOLD[rec["env"]]), flush=True)
    full_grid = methods(args.pendulum_steps, args.cartpole_steps)
    seeds = set(range(args.first_seed, args.first_seed + args.seeds))
    current = [r for r in records if r["seed"] in seeds and r["steps"] == (
        args.pendulum_steps if r["env"] == "Pendulum-v1" else args.cartpole_steps)]
    text = "\n".join([
        "## Sample efficiency (Pendulum-v1 to -200, CartPole-v1 to 475)",
        "",
        "`python benchmarks/sample_efficiency.py " + shlex.join(sys.argv[1:] if argv is None else argv)
        + f"`; {machine_line()}.",
        "",
        f"Seeds {min(seeds)}-{max(seeds)}. Step caps: Pendulum {args.pendulum_steps}, CartPole {args.cartpole_steps} "
        "(the full protocol, `--full`, is 5 seeds, 20k / 50k). Deterministic evaluation every "
        f"{args.pendulum_eval_every} (Pendulum) / {args.cartpole_eval_every} (CartPole) steps over "
        f"{args.eval_episodes} episodes, the same reset seeds for every method. 'never' = not reached within the "
        "cap; a median over seeds that include 'never' counts them as infinitely late. Targets: the MPC "
        "variants' median <= 0.7x our baseline's and <= SB3 TD3's (Pendulum) / SB3 DQN's (CartPole), also with "
        "half the buffer. Under these caps the preset buffers (200k Pendulum, 100k CartPole) never wrap, so "
        "halving them gives the identical run (sampling depends on the filled size only; "
        "`tests/test_training.py::test_buffer_capacity_changes_nothing_until_the_buffer_fills`); the '5k buffer' "
        "rows test the claim where the buffer binds (the paper's MPC buffer, half of its 10k baseline buffer), "
        "next to our baselines with the same 5k buffer.",
        "",
        summarise(current, full_grid),
    ])
    print(text)
    if not args.no_write:
        update_section("sample_efficiency", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
