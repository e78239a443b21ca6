"""Known models of CartPole-v1 and Pendulum-v1 against steps of the real envs, AD against finite differences."""

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest

from mpc_bridge.dynamics import cartpole, pendulum


def test_cartpole_step_matches_env_from_random_states():
    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform([-2.4, -3, -0.2, -3], [2.4, 3, 0.2, 3])
        action = int(rng.integers(2))
        env.state = x.copy()
        env.steps_beyond_terminated = None
        obs, _, term, _, _ = env.step(action)
        pred = cartpole.step(x, 10.0 if action == 1 else -10.0)
        np.testing.assert_allclose(pred, env.state, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cartpole.state_to_obs(pred), obs, rtol=0, atol=0)
        assert cartpole.terminated(pred) == term


def test_cartpole_batched_and_casadi_agree():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 4)) * 0.3
    u = rng.uniform(-10, 10, size=(50, 1))
    batched = cartpole.step(x, u)
    F = cartpole.casadi_functions()["F"]
    for i in range(50):
        np.testing.assert_allclose(np.array(F(x[i], u[i])).ravel(), batched[i], atol=1e-14)
    # the discrete step is explicit Euler of the continuous model
    np.testing.assert_allclose(batched, x + cartpole.TAU * cartpole.dynamics(x, u), atol=1e-14)
    sym = cartpole.step(ca.SX.sym("x", 4), ca.SX.sym("u"))
    assert isinstance(sym, ca.SX) and sym.shape == (4, 1)


def central_difference(f, x0, u0, eps=1e-6):
    n, m = x0.size, u0.size
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    for i in range(n):
        d = np.zeros(n)
        d[i] = eps
        A[:, i] = (f(x0 + d, u0) - f(x0 - d, u0)) / (2 * eps)
    for j in range(m):
        d = np.zeros(m)
        d[j] = eps
        B[:, j] = (f(x0, u0 + d) - f(x0, u0 - d)) / (2 * eps)
    return A, B


@pytest.mark.parametrize("module", [cartpole, pendulum])
def test_linearisation_matches_finite_differences(module):
    x0, u0 = module.upright()
    A, B = module.linearize()
    step = (lambda x, u: pendulum.step(x, u, clip=False)) if module is pendulum else module.step
    Afd, Bfd = central_difference(step, x0, u0)
    np.testing.assert_allclose(A, Afd, atol=1e-8)
    np.testing.assert_allclose(B, Bfd, atol=1e-8)
    Ac, Bc = module.linearize(discrete=False)
    Acf, Bcf = central_difference(module.dynamics, x0, u0)
    np.testing.assert_allclose(Ac, Acf, atol=1e-7)
    np.testing.assert_allclose(Bc, Bcf, atol=1e-7)
    # away from the equilibrium too
    rng = np.random.default_rng(2)
    x1 = rng.normal(size=x0.size) * 0.3
    u1 = rng.normal(size=u0.size) * 0.5
    A1, B1 = module.linearize(x1, u1)
    A1f, B1f = central_difference(step, x1, u1)
    np.testing.assert_allclose(A1, A1f, atol=1e-8)
    np.testing.assert_allclose(B1, B1f, atol=1e-8)


def test_pendulum_linearisation_by_hand():
    dt = 0.05
    A, B = pendulum.linearize()
    np.testing.assert_allclose(A, [[1 + 15 * dt**2, dt], [15 * dt, 1]], atol=1e-15)
    np.testing.assert_allclose(B, [[3 * dt**2], [3 * dt]], atol=1e-15)
    Ac, Bc = pendulum.linearize(discrete=False)
    np.testing.assert_allclose(Ac, [[0, 1], [15, 0]])
    np.testing.assert_allclose(Bc, [[0], [3]])


def test_cartpole_linearisation_by_hand():
    # upright: theta_acc = (g th - F/M_t) / (l (4/3 - m_p/M_t)), x_acc = F/M_t - m_p l theta_acc / M_t
    Mt, mp, l, g = 1.1, 0.1, 0.5, 9.8
    den = l * (4 / 3 - mp / Mt)
    Ac, Bc = cartpole.linearize(discrete=False)
    np.testing.assert_allclose(Ac[3, 2], g / den)
    np.testing.assert_allclose(Bc[3, 0], -1 / (Mt * den))
    np.testing.assert_allclose(Ac[1, 2], -mp * l * g / den / Mt)
    np.testing.assert_allclose(Bc[1, 0], 1 / Mt + mp * l / (Mt**2 * den))


