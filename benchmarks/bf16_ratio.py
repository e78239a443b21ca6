"""A DDPG update in fp32 and in bf16-mixed on this CPU: does bf16 autocast pay here? (issue 27, part 3)

256x256 MLPs, batch 256, no model, one torch thread, process CPU time per update (median of 3 alternating
repeats of 60 updates after 10 of warm-up), on a random Pendulum-v1 buffer. Prints the CPU's bf16 flags and the
bf16 / fp32 time ratio::

    OMP_NUM_THREADS=1 python benchmarks/bf16_ratio.py
"""

import time

import gymnasium as gym
import numpy as np
import torch

from learned_mpc.agents.ddpg import DDPGAgent, DDPGConfig
from learned_mpc.buffer import ReplayBuffer
from mpc_bridge.machine import cpu_flags, native_bf16

torch.set_num_threads(1)
env = gym.make("Pendulum-v1")
rng = np.random.default_rng(0)
buf = ReplayBuffer(5000, 3, 1, False, 0.1, seed=0)
obs, _ = env.reset(seed=0)
while len(buf) < 5000:
    a = rng.uniform(-2, 2, size=1)
    nxt, r, te, tr, _ = env.step(a)
    buf.add(obs, a, r, nxt, te, tr)
    obs = env.reset()[0] if te or tr else nxt


def bench(precision: str, n: int = 60) -> float:
    """Milliseconds of process CPU time per update at ``precision``."""
    cfg = DDPGConfig(hidden=(256, 256), batch_size=256, use_model=False, precision=precision)
    ag = DDPGAgent(3, [-2.0], [2.0], cfg, seed=0)
    for _ in range(10):
        ag.update(buf)
    t = time.process_time()
    for _ in range(n):
        ag.update(buf)
    return (time.process_time() - t) / n * 1e3


res = {"fp32": [], "bf16-mixed": []}
for rep in range(3):
    for p in (("fp32", "bf16-mixed") if rep % 2 == 0 else ("bf16-mixed", "fp32")):
        res[p].append(bench(p))
f, b = np.median(res["fp32"]), np.median(res["bf16-mixed"])
print(f"native_bf16={native_bf16()} flags={sorted(x for x in cpu_flags() if 'avx' in x or 'amx' in x)}")
print(f"fp32 {f:.2f} ms/update, bf16-mixed {b:.2f} ms/update, bf16/fp32 time ratio {b/f:.2f}x  raw={res}")
