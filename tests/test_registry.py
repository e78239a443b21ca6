"""The env registry against the envs themselves: terminations, success, constraints, caps and scaling."""

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from toy_env import TOY_CONTINUOUS_ID, TOY_ID, ToyReachEnv, register_toy

import mpc_bridge  # noqa: F401  (registers the project's envs)
from mpc_bridge.dynamics import cartpole as cp_model
from mpc_bridge.dynamics import pendulum as pd_model
from mpc_bridge.envs import EnvSpec, env_spec, find_env_spec, make_env, register_env_spec, registered_env_ids
from mpc_bridge.envs import registry as R
from mpc_bridge.envs.uav import is_terminal_positions, observe
from mpc_bridge.envs.uav_config import UAVConfig
from mpc_bridge.evaluation import DEFAULT_STEP_CAP, evaluate, step_cap_for

SUPPORTED = ("CartPole-v0", "CartPole-v1", "mpc_bridge/CartPoleContinuous-v0", "Pendulum-v1", "Humanoid-v5",
             "mpc_bridge/UAVObstacle-v0", "mpc_bridge/LinearQuadratic-v0", "CliffWalking-v1")
LQ = dict(A=np.array([[1.0, 0.1], [0.0, 1.0]]), B=np.array([[0.0], [0.1]]), G=np.eye(2), E=np.eye(1))


class Const:
    """A controller that always returns one action."""

    def __init__(self, action):
        self.action = action

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return self.action


def test_every_supported_id_has_a_spec_with_the_spec8_threshold():
    assert set(SUPPORTED) <= set(registered_env_ids())
    expected = {"CartPole-v1": 475.0, "CartPole-v0": 195.0, "mpc_bridge/CartPoleContinuous-v0": 475.0,
                "Pendulum-v1": -200.0, "CliffWalking-v1": -13.0, "Humanoid-v5": 1500.0,
                "mpc_bridge/UAVObstacle-v0": None, "mpc_bridge/LinearQuadratic-v0": None}
    assert {i: env_spec(i).threshold for i in SUPPORTED} == expected
    uav = env_spec("mpc_bridge/UAVObstacle-v0")
    assert uav.success_threshold == 0.9 and "best constant action" in uav.notes
    families = {i: env_spec(i).family for i in SUPPORTED}
    assert families == {"CartPole-v0": "cartpole", "CartPole-v1": "cartpole",
                        "mpc_bridge/CartPoleContinuous-v0": "cartpole", "Pendulum-v1": "pendulum",
                        "Humanoid-v5": "humanoid", "mpc_bridge/UAVObstacle-v0": "uav",
                        "mpc_bridge/LinearQuadratic-v0": "lq", "CliffWalking-v1": "cliffwalking"}
    # gymnasium's own reward_threshold agrees where it states one
    assert gym.spec("CartPole-v1").reward_threshold == env_spec("CartPole-v1").threshold
    assert gym.spec("CartPole-v0").reward_threshold == env_spec("CartPole-v0").threshold
    assert env_spec("gymnasium.envs.classic_control:CartPole-v1") is env_spec("CartPole-v1")


def test_known_models_are_plant_declarations_whose_step_is_the_env_step():
    import gymnasium as gym

    from mpc_bridge.dynamics import cartpole, pendulum
    from mpc_bridge.plant import Plant

    assert env_spec("CartPole-v1").get_plant() is cartpole.PLANT
    assert env_spec("Pendulum-v1").get_plant() is pendulum.PLANT
    assert env_spec("Humanoid-v5").get_plant() is None
    for i in ("CartPole-v1", "Pendulum-v1", "mpc_bridge/CartPoleContinuous-v0"):
        plant = env_spec(i).get_plant()
        assert isinstance(plant, Plant)
        env = gym.make(i)
        obs, _ = env.reset(seed=1)
        action = env.action_space.sample()
        nxt, *_ = env.step(action)
        predicted = plant.numpy_step()(plant.to_state(obs), plant.input_of_action(action, env.action_space))
        assert np.allclose(predicted, plant.to_state(nxt), atol=1e-5)  # the env's own step (float32 observations)

