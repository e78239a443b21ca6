"""The horizon bound's proxies (learned_mpc.proxies): exact model -> 0, unchanged policy -> 0, a hand-computed
slope, the ring buffer's write order, the tabular definitions, and logging during training (resumable, the same
eval.csv as a run without it, horizon="auto")."""

import numpy as np
import pytest
import torch

from learned_mpc.buffer import ReplayBuffer
from learned_mpc.options import TrainOptions
from learned_mpc.presets import build_settings
from learned_mpc.proxies import (
    PROXY_COLUMNS,
    DeepProxyLog,
    TabularProxyLog,
    action_distance,
    slot_steps,
)
from learned_mpc.run import train
from mpc_bridge.envs.registry import make_env
from mpc_bridge.io import read_csv
from mpc_bridge.runs import RunKilled


def test_slot_steps_follow_the_ring_buffer_write_order():
    buf = ReplayBuffer(20, 1, 1, False, validation_fraction=0.1)
    for t in range(1, 27):  # 26 env steps into 20 slots: slots 0..5 were overwritten by steps 21..26
        buf.add([t], [0.0], 0.0, [t], False, False)
    steps = slot_steps(buf.capacity, buf.ptr, buf.size, buf.added)
    np.testing.assert_array_equal(steps, buf.obs[:, 0].astype(int))  # the obs stored is the step itself
    np.testing.assert_array_equal(slot_steps(4, 3, 3, 3), [1, 2, 3])
    with pytest.raises(ValueError, match="inconsistent buffer pointers"):
        slot_steps(4, 0, 5, 5)


def test_action_distance_hand_values():
    assert action_distance([0, 1, 2, 1], [0, 2, 2, 0], None) == 0.5  # two of four greedy actions changed
    # boxes: max over dimensions of |da| / range, mean over states: (0.5/2, max(0, 1/4)) -> (0.25 + 0.25) / 2
    assert action_distance([[0.5, 0.0], [0.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]], [2.0, 4.0]) == pytest.approx(0.25)


class _Linear:
    """s' = s + a (exact in float32 for the half-integer data below) and a constant policy c (mutable)."""

    def __init__(self):
        self.c = 0.0
        self.model_offset = 0.0

    def dynamics(self, s, a):
        return s + a + self.model_offset

    def policy(self, s):
        return torch.full((s.shape[0], 1), self.c)


def _fill(buf, sys, n, c):
    for _ in range(n):
        s = float(buf.added % 7) - 3.0
        buf.add([s], [c], 0.0, [s + c], False, False)


def test_exact_model_and_unchanged_policy_give_zero():
    sys = _Linear()
    buf = ReplayBuffer(1000, 1, 1, False, validation_fraction=0.1)
    log = DeepProxyLog(buf, sys.dynamics, sys.policy, 0.9, [2.0], seed=0, n_probe=16)
    assert log.measure(0) is None  # empty buffer: no row
    sys.c = 0.5
    _fill(buf, sys, 100, 0.5)
    first = log.measure(100)
    assert first["eps_m"] == 0.0 and np.isnan(first["eps_pi"])  # exact model; no previous policy yet
    _fill(buf, sys, 100, 0.5)
    row = log.measure(200)
    assert row["eps_m"] == 0.0 and row["eps_pi"] == 0.0 and row["eps_m_prime"] == 0.0
    assert all(b["model_error"] == 0.0 for b in log.bucket_rows)
    # C and C' are 0 for every N when both proxies are 0: the argmins are the smallest N
    assert (row["argmin_C"], row["argmin_C_prime"]) == (1, 1)


