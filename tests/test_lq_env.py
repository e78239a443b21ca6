"""mpc_bridge/LinearQuadratic-v0: check_env, the step against s' = As + Ba, bounds, truncation, ground truth."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpc_bridge  # noqa: F401  (registers the envs)
from mpc_bridge.lq import LQProblem

ID = "mpc_bridge/LinearQuadratic-v0"
A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
G = np.diag([1.0, 0.5])
E = np.array([[0.1]])


def make(**kw):
    return gym.make(ID, A=A, B=B, G=G, E=E, **kw)


@pytest.mark.parametrize(
    "kw",
    [{}, {"u_min": -1.0, "u_max": 1.0, "x_min": -3.0, "x_max": 3.0}, {"x_min": -3, "x_max": 3, "state_bounds": "clip"}],
)
def test_check_env(kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite / non-normalised Box warnings are expected
        check_env(make(**kw).unwrapped, skip_render_check=True)


def test_step_is_linear_dynamics_with_quadratic_reward():
    env = make()
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(obs, info["state"])
    rng = np.random.default_rng(0)
    s = obs.copy()
    for _ in range(10):
        a = rng.normal(size=1)
        nxt, r, term, trunc, _ = env.step(a)
        np.testing.assert_allclose(nxt, A @ s + B @ a, rtol=1e-14)
        assert r == pytest.approx(-(s @ G @ s + a @ E @ a), rel=1e-14)
        assert not term and not trunc
        s = nxt
    assert isinstance(env.unwrapped.problem, LQProblem)
    assert obs.dtype == np.float64


def test_lqr_return_equals_minus_x0_P_x0():
    env = make(max_steps=2000)
    obs, _ = env.reset(options={"state": [1.0, -0.5]})
    p = env.unwrapped.problem
    K = p.gain()
    ret, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(-K @ obs)
        ret += r
        done = term or trunc
    assert trunc and not term
    assert ret == pytest.approx(p.v_star(np.array([1.0, -0.5])), rel=1e-9)


def test_truncation_is_not_termination():
    env = make(max_steps=5)
    env.reset(seed=0)
    for k in range(5):
        _, _, term, trunc, _ = env.step(np.zeros(1))
        assert not term
        assert trunc == (k == 4)
    assert env.spec.max_episode_steps is None  # the env truncates itself


def test_state_bounds_terminate_and_clip():
    env = make(x_min=-1.0, x_max=1.0)
    env.reset(options={"state": [0.95, 1.0]})
    nxt, _, term, trunc, info = env.step(np.zeros(1))
    assert term and not trunc and info["violation"]
    assert nxt[0] == pytest.approx(1.05)  # returned as is
    env = make(x_min=-1.0, x_max=1.0, state_bounds="clip")
    env.reset(options={"state": [0.95, 1.0]})
    nxt, _, term, _, info = env.step(np.zeros(1))
    assert not term and info["violation"]
    np.testing.assert_allclose(nxt, [1.0, 1.0])


def test_action_clipping_and_bad_actions():
    env = make(u_min=-1.0, u_max=1.0)
    env.reset(options={"state": [0.0, 0.0]})
    nxt, r, _, _, info = env.step(np.array([5.0]))
    assert info["action_clipped"] and info["action"][0] == 1.0
    np.testing.assert_allclose(nxt, B[:, 0])
    assert r == pytest.approx(-0.1)  # reward of the applied (clipped) action
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan]))


def test_initial_distribution_and_seeding():
    env = make(init_low=[-0.1, 2.0], init_high=[0.1, 3.0])
    o1, _ = env.reset(seed=11)
    o2, _ = env.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    starts = np.array([env.reset(seed=k)[0] for k in range(200)])
    assert np.all(starts[:, 0] >= -0.1) and np.all(starts[:, 0] <= 0.1)
    assert np.all(starts[:, 1] >= 2.0) and np.all(starts[:, 1] <= 3.0)
    env = make(init_fn=lambda rng: rng.normal(size=2) + 10)
    o, _ = env.reset(seed=0)
    assert np.all(o > 5)


def test_bad_arguments():
    with pytest.raises(ValueError, match="x_min must be <= x_max"):
        make(x_min=1.0, x_max=-1.0)
    with pytest.raises(ValueError, match="state_bounds must be one of"):
        make(state_bounds="bounce")
    with pytest.raises(ValueError, match="max_steps"):
        make(max_steps=0)
    with pytest.raises(ValueError, match="E must be positive definite"):
        gym.make(ID, A=A, B=B, G=G, E=np.zeros((1, 1)))
    with pytest.raises(ValueError, match="u_min must have shape"):
        make(u_min=[-1.0, -1.0])
    with pytest.raises(TypeError):
        make(bogus=1)
    env = make()
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"stat": [0, 0]})