def test_step_caps_only_where_there_is_no_time_limit():
    assert env_spec("CliffWalking-v1").step_cap == 100  # the tabular suite's greedy-evaluation cap
    for i in SUPPORTED:
        if i != "CliffWalking-v1":
            assert env_spec(i).step_cap is None, i
    assert gym.spec("CliffWalking-v1").max_episode_steps is None
    assert step_cap_for(gym.make("CliffWalking-v1")) == 100
    assert step_cap_for(gym.make("CartPole-v1")) is None
    assert step_cap_for(gym.make("mpc_bridge/UAVObstacle-v0")) is None
    # an env without a spec and without a time limit keeps the harness's default cap
    assert step_cap_for(gym.make("FrozenLake-v1", max_episode_steps=None)) in (None, DEFAULT_STEP_CAP)
    bare = ToyReachEnv()
    assert step_cap_for(bare) == DEFAULT_STEP_CAP
    assert evaluate(Const(0), bare, episodes=1).lengths[0] == DEFAULT_STEP_CAP


def test_unknown_id_lists_the_registered_ones_and_the_namespace_hint():
    with pytest.raises(ValueError, match="UAVObstacle-v0") as exc:
        env_spec("UAVObstacle-v0")
    msg = str(exc.value)
    assert "mpc_bridge/" in msg and "import mpc_bridge" in msg
    assert all(i in msg for i in SUPPORTED)
    assert find_env_spec("Nope-v9") is None
    with pytest.raises(ValueError, match="cannot make env 'Nope-v9'.*import mpc_bridge"):
        make_env("Nope-v9")
    with pytest.raises(ValueError, match="cannot make env 'CartPole-v1' with arguments \\['bogus'\\]"):
        make_env("CartPole-v1", bogus=1)
    with pytest.raises(ValueError, match="env_id must be a gymnasium id string"):
        env_spec(3)


def test_spec_fields_are_validated():
    with pytest.raises(ValueError, match="family must be one of"):
        EnvSpec(id="x/Y-v0", family="robot")
    with pytest.raises(ValueError, match="step_cap must be a positive int"):
        EnvSpec(id="x/Y-v0", step_cap=0)
    with pytest.raises(ValueError, match="success_threshold must be a rate"):
        EnvSpec(id="x/Y-v0", success_threshold=90)
    with pytest.raises(ValueError, match="threshold must be a finite number"):
        EnvSpec(id="x/Y-v0", threshold=float("nan"))
    with pytest.raises(ValueError, match="scale_factors given without a scale_fn"):
        EnvSpec(id="x/Y-v0", scale_factors=("m",))


# ------------------------------------------------------------------ terminations against env steps
def _check_rule(fn, observations, terminated):
    obs = np.asarray(observations, dtype=np.float64)
    want = np.asarray(terminated, dtype=bool)
    got_np = fn(obs)
    assert isinstance(got_np, np.ndarray) and got_np.dtype == bool and got_np.shape == want.shape
    np.testing.assert_array_equal(got_np, want)
    for dtype in (torch.float64, torch.float32):
        got_t = fn(torch.as_tensor(obs, dtype=dtype))
        assert isinstance(got_t, torch.Tensor) and got_t.dtype == torch.bool and got_t.shape == want.shape
        np.testing.assert_array_equal(got_t.numpy(), want)


def _roll(env, policy, episodes, seed=0):
    obs_list, term_list = [], []
    rng = np.random.default_rng(seed)
    for k in range(episodes):
        env.reset(seed=seed + k)
        while True:
            obs, _, term, trunc, _ = env.step(policy(rng))
            obs_list.append(obs)
            term_list.append(term)
            if term or trunc:
                break
    return obs_list, term_list


@pytest.mark.parametrize("env_id", ["CartPole-v0", "CartPole-v1", "mpc_bridge/CartPoleContinuous-v0"])
def test_cartpole_termination_matches_env_steps(env_id):
    env = gym.make(env_id)
    fn = env_spec(env_id).termination(env)
    assert fn is R.cartpole
    assert (env.unwrapped.x_threshold, env.unwrapped.theta_threshold_radians) == (
        R.CARTPOLE_X_THRESHOLD, R.CARTPOLE_THETA_THRESHOLD)
    obs, term = _roll(env, lambda rng: env.action_space.sample(), 30)
    assert any(term) and not all(term)
    _check_rule(fn, obs, term)