def test_pendulum_step_and_reward_match_env_from_random_states():
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for k in range(300):
        x = rng.uniform([-3 * np.pi, -8.0], [3 * np.pi, 8.0])
        u = rng.uniform(-3.0, 3.0, size=1)  # out-of-range torques too: the env clips them
        env.state = x.copy()
        obs, r, _, _, _ = env.step(u)
        np.testing.assert_allclose(pendulum.step(x, u), env.state, rtol=0, atol=1e-12)
        assert pendulum.reward(x, u) == pytest.approx(r, abs=1e-12)
        np.testing.assert_allclose(pendulum.state_to_obs(env.state), obs, atol=0)
        # observation -> state recovers the normalised angle (float32 observation: ~1e-6)
        st = pendulum.obs_to_state(obs)
        wrapped = pendulum.angle_normalize(st[0] - env.state[0])  # equal modulo 2 pi
        assert abs(wrapped) < 2e-6
        assert st[1] == pytest.approx(env.state[1], abs=1e-5)
        if k == 0:
            # CasADi version of the clipped step and the reward agree too
            fns = pendulum.casadi_functions(clip=True)
            np.testing.assert_allclose(np.array(fns["F"](x, u)).ravel(), env.state, atol=1e-12)
            assert float(fns["r"](x, u)) == pytest.approx(r, abs=1e-12)


def test_pendulum_speed_clipping_is_modelled():
    x = np.array([np.pi / 2, 7.9])
    nxt = pendulum.step(x, 2.0)
    assert nxt[1] == 8.0
    assert pendulum.step(x, 2.0, clip=False)[1] > 8.0


def test_angle_normalize_casadi_matches_numpy():
    th = np.linspace(-10, 10, 41)
    f = ca.Function("an", [s := ca.SX.sym("t")], [pendulum.angle_normalize(s)])
    np.testing.assert_allclose([float(f(t)) for t in th], pendulum.angle_normalize(th), atol=1e-12)


def test_bad_shapes():
    with pytest.raises(ValueError, match="x must have shape"):
        cartpole.step(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="u must have shape"):
        pendulum.step(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="obs must have shape"):
        pendulum.obs_to_state(np.zeros(2))
    with pytest.raises(ValueError, match="x0 must have shape"):
        cartpole.linearize(np.zeros(2))


def test_pendulum_observation_coordinate_step_matches_env():
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.uniform([-np.pi, -8.0], [np.pi, 8.0])
        u = rng.uniform(-3.0, 3.0, size=1)
        env.state = x.copy()
        env.step(u)
        z = np.array([np.cos(x[0]), np.sin(x[0]), x[1]])
        expect = np.array([np.cos(env.state[0]), np.sin(env.state[0]), env.state[1]])
        np.testing.assert_allclose(pendulum.step_obs(z, u), expect, rtol=0, atol=1e-12)
    sym = pendulum.step_obs(ca.SX.sym("z", 3), ca.SX.sym("u"), clip=False)
    assert sym.shape == (3, 1)


# ------------------------------------------------------------------ torch branch (batched, differentiable)
def _env_steps(env_id, states, actions):
    """One real env step from each state: ``(next states, observations, rewards)``."""
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    nxt, obs, rew = [], [], []
    for x, a in zip(states, actions):
        env.state = np.array(x, dtype=float)
        if hasattr(env, "steps_beyond_terminated"):
            env.steps_beyond_terminated = None
        o, r, *_ = env.step(a)
        nxt.append(np.array(env.state, dtype=float))
        obs.append(o)
        rew.append(r)
    return np.array(nxt), np.array(obs), np.array(rew)


