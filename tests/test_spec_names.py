"""The names that acceptance checks call (SPEC section 11), called exactly as written there."""

import csv
import json

import control
import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg
import torch

import mpc_bridge  # noqa: F401  (registers the envs)
from learned_mpc.planner import LearnedMPC
from learned_mpc.targets import multistep_loss, multistep_targets
from linear_mpc import InfeasibleError, LinearMPC, discretize
from studies.cli import main

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
G, E = np.eye(2), np.array([[0.1]])


def test_linear_mpc_signature_result_and_errors():
    mpc = LinearMPC((A, B), G, E, 10, P="dare", x_min=[-5, -5], x_max=[5, 5], u_min=-1, u_max=1, solver="osqp")
    res = mpc.solve(np.array([1.0, 0.0]))
    assert res.u.shape == (10, 1) and res.x.shape == (11, 2)
    assert np.isfinite(res.cost) and res.solve_time > 0 and isinstance(res.status, str)
    np.testing.assert_allclose(mpc.control(np.array([1.0, 0.0])), res.u[0], atol=1e-6)
    # the cost is reported in the convention J = sum x'Gx + u'Eu + x_N'P x_N (no 1/2)
    P = scipy.linalg.solve_discrete_are(A, B, G, E)
    J = sum(x @ G @ x + u @ E @ u for x, u in zip(res.x[:-1], res.u)) + res.x[-1] @ P @ res.x[-1]
    assert res.cost == pytest.approx(J, rel=1e-6)
    sys = control.ss(A, B, np.eye(2), 0, dt=0.1)
    np.testing.assert_allclose(LinearMPC(sys, G, E, 10, P="dare").control(np.array([1.0, 0.0])),
                               LinearMPC((A, B), G, E, 10, P="dare").control(np.array([1.0, 0.0])), atol=1e-6)
    with pytest.raises(ValueError, match="E"):
        LinearMPC((A, B), G, -E, 10)
    with pytest.raises(InfeasibleError):
        LinearMPC((A, B), G, E, 10, x_max=[1.0, 0.5], u_min=-0.01, u_max=0.01).solve(np.array([0.9, 2.0]))


def test_discretize_is_exact_zoh():
    Ac, Bc = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    Ad, Bd = discretize(Ac, Bc, 0.1)
    np.testing.assert_allclose(Ad, [[1, 0.1], [0, 1]], atol=1e-14)
    np.testing.assert_allclose(Bd, [[0.005], [0.1]], atol=1e-14)


def test_multistep_targets_and_loss_as_named():
    rewards = torch.tensor([[1.0, 2.0, 3.0]])
    targets, valid = multistep_targets(rewards, torch.tensor([10.0]), 0.5,
                                       terminated=torch.tensor([[False, True, False]]))
    # termination at j = 1: y0 = 1 + 0.5*2, y1 = 2, step 2 invalid
    np.testing.assert_allclose(targets[0, :2].numpy(), [2.0, 2.0])
    assert valid.tolist() == [[True, True, False]]
    q = torch.tensor([[1.0, 1.0, 99.0]])
    assert multistep_loss(q, targets, valid, 0.5).item() == pytest.approx(1.0 + 0.5 * 1.0)


def test_uav_env_overrides_config_info_and_scenarios():
    env = gym.make("mpc_bridge/UAVObstacle-v0", max_steps=25, action_mode="velocity", collision_terminates=True)
    cfg = env.unwrapped.config
    for name in ("obstacle_radius", "uav_radius", "threat_distance", "arrival_distance", "r_a", "r_c", "r_d",
                 "v0", "v_max", "dt", "max_steps", "action_mode", "collision_terminates"):
        assert hasattr(cfg, name), name
    assert cfg.max_steps == 25 and cfg.action_mode == "velocity" and cfg.collision_terminates
    keys = {"uav_position", "obstacle_position", "obstacle_velocity", "goal_position", "start_position",
            "collision", "reached_goal"}
    _, info = env.reset(seed=0, options={"scenario": "test"})
    assert keys <= set(info)
    _, info = env.reset(options={"scenario": 3})
    _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert keys <= set(info)
    from mpc_bridge.envs.uav import evaluation_scenarios

    assert len(evaluation_scenarios(n=20, seed=0)) == 20


def test_linear_quadratic_env_and_planner_as_named():
    env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E)
    s, _ = env.reset(seed=0)
    a = np.array([0.3])
    s2, r, terminated, truncated, _ = env.step(a)
    np.testing.assert_allclose(s2, A @ s + B @ a, atol=1e-6)
    assert r == pytest.approx(-(s @ G @ s + a @ E @ a), rel=1e-5)
    At, Bt, Gt, Et = (torch.tensor(M, dtype=torch.float32) for M in (A, B, G, E))
    P = torch.tensor(scipy.linalg.solve_discrete_are(A, B, G, E), dtype=torch.float32)
    planner = LearnedMPC(lambda s, a: s @ At.T + a @ Bt.T,
                         lambda s, a: -((s @ Gt) * s).sum(-1) - ((a @ Et) * a).sum(-1),
                         lambda s: -((s @ P) * s).sum(-1), 3, gym.spaces.Box(-5.0, 5.0, (1,)),
                         gamma=1.0, method="cem")
    action = planner.act(np.array([1.0, 0.0]))
    assert isinstance(action, np.ndarray) and action.shape == (1,)
    expected = LinearMPC((A, B), G, E, 3, P="dare").control(np.array([1.0, 0.0]))
    assert abs(action[0] - expected[0]) < 0.05


def test_cli_train_outputs(tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--env", "CliffWalking-v1", "--algo", "dyna-mpc", "--horizon", "2", "--episodes", "5",
                 "--seed", "1", "--out", str(out), "--no-progress"]) == 0
    with open(out / "eval.csv") as fh:
        header = next(csv.reader(fh))
    assert header[:4] == ["step", "episode", "eval_return_mean", "eval_return_std"]
    with open(out / "episodes.csv") as fh:
        assert next(csv.reader(fh))[:4] == ["episode", "step", "return", "length"]
    assert json.loads((out / "config.json").read_text())
    assert main(["train", "--env", "CliffWalking-v1", "--algo", "dqn-mpc", "--horizon", "0", "--out",
                 str(tmp_path / "bad")]) == 2