def test_cartpole_termination_reads_the_env_thresholds():
    env = gym.make("CartPole-v1")
    env.unwrapped.x_threshold = 0.05
    fn = env_spec("CartPole-v1").termination(env)
    assert fn is not R.cartpole
    obs, term = _roll(env, lambda rng: 1, 3)
    _check_rule(fn, obs, term)


def test_pendulum_and_unbounded_lq_never_terminate():
    env = gym.make("Pendulum-v1")
    obs, term = _roll(env, lambda rng: env.action_space.sample(), 2)
    _check_rule(env_spec("Pendulum-v1").termination(env), obs, term)
    assert env_spec("mpc_bridge/LinearQuadratic-v0").termination(gym.make("mpc_bridge/LinearQuadratic-v0", **LQ)) \
        is R.never


def test_lq_box_termination_matches_env_steps():
    env = gym.make("mpc_bridge/LinearQuadratic-v0", **LQ, x_min=[-1.5, -np.inf], x_max=[1.5, np.inf], max_steps=60)
    fn = env_spec("mpc_bridge/LinearQuadratic-v0").termination(env)
    obs, term = _roll(env, lambda rng: rng.uniform(-3, 3, 1), 20)
    assert any(term)
    _check_rule(fn, obs, term)
    clipped = gym.make("mpc_bridge/LinearQuadratic-v0", **LQ, x_min=-1.5, x_max=1.5, state_bounds="clip")
    assert env_spec("mpc_bridge/LinearQuadratic-v0").termination(clipped) is R.never


@pytest.mark.parametrize("terminates", [False, True])
@pytest.mark.parametrize("shape", ["cylinder", "sphere"])
def test_uav_termination_matches_the_exact_rule_on_positions(terminates, shape):
    cfg = UAVConfig(collision_terminates=terminates, obstacle_shape=shape)
    env = gym.make("mpc_bridge/UAVObstacle-v0", collision_terminates=terminates, obstacle_shape=shape)
    fn = env_spec("mpc_bridge/UAVObstacle-v0").termination(env)
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(-0.6, 1.6, 400), rng.uniform(-0.5, 0.5, 400), rng.uniform(0.4, 1.2, 400)])
    o = np.column_stack([rng.uniform(-0.3, 0.3, 400), rng.uniform(-0.3, 0.3, 400), np.full(400, 0.8)])
    p[:40] = np.asarray(cfg.goal) + rng.uniform(-0.07, 0.07, (40, 3))  # near the goal: arrivals
    obs = np.array([observe(pi, oi, (0.0, 0.0, 0.0), cfg) for pi, oi in zip(p, o)])
    want = is_terminal_positions(p, o, cfg)
    assert want.any() and not want.all()
    if terminates:
        assert (want & (np.linalg.norm(p - np.asarray(cfg.goal), axis=1) >= cfg.arrival_distance)).any()
    _check_rule(fn, obs, want)


def test_uav_termination_matches_env_steps_with_collisions():
    env = gym.make("mpc_bridge/UAVObstacle-v0", collision_terminates=True, action_mode="velocity")
    fn = env_spec("mpc_bridge/UAVObstacle-v0").termination(env)
    obs_list, term_list, collided = [], [], False
    for k in range(12):
        env.reset(seed=k)
        while True:  # fly straight at the goal: some scenarios put the obstacle in the way
            obs, _, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0]))
            obs_list.append(obs)
            term_list.append(term)
            collided |= info["collision"]
            if term or trunc:
                break
    assert collided and any(term_list)
    _check_rule(fn, obs_list, term_list)


def test_humanoid_termination_matches_env_steps():
    pytest.importorskip("mujoco")
    env = gym.make("Humanoid-v5")
    fn = env_spec("Humanoid-v5").termination(env)
    assert fn is R.humanoid
    obs, term = _roll(env, lambda rng: env.action_space.sample(), 2)
    assert any(term)
    _check_rule(fn, obs, term)
    lenient = gym.make("Humanoid-v5", terminate_when_unhealthy=False)
    assert env_spec("Humanoid-v5").termination(lenient) is R.never


def test_cliffwalking_termination_is_the_goal_cell():
    env = gym.make("CliffWalking-v1")
    fn = env_spec("CliffWalking-v1").termination(env)
    env.reset(seed=0)
    states, term = [], []
    for a in [0] + [1] * 11 + [2]:  # up, right x11, down: the optimal path (-13)
        s, _, t, _, _ = env.step(a)
        states.append(s)
        term.append(t)
    assert term[-1] and not any(term[:-1])
    np.testing.assert_array_equal(fn(np.array(states)), term)
    np.testing.assert_array_equal(fn(torch.tensor(states)[:, None]).numpy(), term)
    terminal = {s for s, row in env.unwrapped.P.items() for outcomes in row.values() for _, s, _, t in outcomes if t}
    assert terminal == {R.CLIFF_GOAL_STATE}


