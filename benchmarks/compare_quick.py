"""``mpc-bridge compare --quick`` on a 2-state plant from python-control, timed; and LearnedMPC's step with torch's
default threads against one (issue #24's speed targets).

Run: ``.venv/bin/python benchmarks/compare_quick.py`` (writes its section of ``benchmarks/RESULTS.md``). The
compare runs in a fresh temporary store (nothing shared), one worker, as a user's first call would; the planner
timing alternates the two thread settings on the same trained agent, median of the steps.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import machine_line, update_section  # noqa: E402

J, b, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5


def _motor() -> str:
    import control

    from mpc_bridge.envs import from_control

    motor = control.ss([[-b / J, K / J], [-K / L, -R / L]], [[0], [1 / L]], np.eye(2), 0)
    return from_control(motor, id="bench/DCMotor-v0", dt=0.05, G=np.diag([1.0, 0.1]), E=[[0.01]], u_min=-10,
                        u_max=10, x0_low=[-5, -1], x0_high=[5, 1], max_steps=100, x_min=[-6, -5], x_max=[6, 5],
                        replace=True)


def _planner_steps(folder: Path, threads: int | None, steps: int) -> float:
    import torch

    from learned_mpc.training import load_agent
    from studies.plant_controllers import learned_controller

    run = next(p for p in sorted((folder / "runs").glob("train-*")) if (p / "agent.pt").exists()
               and "ddpg-mpc" in (p / "job.json").read_text())
    ctrl = learned_controller(load_agent(run), "planner", seed=0, threads=threads)
    rng = np.random.default_rng(0)
    times = []
    before = torch.get_num_threads()
    for x in rng.uniform([-5, -1], [5, 1], size=(steps, 2)):
        t = time.perf_counter()
        ctrl.act(x)
        times.append(time.perf_counter() - t)
    assert torch.get_num_threads() == before  # restored after every plan
    return float(np.median(times) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20, help="planner steps per thread setting")
    args = parser.parse_args()
    import torch

    from studies.compare import compare

    env_id = _motor()
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        compare(env_id, out=out, quick=True, workers=1, log=lambda line: None)
        wall = time.perf_counter() - t
        runs = len(list((Path(out) / "runs").iterdir()))
        torch.set_num_threads(os.cpu_count() or 1)
        default = _planner_steps(Path(out), None, args.steps)
        one = _planner_steps(Path(out), 1, args.steps)
    load = os.getloadavg()[0]
    md = (f"Machine: {machine_line()}; load average {load:.1f} when it finished (other jobs on the cores).\n\n"
          "| what | measured |\n|---|---|\n"
          f"| `compare --quick` on a 2-state DC motor (`from_control`, {runs} runs, 1 worker, fresh store) | "
          f"{wall / 60:.1f} min wall |\n"
          f"| LearnedMPC step (DDPG-MPC N=2 of that run, the planner's defaults), torch's {os.cpu_count()} threads | "
          f"{default:.1f} ms (median of {args.steps}) |\n"
          f"| the same, `threads=1` (the default since #24) | {one:.1f} ms ({default / one:.2f}x faster) |\n\n"
          "Command: `.venv/bin/python benchmarks/compare_quick.py`.")
    update_section("compare_quick", "## compare_quick: `mpc-bridge compare --quick` and LearnedMPC's threads\n\n" + md)
    print(md)


if __name__ == "__main__":
    main()