def test_hand_computed_proxies_and_slope():
    # data of policy c_j = 0, 0.5, 1.0 (bucket j), then the current policy is c = 1.0 and the model predicts
    # s + c (it ignores the action): its error on bucket j is |c_j - 1| / std(s), the policy distance |c_j - 1| / 2,
    # so the slope is exactly 2 / std(s) with intercept 0.
    sys = _Linear()
    buf = ReplayBuffer(1000, 1, 1, False, validation_fraction=0.1)

    class Model:
        def dynamics(self, s, a):
            return s + sys.c

    log = DeepProxyLog(buf, Model().dynamics, sys.policy, 0.9, [2.0], seed=0, n_probe=8, min_bucket=5)
    _fill(buf, sys, 50, 0.0)  # before the first point: no policy known, in no bucket
    for j, c in enumerate((0.0, 0.5, 1.0)):
        sys.c = c
        log.measure(50 + 100 * j)
        _fill(buf, sys, 100, c)
    row = log.measure(350)
    std = np.std(buf.obs[:buf.size, 0].astype(np.float64))
    assert row["eps_pi"] == 0.0  # the policy did not change since the last point
    assert row["buckets"] == 3
    assert row["slope"] == pytest.approx(2.0 / std, rel=1e-9)
    assert row["intercept"] == pytest.approx(0.0, abs=1e-9)
    last = [b for b in log.bucket_rows if b["step"] == 350]
    assert [b["policy_distance"] for b in last] == pytest.approx([0.5, 0.25, 0.0])
    assert [b["model_error"] for b in last] == pytest.approx([1.0 / std, 0.5 / std, 0.0])
    assert [b["transitions"] for b in last] == [10, 10, 10]  # held-out slots: every 10th
    # the held-out error over the whole buffer: the bucket errors, plus the 5 held-out slots of the first 50
    # steps (policy 0: error 1/std), averaged
    assert row["eps_m"] == pytest.approx((5 * 1.0 + 10 * 1.0 + 10 * 0.5 + 0) / 35 / std)
    # a policy shift of 0.25 with the same model gives eps_m' = eps_m + 0.25 * slope
    sys.c = 1.5
    row = log.measure(360)
    assert row["eps_pi"] == pytest.approx(0.25)
    assert row["eps_m_prime"] == pytest.approx(row["eps_m"] + 0.25 * max(row["slope"], 0.0))


def test_auto_sets_the_horizon_to_the_thm43_argmin_and_restores_it():
    sys = _Linear()
    buf = ReplayBuffer(1000, 1, 1, False, validation_fraction=0.1)
    chosen = []
    log = DeepProxyLog(buf, sys.dynamics, sys.policy, 0.9, [2.0], seed=0, n_probe=8, auto=True,
                       set_horizon=chosen.append, horizon=1)
    _fill(buf, sys, 100, 0.0)
    log.measure(100)
    sys.c = 1.0  # exact model (e_m' = 0) and a shift of 0.5: C' decreases in N, its argmin is N_max
    _fill(buf, sys, 100, 1.0)
    row = log.measure(200)
    assert row["eps_m_prime"] == 0.0 and row["argmin_C_prime"] == 6 and row["horizon"] == 6 and chosen == [6]
    assert row["argmin_C"] == 1
    state = log.state_dict()
    again = []
    other = DeepProxyLog(buf, sys.dynamics, sys.policy, 0.9, [2.0], seed=0, n_probe=8, auto=True,
                         set_horizon=again.append)
    other.load_state_dict(state)
    assert other.horizon == 6 and again == [6] and other.rows == log.rows
    with pytest.raises(ValueError, match="auto=True needs set_horizon"):
        DeepProxyLog(buf, sys.dynamics, sys.policy, 0.9, [2.0], seed=0, auto=True)