# ------------------------------------------------------------------ success, constraints
def test_success_rules_against_the_harness():
    cp = env_spec("CartPole-v1")
    short = evaluate(Const(1), gym.make("CartPole-v1", max_episode_steps=5), episodes=2, seed=0)
    assert [cp.success(e) for e in short.episodes] == [True, True]  # ran to the time limit
    falls = evaluate(Const(1), "CartPole-v1", episodes=2, seed=0)
    assert [cp.success(e) for e in falls.episodes] == [False, False]
    capped = evaluate(Const(1), gym.make("CartPole-v1", max_episode_steps=5), episodes=1, seed=0, max_steps=3)
    assert cp.success(capped.episodes[0]) is False  # a harness cap is no success

    uav = evaluate(Const(np.zeros(3)), "mpc_bridge/UAVObstacle-v0", episodes=3, seed=0,
                   options=[{"scenario": k} for k in range(3)])
    for e in uav.episodes:  # the harness's default success and the env's own flag agree with the spec
        assert env_spec("mpc_bridge/UAVObstacle-v0").success(e) is e.success is bool(e.last_info["success"])
    assert all(e.success for e in uav.episodes)  # SPEC 6: action 0 flies the evaluation scenarios

    cliff = evaluate(Const(0), "CliffWalking-v1", episodes=1, seed=0)
    assert env_spec("CliffWalking-v1").success(cliff.episodes[0]) is False and cliff.episodes[0].capped
    assert env_spec("mpc_bridge/LinearQuadratic-v0").success(cliff.episodes[0]) is None


def test_pendulum_success_is_the_baselines_upright_rule():
    from studies.baselines.pendulum import upright_at_end

    spec = env_spec("Pendulum-v1")
    rng = np.random.default_rng(0)

    class Ep:
        pass

    hits = 0
    for _ in range(300):
        ep = Ep()
        ep.last_obs = pd_model.state_to_obs([rng.uniform(-0.3, 0.3), rng.uniform(-1.5, 1.5)])
        assert spec.success(ep) is upright_at_end(ep)
        hits += spec.success(ep)
    assert 0 < hits < 300


def test_constraints_count_the_stated_violations():
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    env.unwrapped.state = np.array([2.39, 1.0, 0.0, 0.0])
    obs, _, term, _, info = env.step(1)
    assert term and env_spec("CartPole-v1").constraints(obs, info) == 1
    assert env_spec("CartPole-v1").constraints(np.zeros(4, np.float32), {}) == 0
    res = evaluate(Const(np.array([1.0, 0.0, 0.0])), gym.make("mpc_bridge/UAVObstacle-v0", action_mode="velocity"),
                   episodes=6, seed=0, violation_fn=env_spec("mpc_bridge/UAVObstacle-v0").constraints)
    np.testing.assert_array_equal(res.violations, res.collisions)
    assert res.collisions.sum() > 0
    lq = gym.make("mpc_bridge/LinearQuadratic-v0", **LQ, x_min=-1.2, x_max=1.2, state_bounds="clip")
    res = evaluate(Const(np.array([3.0])), lq, episodes=1, seed=0,
                   violation_fn=env_spec("mpc_bridge/LinearQuadratic-v0").constraints)
    assert res.violations[0] > 0
    assert env_spec("Pendulum-v1").constraints is None and "max_torque" in env_spec("Pendulum-v1").constraint_notes


# ------------------------------------------------------------------ scaling (mismatch study)
@pytest.mark.parametrize("env_id", ["CartPole-v0", "CartPole-v1"])
def test_cartpole_scaling_changes_the_plant_consistently(env_id):
    spec = env_spec(env_id)
    env = spec.scale(gym.make(env_id), masspole=2.0, length=3.0, gain=1.5)
    base = env.unwrapped
    assert base.masspole == pytest.approx(0.2) and base.length == pytest.approx(1.5)
    assert base.total_mass == pytest.approx(1.2) and base.polemass_length == pytest.approx(0.3)
    assert base.force_mag == pytest.approx(15.0)
    env.reset(seed=0)
    x = np.array([0.1, -0.2, 0.05, 0.3])
    base.state = x.copy()
    env.step(1)
    scaled = cp_model.step(x, 15.0, params={"masspole": 0.2, "length": 1.5})
    np.testing.assert_allclose(base.state, scaled, rtol=0, atol=1e-12)
    assert np.abs(scaled - cp_model.step(x, 10.0)).max() > 1e-4


