"""linear_mpc.identification against truths: a known linear system, the OLS error law, the real Pendulum-v1 and
CartPole physics, and pysindy's own prediction for the CasADi export."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import mpc_bridge  # noqa: F401  (registers the mpc_bridge/ envs)
from linear_mpc.identification import fit_linear, fit_sindy
from mpc_bridge.dynamics import cartpole, pendulum
from mpc_bridge.envs import env_spec


def _linear_system(seed: int = 0, n: int = 4, m: int = 2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) * 0.4
    B = rng.normal(size=(n, m))
    c = rng.normal(size=n)
    return A, B, c, rng


def test_least_squares_recovers_a_known_affine_system_exactly():
    A, B, c, rng = _linear_system()
    X = rng.normal(size=(200, 4))
    U = rng.normal(size=(200, 2))
    model = fit_linear(X, U, X @ A.T + U @ B.T + c)
    assert np.abs(model.A - A).max() < 1e-10
    assert np.abs(model.B - B).max() < 1e-10
    assert np.abs(model.c - c).max() < 1e-10
    assert model.rank == 7 and model.samples == 200
    assert np.abs(model.predict(X[:3], U[:3]) - (X[:3] @ A.T + U[:3] @ B.T + c)).max() < 1e-10


def test_least_squares_without_the_affine_term_is_biased_by_it_and_exact_without_it():
    A, B, c, rng = _linear_system(1)
    X = rng.normal(size=(100, 4))
    U = rng.normal(size=(100, 2))
    exact = fit_linear(X, U, X @ A.T + U @ B.T, affine=False)
    assert np.abs(exact.A - A).max() < 1e-10 and np.all(exact.c == 0)
    biased = fit_linear(X, U, X @ A.T + U @ B.T + c, affine=False)
    assert np.abs(biased.A - A).max() > 1e-3  # the constant leaks into A and B when it is not modelled


def test_noisy_least_squares_errors_follow_the_ols_law():
    """Equation-error noise of std sigma: the estimate is unbiased with covariance sigma^2 (Phi'Phi)^-1."""
    A, B, c, rng = _linear_system(2)
    T, sigma = 2000, 0.05
    X = rng.normal(size=(T, 4))
    U = rng.normal(size=(T, 2))
    Xn = X @ A.T + U @ B.T + c + sigma * rng.normal(size=(T, 4))
    model = fit_linear(X, U, Xn)
    Phi = np.hstack([X, U, np.ones((T, 1))])
    se_true = sigma * np.sqrt(np.diag(np.linalg.inv(Phi.T @ Phi)))  # closed form, known sigma
    assert np.allclose(model.residual_std, sigma, rtol=0.1)
    assert np.allclose(model.stderr, se_true[None, :], rtol=0.1)
    z = (np.hstack([model.A, model.B, model.c[:, None]]) - np.hstack([A, B, c[:, None]])) / se_true[None, :]
    assert np.abs(z).max() < 5.0
    assert 0.6 < np.sqrt(np.mean(z**2)) < 1.4  # 28 standardised errors: their RMS is about 1


def _pendulum_transitions(steps: int, seed: int, **factors: float):
    env = gym.make("Pendulum-v1")
    if factors:
        env = env_spec("Pendulum-v1").scale(env, **factors)
    rng = np.random.default_rng(seed)
    X, U, Xn = [], [], []
    obs, _ = env.reset(seed=seed)
    for k in range(steps):
        a = rng.uniform(-2.0, 2.0, 1).astype(np.float32)
        nxt, _, term, trunc, _ = env.step(a)
        x, x2 = pendulum.obs_to_state(obs), pendulum.obs_to_state(nxt)
        d = x2 - x
        d[0] = pendulum.angle_normalize(d[0])
        X.append(x)
        U.append(a.astype(float))
        Xn.append(x + d)
        obs = nxt
        if term or trunc:
            obs, _ = env.reset(seed=seed + k + 1)
    env.close()
    return np.array(X), np.array(U), np.array(Xn)


@pytest.fixture(scope="module")
def pendulum_data():
    return _pendulum_transitions(1000, 0)


def test_sindy_recovers_the_pendulum_terms_from_the_real_env(pendulum_data):
    """Pendulum-v1: theta_dot' = theta_dot + dt (3g/(2l) sin theta + 3/(m l^2) u), theta' = theta + dt theta_dot'."""
    model = fit_sindy(*pendulum_data, angles=[0])
    dt, g, m, length = pendulum.DT, pendulum.GRAVITY, 1.0, 1.0
    terms = model.terms()
    assert set(terms[1]) == {"sin(1 x0)", "u0"}, terms[1]  # nothing else survives the threshold
    assert terms[1]["sin(1 x0)"] / dt == pytest.approx(3 * g / (2 * length), rel=0.02)
    assert terms[1]["u0"] / dt == pytest.approx(3 / (m * length**2), rel=0.02)
    assert set(terms[0]) == {"x1", "sin(1 x0)", "u0"}, terms[0]
    assert terms[0]["x1"] == pytest.approx(dt, rel=0.02)
    assert terms[0]["sin(1 x0)"] == pytest.approx(dt**2 * 3 * g / 2, rel=0.02)


def test_sindy_sees_the_mass_of_a_scaled_pendulum():
    """The mismatch hook scales m: the identified torque gain follows 3/(m l^2) (m x 1.5 -> 2)."""
    model = fit_sindy(*_pendulum_transitions(1000, 3, m=1.5), angles=[0])
    assert model.terms()[1]["u0"] / pendulum.DT == pytest.approx(3 / 1.5, rel=0.02)


def test_casadi_export_is_the_model_pysindy_fitted(pendulum_data):
    X, U, _ = pendulum_data
    model = fit_sindy(*pendulum_data, angles=[0], threshold=0.0)  # every feature kept: all must export
    F = model.casadi_function()
    rng = np.random.default_rng(5)
    xs = rng.uniform([-np.pi, -8], [np.pi, 8], size=(40, 2))
    us = rng.uniform(-2, 2, size=(40, 1))
    ours = np.array([np.asarray(F(x, u)).ravel() for x, u in zip(xs, us)])
    theirs = xs + model.sindy.predict(xs, u=us)  # pysindy's own prediction of the change
    assert np.abs(ours - theirs).max() < 1e-10
    assert np.abs(model.predict(xs, us) - theirs).max() < 1e-10


def test_least_squares_near_upright_cartpole_matches_the_known_jacobians():
    """Small excitations about upright on the continuous-force env: (A, B) are the Euler step's Jacobians."""
    env = gym.make("mpc_bridge/CartPoleContinuous-v0")
    rng = np.random.default_rng(0)
    X, U, Xn = [], [], []
    for ep in range(40):
        obs, _ = env.reset(seed=ep)
        for _ in range(10):
            u = rng.uniform(-0.5, 0.5, 1).astype(np.float32)
            nxt, _, term, _, _ = env.step(u)
            X.append(cartpole.obs_to_state(obs))
            U.append(u.astype(float))
            Xn.append(cartpole.obs_to_state(nxt))
            obs = nxt
            if term:
                break
    env.close()
    model = fit_linear(np.array(X), np.array(U), np.array(Xn))
    A, B = cartpole.linearize()
    assert np.abs(model.A - A).max() < 5e-3
    assert np.abs(model.B - B).max() < 5e-4
    assert np.abs(model.c).max() < 1e-3


def test_bad_input_is_named():
    X = np.zeros((5, 2))
    with pytest.raises(ValueError, match="X_next"):
        fit_linear(X, np.zeros((5, 1)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="U must have one row"):
        fit_linear(X, np.zeros((4, 1)), X)
    with pytest.raises(ValueError, match="angles"):
        fit_sindy(X, np.zeros(5), X, angles=[3])
    with pytest.raises(ValueError, match="finite"):
        fit_linear(np.full((5, 2), np.nan), np.zeros(5), X)
    with pytest.raises(TypeError):
        fit_linear(X, np.zeros(5), X, ridge=1.0)
