"""CartPole classical baseline: LinearMPC on the upright linearisation balances (few episodes; 100 in measure.py)."""

import control
import numpy as np
import pytest

from mpc_bridge.adapters import PolicyController
from mpc_bridge.dynamics import cartpole
from mpc_bridge.evaluation import evaluate
from studies.baselines.cartpole import (
    CartPoleMPCSettings,
    balanced_full_episode,
    evaluate_cartpole_baseline,
    make_cartpole_mpc,
)


def test_bang_bang_mpc_balances_cartpole_v1():
    res = evaluate_cartpole_baseline(episodes=3, seed=0)
    assert list(res.returns) == [500.0, 500.0, 500.0]
    assert res.summary()["success_rate"] == 1.0
    assert res.summary()["compute_ms_median"] > 0
    # the same bang-bang map on a zero force (always +10 N) falls within a few dozen steps
    push = evaluate(PolicyController(lambda x: 1), "CartPole-v1", episodes=3, seed=0, success_fn=balanced_full_episode)
    assert np.all(push.returns < 100) and push.summary()["success_rate"] == 0.0


def test_continuous_force_mpc_balances():
    res = evaluate_cartpole_baseline(episodes=2, seed=1, env_id="mpc_bridge/CartPoleContinuous-v0")
    assert list(res.returns) == [500.0, 500.0]


def test_first_input_is_lqr_gain_when_unsaturated():
    s = CartPoleMPCSettings()
    ctrl = make_cartpole_mpc(s, env_id="mpc_bridge/CartPoleContinuous-v0")
    A, B = cartpole.linearize()
    K, _, _ = control.dlqr(A, B, np.diag(s.state_weights), np.array([[s.input_weight]]))
    x = np.array([0.01, -0.02, 0.01, 0.02])
    u = ctrl.act(x.astype(np.float32))
    np.testing.assert_allclose(ctrl.last_input, -K @ x, atol=1e-4)
    assert u.dtype == np.float32


def test_bad_settings():
    with pytest.raises(ValueError, match="state_weights"):
        CartPoleMPCSettings(state_weights=(1.0, 1.0))
    with pytest.raises(ValueError, match="solver must be one of"):
        CartPoleMPCSettings(solver="gurobi")
    with pytest.raises(ValueError, match="env_id must be one of"):
        make_cartpole_mpc(env_id="CartPole-v0")
    with pytest.raises(TypeError):
        evaluate_cartpole_baseline(episodes=1, bogus=True)