def test_cartpole_continuous_scaling_keeps_the_force_bound():
    spec = env_spec("mpc_bridge/CartPoleContinuous-v0")
    env = spec.scale(gym.make("mpc_bridge/CartPoleContinuous-v0"), masspole=2.0, length=0.5, gain=0.5)
    assert isinstance(env, R.ActuatorGain) and env.unwrapped.force_mag == 10.0
    env.reset(seed=0)
    x = np.array([0.0, 0.1, -0.05, 0.2])
    params = {"masspole": 0.2, "length": 0.25}
    for command, applied in ((np.array([8.0], np.float32), 4.0), (np.array([30.0], np.float32), 10.0)):
        env.unwrapped.state = x.copy()
        _, _, _, _, info = env.step(command)
        assert info["force"] == pytest.approx(applied)
        np.testing.assert_allclose(env.unwrapped.state, cp_model.step(x, applied, params=params), atol=1e-12)


def test_pendulum_scaling_mass_length_and_gain():
    spec = env_spec("Pendulum-v1")
    env = spec.scale(gym.make("Pendulum-v1"), m=1.5, l=2.0, gain=2.0)
    assert isinstance(env, R.ActuatorGain)
    base = env.unwrapped
    assert (base.m, base.l, base.max_torque) == (1.5, 2.0, 2.0)
    env.reset(seed=0)
    for command in (0.4, 1.5):  # 0.8 inside the bound; 3.0 clipped to max_torque = 2
        x = np.array([0.7, -0.3])
        base.state = x.copy()
        obs, r, *_ = env.step(np.array([command], np.float32))
        want = pd_model.step(x, 2.0 * command, params={"m": 1.5, "l": 2.0})
        np.testing.assert_allclose(base.state, want, atol=1e-6)
        assert r == pytest.approx(pd_model.reward(x, 2.0 * command), abs=1e-5)
    assert not np.allclose(want, pd_model.step(x, 1.5))


def test_uav_gain_scales_the_speeds():
    spec = env_spec("mpc_bridge/UAVObstacle-v0")
    env = spec.scale(gym.make("mpc_bridge/UAVObstacle-v0", action_mode="velocity"), gain=2.0)
    c = env.unwrapped.config
    assert (c.v0, c.v_max) == (pytest.approx(0.4), pytest.approx(1.0))
    _, info0 = env.reset(seed=0, options={"scenario": "test"})
    _, _, _, _, info1 = env.step(np.array([1.0, 0.0, 0.0]))
    step = np.linalg.norm(info1["uav_position"] - info0["uav_position"])
    assert step == pytest.approx(c.v_max * c.dt)  # 0.4 m: twice the nominal 0.2 m


def test_uav_obstacle_speed_plays_the_trajectory_faster():
    spec = env_spec("mpc_bridge/UAVObstacle-v0")
    nominal = gym.make("mpc_bridge/UAVObstacle-v0")
    fast = spec.scale(gym.make("mpc_bridge/UAVObstacle-v0"), obstacle_speed=1.5)
    _, i0 = nominal.reset(seed=0, options={"scenario": "test"})
    _, f0 = fast.reset(seed=0, options={"scenario": "test"})
    np.testing.assert_allclose(f0["obstacle_position"], i0["obstacle_position"])
    # the paper's test obstacle: centre (0.6 cos 0.5t, 0.6 sin 0.5t), speed 0.3 m/s; played 1.5x faster
    for k in range(1, 4):
        _, _, _, _, info = fast.step(np.zeros(3))
        t = 1.5 * k * fast.unwrapped.config.dt
        np.testing.assert_allclose(info["obstacle_position"][:2], [0.6 * math.cos(0.5 * t), 0.6 * math.sin(0.5 * t)],
                                   atol=1e-12)
        assert np.linalg.norm(info["obstacle_velocity"]) == pytest.approx(0.45)


