"""The evaluation harness and the controller adapters, on real envs."""

import time

import gymnasium as gym
import numpy as np
import pytest

import mpc_bridge  # noqa: F401
from mpc_bridge.adapters import Affine, BangBang, ClipToBox, Compose, PolicyController
from mpc_bridge.controller import Controller
from mpc_bridge.dynamics import cartpole
from mpc_bridge.evaluation import DEFAULT_STEP_CAP, episode_seed, evaluate, markdown_table
from mpc_bridge.io import read_csv, write_csv
from mpc_bridge.lq import LQProblem

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
G = np.diag([1.0, 0.5])
E = np.array([[0.1]])
LQ = {"A": A, "B": B, "G": G, "E": E}


class RandomController:
    """Seeded random actions in a space: the result depends on the seeds the harness passes."""

    def __init__(self, space):
        self.space = space
        self.seeds = []

    def reset(self, seed=None):
        self.seeds.append(seed)
        self.space.seed(seed)

    def act(self, obs):
        return self.space.sample()


def test_deterministic_for_a_seed_and_seeds_reach_env_and_controller():
    env = gym.make("CartPole-v1")
    c = RandomController(env.action_space)
    r1 = evaluate(c, env, episodes=5, seed=3)
    r2 = evaluate(c, env, episodes=5, seed=3)
    r3 = evaluate(c, env, episodes=5, seed=4)
    np.testing.assert_array_equal(r1.returns, r2.returns)
    np.testing.assert_array_equal(r1.lengths, r2.lengths)
    assert not np.array_equal(r1.returns, r3.returns)
    assert c.seeds[:5] == [episode_seed(3, i) for i in range(5)]
    assert len(set(c.seeds[:5])) == 5
    # CartPole pays +1 per step: return == length, and a random policy falls (terminated)
    np.testing.assert_array_equal(r1.returns, r1.lengths)
    assert r1.summary()["terminated"] == 5


def test_returns_equal_manual_rollout_with_per_episode_options():
    p = LQProblem(A, B, G, E)
    ctrl = PolicyController(lambda x: -p.gain() @ x)
    starts = [[1.0, 0.0], [0.0, 1.0], [0.5, -0.5]]
    res = evaluate(
        ctrl,
        "mpc_bridge/LinearQuadratic-v0",
        episodes=3,
        env_kwargs={**LQ, "max_steps": 50},
        options=[{"state": s} for s in starts],
        keep_trajectories=True,
    )
    for ep, s0 in zip(res.episodes, starts):
        x, ret = np.array(s0), 0.0
        for _ in range(50):
            u = -p.gain() @ x
            ret += -(x @ G @ x + u @ E @ u)
            x = A @ x + B @ u
        assert ep.ret == pytest.approx(ret, rel=1e-12)
        assert ep.length == 50 and ep.truncated and not ep.terminated and not ep.capped
        assert ep.observations.shape == (51, 2) and ep.actions.shape == (50, 1)
        np.testing.assert_allclose(ep.observations[0], s0)


def test_step_cap_for_env_without_time_limit():
    env = gym.make("CliffWalking-v1")
    assert env.spec.max_episode_steps is None

    class Up:
        def reset(self, seed=None):
            pass

        def act(self, obs):
            return 0  # up: reaches the top row and stays there forever

    res = evaluate(Up(), env, episodes=2, seed=0, max_steps=37)
    assert list(res.lengths) == [37, 37]
    assert all(e.capped and e.truncated and not e.terminated for e in res.episodes)
    assert res.summary()["capped"] == 2
    res = evaluate(Up(), env, episodes=1, seed=0)
    assert res.lengths[0] == 100 != DEFAULT_STEP_CAP  # CliffWalking-v1: its registered step_cap (mpc_bridge.envs)


def test_only_act_is_timed():
    class Slow:
        def reset(self, seed=None):
            time.sleep(0.05)

        def act(self, obs):
            time.sleep(0.003)
            return 1

    res = evaluate(Slow(), "CartPole-v1", episodes=2, seed=0)
    s = res.summary()
    assert s["steps"] == res.lengths.sum()
    assert 3.0 <= s["compute_ms_median"] < 40.0
    assert s["compute_ms_p95"] >= s["compute_ms_median"]


