"""Pendulum classical baselines: upright LinearMPC, multi-start NMPC and SL-MPC swing-ups (few episodes)."""

import numpy as np
import pytest

from mpc_bridge.adapters import PolicyController
from mpc_bridge.dynamics import pendulum
from mpc_bridge.evaluation import evaluate
from studies.baselines import measure
from studies.baselines.pendulum import (
    Z_REF,
    PendulumMPCSettings,
    evaluate_pendulum_baseline,
    make_swingup_nmpc,
    near_upright_options,
    plan_cost,
)


def zero_torque(episodes, options=None):
    ctrl = PolicyController(lambda x: np.zeros(1, dtype=np.float32))
    return evaluate(ctrl, "Pendulum-v1", episodes=episodes, seed=0, options=options).returns


def test_linear_mpc_holds_upright_from_near_upright_starts():
    res = evaluate_pendulum_baseline("linear-upright", episodes=5, seed=0)
    assert res.summary()["success_rate"] == 1.0
    assert np.all(res.returns > -2.0)
    # from the same starts, zero torque falls over (-500 and worse)
    assert np.all(zero_torque(5, near_upright_options()) < -400)


def test_nmpc_swings_up_from_the_env_distribution():
    res = evaluate_pendulum_baseline("nmpc-swingup", episodes=3, seed=0)
    assert res.summary()["success_rate"] == 1.0
    assert res.returns.mean() > -350  # measured -268 on these 3 starts (two from near the bottom)
    assert np.all(res.returns > zero_torque(3) + 500)


def test_slmpc_swings_up_from_the_env_distribution():
    res = evaluate_pendulum_baseline("slmpc-swingup", episodes=3, seed=0)
    # measured -371, -259, -125 on these starts; successive linearisation is local and can stall elsewhere
    assert res.summary()["success_rate"] == 1.0
    assert res.returns.mean() > -400
    assert np.all(res.returns > zero_torque(3) + 500)


def test_multistart_keeps_the_cheapest_candidate():
    ctrl = make_swingup_nmpc(PendulumMPCSettings(horizon=30))
    ctrl.reset()
    obs = pendulum.state_to_obs(np.array([2.5, 0.0]))
    ctrl.act(obs)
    assert len(ctrl.last_scores) == 3
    assert ctrl.active == int(np.argmin(ctrl.last_scores))


def test_plan_cost_by_hand():
    G = np.diag([1.0, 1.0, 0.1])
    E = np.array([[0.001]])
    P = np.zeros((3, 3))
    # upright and at rest with zero torque: zero cost
    assert plan_cost(Z_REF, np.zeros((5, 1)), G, E, P) == 0.0
    # one step from theta = pi/2 at rest, u = 1: stage 2 (1 - cos) = 2, plus 0.001, plus terminal 0
    assert plan_cost(np.array([0.0, 1.0, 0.0]), np.ones((1, 1)), G, E, P) == pytest.approx(2.001)


def test_bad_settings():
    with pytest.raises(ValueError, match="guesses"):
        PendulumMPCSettings(guesses=(3.0,))
    with pytest.raises(ValueError, match="horizon"):
        PendulumMPCSettings(horizon=0)
    with pytest.raises(ValueError, match="method must be one of"):
        evaluate_pendulum_baseline("lqr", episodes=1)


def test_measure_script_writes_table(tmp_path, capsys):
    assert measure.main(["--episodes", "1", "--only", "pendulum-upright", "cartpole", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "baselines.md").read_text()
    assert "LinearMPC near upright" in table and "LinearMPC (bang-bang)" in table
    assert "python -m studies.baselines.measure" in table
    assert (tmp_path / "baselines.csv").read_text().count("\n") == 3
    assert "| label |" in capsys.readouterr().out