def test_unknown_scale_factors_raise_with_the_allowed_ones():
    with pytest.raises(ValueError, match=r"unknown scale factor\(s\) \['mass'\].*\['masspole', 'length', 'gain'\]"):
        env_spec("CartPole-v1").scale(gym.make("CartPole-v1"), mass=2.0)
    with pytest.raises(ValueError, match="must be a positive finite number"):
        env_spec("Pendulum-v1").scale(gym.make("Pendulum-v1"), m=-1.0)
    with pytest.raises(ValueError, match="has no scalable physical parameters"):
        env_spec("CliffWalking-v1").scale(gym.make("CliffWalking-v1"), gain=2.0)


# ------------------------------------------------------------------ adding an env
def test_toy_env_registers_in_one_call_and_round_trips():
    spec, cont = register_toy()
    register_toy()  # idempotent
    assert {TOY_ID, TOY_CONTINUOUS_ID} <= set(registered_env_ids())
    assert env_spec(TOY_ID) is spec and env_spec(TOY_CONTINUOUS_ID) is cont
    for env_id in (TOY_ID, TOY_CONTINUOUS_ID):
        env = make_env(env_id)
        check_env(env.unwrapped, skip_render_check=True)
        assert env.spec.max_episode_steps == 50
        fn = env_spec(env_id).termination(env)
        push = 1 if env_id == TOY_ID else np.ones(1, np.float32)
        obs, term = _roll(env, lambda rng, env=env, push=push: env.action_space.sample() if rng.random() < 0.3
                          else push, 10)
        assert any(term)
        _check_rule(fn, obs, term)
    res = evaluate(Const(1), TOY_ID, episodes=3, seed=0)
    assert all(env_spec(TOY_ID).success(e) for e in res.episodes)
    assert res.returns.min() >= env_spec(TOY_ID).threshold
    from learned_mpc.presets import env_family
    from learned_mpc.termination import termination_for

    assert env_family(TOY_ID) == "generic" and termination_for(TOY_ID) is not None
    with pytest.raises(ValueError, match="registered already with another spec"):
        register_env_spec(EnvSpec(id=TOY_ID, family="generic", threshold=0.0))
    try:
        register_env_spec(EnvSpec(id=TOY_ID, family="generic", threshold=0.0), replace=True)
        assert env_spec(TOY_ID).threshold == 0.0
    finally:
        register_env_spec(spec, replace=True)


def test_termination_for_and_env_family_are_reads_of_the_registry():
    from learned_mpc.presets import env_family
    from learned_mpc.termination import termination_for

    for i in SUPPORTED:
        assert env_family(i) == env_spec(i).family
    assert env_family("Unknown-v0") == "generic" and termination_for("Unknown-v0") is None
    assert termination_for("CartPole-v1") is R.cartpole and termination_for("Pendulum-v1") is R.never
    env = gym.make("mpc_bridge/UAVObstacle-v0", collision_terminates=True)
    # 0.14 m from the axis (inside R = 0.3), 0.1 m below the obstacle centre (so equ18's sign is recoverable)
    obs = np.array([observe((0.1, 0.1, 0.7), (0.0, 0.0, 0.8), (0, 0, 0), env.unwrapped.config)])
    assert termination_for("mpc_bridge/UAVObstacle-v0", env)(obs)[0]
    assert not termination_for("mpc_bridge/UAVObstacle-v0")(obs)[0]  # default config: collisions do not end


def test_mpc_bridge_imports_without_torch_or_casadi():
    code = ("import sys, mpc_bridge; from mpc_bridge.envs import env_spec; env_spec('CartPole-v1').termination(); "
            "import numpy as np; env_spec('CartPole-v1').termination()(np.zeros((2, 4))); "
            "assert 'torch' not in sys.modules and 'casadi' not in sys.modules, sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_no_env_id_matching_in_the_files_that_read_the_registry():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for rel in ("learned_mpc/presets.py", "learned_mpc/termination.py", "mpc_bridge/evaluation.py"):
        text = (root / rel).read_text()
        for needle in ('"CartPole-', '"Pendulum-', '"Humanoid-', '"CliffWalking', '"mpc_bridge/', "475", "195"):
            assert needle not in text, (rel, needle)
    assert not math.isnan(env_spec("CartPole-v1").threshold)