def test_collisions_violations_and_success():
    class CollisionInfo(gym.Wrapper):
        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            info["collision"] = bool(obs[0] > 0.0)
            return obs, r, term, trunc, info

    env = CollisionInfo(gym.make("mpc_bridge/LinearQuadratic-v0", **LQ, max_steps=20))

    class Push:
        def reset(self, seed=None):
            pass

        def act(self, obs):
            return np.array([1.0])

    res = evaluate(
        Push(),
        env,
        episodes=2,
        seed=0,
        options={"state": [0.0, 0.0]},
        violation_fn=lambda obs, info: bool(obs[1] > 1.0),
        success_fn=lambda ep: ep.collisions == 0,
    )
    # with u = 1 from rest: velocity 0.1 k, position 0.005 k^2 (> 0 from the first step)
    assert list(res.collisions) == [20, 20]
    assert list(res.violations) == [10, 10]  # velocity 1.1 .. 2.0 at steps 11..20
    assert list(res.success) == [0.0, 0.0]
    assert res.summary()["episodes_with_collision"] == 2
    assert np.isnan(evaluate(Push(), env, episodes=1, seed=0).summary()["success_rate"])


def test_rows_csv_and_markdown(tmp_path):
    res = evaluate(PolicyController(lambda x: 1), "CartPole-v1", episodes=3, seed=1, label="push-right")
    rows = res.to_rows()
    assert len(rows) == 3 and rows[0]["label"] == "push-right" and rows[0]["return"] == res.returns[0]
    write_csv(tmp_path / "e.csv", rows)
    assert len(read_csv(tmp_path / "e.csv")) == 3
    table = markdown_table([res])
    assert "push-right" in table and table.count("\n") == 3


def test_bad_arguments():
    c = PolicyController(lambda x: 1)
    with pytest.raises(TypeError):
        evaluate(c, "CartPole-v1", episodes=1, bogus=1)
    with pytest.raises(ValueError, match="episodes"):
        evaluate(c, "CartPole-v1", episodes=0)
    with pytest.raises(ValueError, match="Controller protocol"):
        evaluate(lambda obs: 1, "CartPole-v1", episodes=1)
    with pytest.raises(ValueError, match="options must be"):
        evaluate(c, "CartPole-v1", episodes=2, options=[None])
    with pytest.raises(ValueError, match="env_kwargs"):
        evaluate(c, gym.make("CartPole-v1"), episodes=1, env_kwargs={"x": 1})


def test_adapters():
    bb = BangBang()
    assert (bb(3.2), bb(-0.1), bb(np.array([0.0]))) == (1, 0, 1)
    assert BangBang(tie="low")(0.0) == 0
    with pytest.raises(ValueError, match="one finite force"):
        bb(np.array([1.0, 2.0]))
    clip = ClipToBox(gym.spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32))
    out = clip(np.array([5.0]))
    assert out.dtype == np.float32 and out[0] == 2.0
    with pytest.raises(ValueError, match="low must be <= high"):
        ClipToBox([1.0], [0.0])
    assert Compose(Affine(2.0, 1.0), ClipToBox([-2.0], [2.0]))(np.array([3.0]))[0] == 2.0

    class Policy:
        def __init__(self):
            self.resets = []

        def reset(self, seed=None):
            self.resets.append(seed)

        def control(self, x):
            return np.array([-x[2] * 100.0])

    pol = Policy()
    ctrl = PolicyController(pol, obs_to_state=cartpole.obs_to_state, action_map=BangBang())
    assert isinstance(ctrl, Controller)
    ctrl.reset(seed=7)
    assert pol.resets == [7]
    assert ctrl.act(np.array([0, 0, 0.1, 0], dtype=np.float32)) == 0
    np.testing.assert_allclose(ctrl.last_input, [-10.0])
    with pytest.raises(TypeError):
        PolicyController(pol, bogus=1)
    with pytest.raises(ValueError, match="policy must be callable"):
        PolicyController(3)

