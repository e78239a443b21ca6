"""The classical UAV baseline (LinearMPC with keep-out half-planes) in the real env."""

import gymnasium as gym
import numpy as np
import pytest

import mpc_bridge  # noqa: F401
from mpc_bridge.controller import Controller
from mpc_bridge.envs.uav import UAVScenario, obstacle_state
from studies.baselines.uav import UAVKeepOutMPC, UAVMPCSettings, evaluate_uav_baseline, path_metrics

ID = "mpc_bridge/UAVObstacle-v0"


def test_succeeds_on_the_evaluation_list_and_the_test_obstacle():
    rows = evaluate_uav_baseline(20)
    evals = [r for r in rows if r["scenario"] != "test"]
    test = rows[-1]
    assert len(evals) == 20 and test["scenario"] == "test"
    assert sum(r["success"] for r in evals) >= 19  # >= 95 %
    assert test["success"] and test["collisions"] == 0 and test["min_clearance"] > 0
    for r in rows:
        if r["success"]:
            # no shorter than the straight line to the arrival circle, and not a wild detour
            assert 2.8 < r["path_length"] < 4.5
            assert r["time_to_goal"] == pytest.approx(0.4 * r["steps"])
            assert r["min_clearance"] >= 0


def test_plan_respects_the_keep_out_circle():
    env = gym.make(ID, action_mode="velocity")
    ctrl = UAVKeepOutMPC(env=env)
    obs, info = env.reset(options={"scenario": "test"})
    ctrl.reset()
    for _ in range(6):
        ctrl.act(obs)
        res = ctrl.last_result
        t = env.unwrapped.time + 0.4 * np.arange(ctrl.N + 1)
        obst, _ = obstacle_state(env.unwrapped.scenario, t)
        dist = np.linalg.norm(res.x[1:, :2] - obst[1:, :2], axis=1)
        # every half-plane lies outside the inflated circle, so the planned stages do too
        assert np.all(dist >= 0.3 + ctrl.settings.margin - 1e-3)
        assert np.all(np.linalg.norm(res.u[:, :2], axis=1) <= 0.5 + 1e-6)
        obs, *_ = env.step(ctrl.act(obs))


def test_avoids_a_static_obstacle_that_the_straight_line_hits():
    env = gym.make(ID, action_mode="velocity")
    c = env.unwrapped.config
    blocker = UAVScenario("static", "blocker", start=c.start, centre=(0.0, 0.05), height=0.8)
    # straight at the goal: collides
    obs, info = env.reset(options={"scenario": blocker})
    hits = 0
    for _ in range(40):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0]))
        hits += info["collision"]
        if term:
            break
    assert hits > 0
    ctrl = UAVKeepOutMPC(env=env)
    obs, info = env.reset(options={"scenario": blocker})
    ctrl.reset()
    infos = [info]
    while True:
        obs, r, term, trunc, info = env.step(ctrl.act(obs))
        infos.append(info)
        if term or trunc:
            break
    assert infos[-1]["reached_goal"] and not any(i["collision"] for i in infos)
    assert max(abs(i["uav_position"][1] - 0.05) for i in infos) > 0.3  # it went around


def test_free_space_heads_for_the_goal_and_is_deterministic():
    env = gym.make(ID, action_mode="velocity").unwrapped
    far = UAVScenario("static", "far", start=(-1.5, 0.5, 0.8), centre=(0.0, 500.0), height=0.8)
    ctrl = UAVKeepOutMPC(env=env, predictor="constant_velocity")
    acts = []
    for _ in range(2):
        obs, _ = env.reset(options={"scenario": far})
        ctrl.reset()
        first = ctrl.act(obs)
        second = ctrl.act(env.step(first)[0])
        acts.append(np.array([first, second]))
    np.testing.assert_array_equal(acts[0], acts[1])
    a = acts[0][0]
    g = np.array([3.0, -0.5, 0.0])
    assert a @ g / (np.linalg.norm(a) * np.linalg.norm(g)) > 0.95


def test_interface_and_bad_settings():
    env = gym.make(ID, action_mode="velocity")
    ctrl = UAVKeepOutMPC(env=env)
    assert isinstance(ctrl, Controller)
    with pytest.raises(TypeError, match="bogus"):
        UAVKeepOutMPC(env=env, bogus=1)
    with pytest.raises(ValueError, match="velocity"):
        UAVKeepOutMPC(env=gym.make(ID))
    with pytest.raises(ValueError, match="env"):
        UAVKeepOutMPC(config=env.unwrapped.config)  # the scenario predictor needs the env
    with pytest.raises(ValueError, match="predictor"):
        UAVMPCSettings(predictor="oracle")
    with pytest.raises(ValueError, match="horizon"):
        UAVMPCSettings(horizon=0)


def test_path_metrics_by_hand():
    pos = np.array([[0.0, 0, 0], [3, 4, 0], [3, 4, 1]])
    m = path_metrics(pos, np.array([0.5, 0.2, 0.3]), 0.4, True)
    assert m == {"path_length": 6.0, "time_to_goal": pytest.approx(0.8), "min_clearance": 0.2}
    assert np.isnan(path_metrics(pos, np.ones(3), 0.4, False)["time_to_goal"])


def test_constant_and_random_action_baselines():
    from studies.baselines.uav import ConstantAction, RandomAction, constant_action_success

    r0 = constant_action_success(ConstantAction(np.zeros(3)), n_train=40)
    assert r0["eval"] == 20 and r0["test"] == 1.0 and r0["train"] >= 0.85 and r0["test_min_clearance"] > 0
    rnd = constant_action_success(RandomAction(0), n_train=40)
    assert rnd["train"] < r0["train"] and rnd["eval"] < 20
    a, b = RandomAction(), RandomAction()
    a.reset(seed=3)
    b.reset(seed=3)
    np.testing.assert_array_equal(a.act(None), b.act(None))
    with pytest.raises(ValueError, match="action"):
        ConstantAction([0.0, 2.0, 0.0])