def test_torch_pendulum_matches_one_env_step_on_a_batch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(4)
    x = rng.uniform([-3 * np.pi, -8.0], [3 * np.pi, 8.0], size=(64, 2))
    u = rng.uniform(-3.0, 3.0, size=(64, 1))  # beyond the bound too: clipped as the env does
    nxt, obs, rew = _env_steps("Pendulum-v1", x, u)
    xt, ut = torch.tensor(x), torch.tensor(u)
    out = pendulum.step(xt, ut)
    assert isinstance(out, torch.Tensor) and out.shape == (64, 2) and out.dtype == torch.float64
    np.testing.assert_allclose(out.numpy(), nxt, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pendulum.reward(xt, ut).numpy(), rew, rtol=0, atol=1e-12)
    # observation coordinates, float32 as a learned-model rollout has them
    z = torch.tensor(pendulum.state_to_obs(x))
    zn = pendulum.step_obs(z, torch.tensor(u, dtype=torch.float32))
    assert zn.dtype == torch.float32 and zn.shape == (64, 3)
    np.testing.assert_allclose(zn.numpy(), obs, atol=2e-5)
    np.testing.assert_allclose(pendulum.reward_obs(z, torch.tensor(u, dtype=torch.float32)).numpy(), rew,
                               rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(pendulum.obs_to_state(z.double()).numpy()[:, 1], x[:, 1], atol=1e-6)
    np.testing.assert_allclose(pendulum.state_to_obs(torch.tensor(nxt)).numpy(), obs, atol=1e-6)
    # angle_normalize in torch is the env's
    np.testing.assert_allclose(pendulum.angle_normalize(xt[:, 0]).numpy(), pendulum.angle_normalize(x[:, 0]),
                               atol=1e-12)


def test_torch_cartpole_matches_one_env_step_on_a_batch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(5)
    x = rng.uniform([-2.4, -3, -0.2, -3], [2.4, 3, 0.2, 3], size=(64, 4))
    a = rng.integers(2, size=64)
    nxt, obs, _ = _env_steps("CartPole-v1", x, a)
    force = torch.tensor(np.where(a == 1, 10.0, -10.0)[:, None])
    out = cartpole.step(torch.tensor(x), force)
    assert isinstance(out, torch.Tensor) and out.shape == (64, 4)
    np.testing.assert_allclose(out.numpy(), nxt, rtol=0, atol=1e-12)
    term = cartpole.terminated(out)
    assert isinstance(term, torch.Tensor) and term.dtype == torch.bool
    np.testing.assert_array_equal(term.numpy(), cartpole.terminated(nxt))
    # a python-float force broadcasts onto a float32 batch and keeps its dtype
    out32 = cartpole.step(torch.tensor(x, dtype=torch.float32), 10.0)
    assert out32.dtype == torch.float32
    np.testing.assert_allclose(out32.numpy(), cartpole.step(x, 10.0), atol=1e-5)


@pytest.mark.parametrize("module", [cartpole, pendulum])
def test_torch_autograd_jacobian_is_the_casadi_linearisation(module):
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(6)
    x0 = rng.normal(size=module.STATE_DIM) * 0.3
    u0 = rng.normal(size=1) * 0.5
    step = (lambda x, u: module.step(x, u, clip=False)) if module is pendulum else module.step
    Ja, Jb = torch.autograd.functional.jacobian(step, (torch.tensor(x0), torch.tensor(u0)))
    A, B = module.linearize(x0, u0)
    np.testing.assert_allclose(Ja.numpy(), A, atol=1e-12)
    np.testing.assert_allclose(Jb.numpy(), B, atol=1e-12)


def test_parameters_reproduce_a_scaled_env():
    # numpy and torch branches with params read from the scaled env itself (the mismatch study's plant)
    torch = pytest.importorskip("torch")
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    env.m, env.l = 1.5, 0.7
    x = np.array([0.4, -1.0])
    env.state = x.copy()
    env.step(np.array([1.2]))
    np.testing.assert_allclose(pendulum.step(x, 1.2, params=env), env.state, atol=1e-12)
    np.testing.assert_allclose(pendulum.step(torch.tensor(x), 1.2, params={"m": 1.5, "l": 0.7}).numpy(), env.state,
                               atol=1e-12)
    A, B = pendulum.linearize(params={"m": 1.5, "l": 0.7})
    np.testing.assert_allclose(B, [[3 / (1.5 * 0.49) * 0.05**2], [3 / (1.5 * 0.49) * 0.05]], atol=1e-15)
    cp = gym.make("CartPole-v1").unwrapped
    cp.reset(seed=0)
    cp.masspole, cp.length = 0.5, 1.0
    cp.total_mass, cp.polemass_length = cp.masspole + cp.masscart, cp.masspole * cp.length
    xc = np.array([0.0, 0.2, 0.05, -0.1])
    cp.state = xc.copy()
    cp.step(0)
    np.testing.assert_allclose(cartpole.step(xc, -10.0, params=cp), cp.state, atol=1e-12)
    with pytest.raises(ValueError, match=r"params has unknown key\(s\) \['mass'\]"):
        cartpole.step(xc, 1.0, params={"mass": 2.0})


def test_dynamics_import_no_torch():
    import subprocess
    import sys

    code = "import sys, mpc_bridge.dynamics.pendulum, mpc_bridge.dynamics.cartpole; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
