"""mpc_bridge/CartPoleContinuous-v0: check_env, equality with CartPole-v1 for +-10 N, clipping, time limit."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpc_bridge  # noqa: F401
from mpc_bridge.dynamics import cartpole
from mpc_bridge.lq import LQProblem

ID = "mpc_bridge/CartPoleContinuous-v0"


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_check_env():
    check_env(gym.make(ID).unwrapped, skip_render_check=True)


def test_same_trajectory_as_cartpole_v1_for_bang_bang_forces():
    cont, disc = gym.make(ID), gym.make("CartPole-v1")
    o1, _ = cont.reset(seed=5)
    o2, _ = disc.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    for _ in range(100):
        a = int(rng.integers(2))
        o1, r1, t1, tr1, _ = cont.step(np.array([10.0 if a else -10.0], dtype=np.float32))
        o2, r2, t2, tr2, _ = disc.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, tr1) == (r2, t2, tr2)
        if t1:
            break


def test_force_clipping_and_bad_actions():
    env = gym.make(ID)
    env.reset(seed=0)
    state = env.unwrapped.state.copy()
    _, _, _, _, info = env.step(np.array([25.0]))
    assert info["force"] == 10.0
    np.testing.assert_allclose(env.unwrapped.state, cartpole.step(state, 10.0))
    with pytest.raises(ValueError, match="shape"):
        env.unwrapped.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        env.unwrapped.step(np.array([np.inf]))


def test_lqr_balances_for_500_steps_then_truncates():
    A, B = cartpole.linearize()
    K = LQProblem(A, B, np.diag([1.0, 1.0, 10.0, 1.0]), np.array([[0.1]])).gain()
    env = gym.make(ID)
    obs, _ = env.reset(seed=1)
    steps, ret = 0, 0.0
    while True:
        u = np.clip(-K @ cartpole.obs_to_state(obs), -10, 10).astype(np.float32)
        obs, r, term, trunc, _ = env.step(u)
        steps += 1
        ret += r
        if term or trunc:
            break
    assert steps == 500 and trunc and not term and ret == 500.0