def test_tabular_proxies_on_cliff_walking():
    env_factory = lambda: make_env("CliffWalking-v1")  # noqa: E731
    log = TabularProxyLog(env_factory, 0.9, 100)
    q = np.zeros((48, 4))
    q[36, 0] = 1.0  # start (row 3, col 0): up; then every state's first argmax is 0 (up) -> path 36 -> 24 -> 12 -> 0
    visited = np.zeros((48, 4), dtype=bool)
    pairs = log.greedy_path_pairs(log.greedy(q))
    assert pairs == [(36, 0), (24, 0), (12, 0), (0, 0)]  # "up" at the top edge stays put (until the cap)
    row = log.measure(q, visited, step=10, episode=1, updates=5, horizon=2)
    assert row["eps_m"] == 1.0 and np.isnan(row["eps_pi"])  # the model knows none of the path's pairs
    visited[36, 0] = visited[24, 0] = True
    row = log.measure(q, visited, step=20, episode=2, updates=9, horizon=2)
    assert row["eps_m"] == 0.5 and row["eps_pi"] == 0.0 and row["slope"] == 0.0
    q2 = q.copy()
    q2[:12, 1] = 2.0  # the top row's greedy action changes from up to right: 12 of 48 states
    row = log.measure(q2, visited, step=30, episode=3, updates=12, horizon=2)
    assert row["eps_pi"] == 0.25
    back = TabularProxyLog(env_factory, 0.9, 100)
    back.load_csv_rows([{k: str(v) for k, v in r.items()} for r in log.csv_rows()])
    assert [r["eps_pi"] for r in back.rows][1:] == [0.0, 0.25]
    np.testing.assert_array_equal(back.rows[-1]["greedy"], log.rows[-1]["greedy"])
    back.truncate(2)
    assert [r["episode"] for r in back.rows] == [1, 2]


def test_horizon_auto_is_validated():
    with pytest.raises(ValueError, match="horizon 'auto' needs algo dqn-mpc or ddpg-mpc"):
        TrainOptions(env_id="CartPole-v1", algo="dqn", out="x", horizon="auto")
    with pytest.raises(ValueError, match="horizon must be an integer"):
        TrainOptions(env_id="CartPole-v1", algo="dqn-mpc", out="x", horizon="best")
    config, _ = build_settings("dqn-mpc", "CartPole-v1", horizon="auto", quick=True)
    assert config.horizon == 1  # auto starts at N = 1


TINY = {"hidden": [32, 32], "model_hidden": [32, 32], "batch_size": 32, "learning_starts": 200,
        "checkpoint_every": 300, "gate_every": 50}


def _opts(tmp_path, name, **kw):
    base = dict(env_id="CartPole-v1", algo="dqn-mpc", out=tmp_path / name, steps=900, eval_every=300,
                eval_episodes=1, progress=False, quick=True, horizon=2,
                overrides={**TINY, "train_freq": 1, "gradient_steps": 1})
    base.update(kw)
    return TrainOptions(**base)


def _files(folder):
    return [(folder / n).read_bytes() for n in ("eval.csv", "episodes.csv", "proxies.csv", "proxy_buckets.csv")]


def test_training_logs_proxies_resumably_and_auto_picks_n(tmp_path):
    train(_opts(tmp_path, "a"))
    rows = read_csv(tmp_path / "a" / "proxies.csv")
    assert tuple(rows[0]) == PROXY_COLUMNS
    assert [int(r["step"]) for r in rows] == [300, 600, 900]  # every evaluation point with data
    assert all(float(r["eps_m"]) >= 0 for r in rows) and float(rows[-1]["eps_pi"]) >= 0
    with pytest.raises(RunKilled):
        train(_opts(tmp_path, "b"), stop_after_checkpoints=1)
    train(_opts(tmp_path, "b"))
    assert _files(tmp_path / "a") == _files(tmp_path / "b")
    auto = train(_opts(tmp_path, "c", horizon="auto"))
    rows = read_csv(tmp_path / "c" / "proxies.csv")
    assert rows[0]["horizon"] == "1" and rows[0]["eps_pi"] == "nan"  # no eps_pi at the first point: N stays 1
    assert all(r["horizon"] == r["argmin_C_prime"] for r in rows[1:]) and 1 <= int(rows[-1]["horizon"]) <= 6
    assert auto["steps"] == 900
