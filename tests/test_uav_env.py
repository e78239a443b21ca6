"""mpc_bridge/UAVObstacle-v0 against the SPEC: recomputed observations and rewards, limits, endings, facts."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpc_bridge  # noqa: F401  (registers the env)
from mpc_bridge.envs.uav import (
    UAVConfig,
    UAVScenario,
    episode_success,
    evaluation_scenarios,
    is_terminal,
    is_terminal_positions,
    observe,
    positions_from_obs,
    uav_reward,
)

ID = "mpc_bridge/UAVObstacle-v0"
INFO_KEYS = {
    "uav_position", "obstacle_position", "obstacle_velocity", "goal_position", "start_position", "collision",
    "reached_goal", "clearance", "scenario",
}  # fmt: skip


def rollout(env, policy, options=None, seed=None):
    obs, info = env.reset(seed=seed, options=options)
    steps = [(None, obs, None, False, False, info)]
    while True:
        a = policy(obs)
        obs, r, term, trunc, info = env.step(a)
        steps.append((a, obs, r, term, trunc, info))
        if term or trunc:
            return steps


@pytest.mark.parametrize(
    "kw", [{}, {"action_mode": "velocity", "heading_in_obs": True}, {"preset": "10m", "obstacle_shape": "sphere"}]
)
def test_check_env(kw):
    env = gym.make(ID, **kw)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == ((12,) if kw.get("heading_in_obs") else (9,))


def test_make_overrides_and_config():
    env = gym.make(ID, max_steps=25, action_mode="velocity", collision_terminates=True)
    c = env.unwrapped.config
    assert (c.max_steps, c.action_mode, c.collision_terminates) == (25, "velocity", True)
    want = dict(obstacle_radius=0.2, uav_radius=0.1, threat_distance=0.4, arrival_distance=0.1, r_a=1.0, r_c=3.0,
                r_d=0.3, v0=0.2, v_max=0.5, dt=0.4)  # fmt: skip
    for k, v in want.items():
        assert getattr(c, k) == v, k
    with pytest.raises(TypeError, match="bogus"):
        gym.make(ID, bogus=1)
    with pytest.raises(ValueError, match="ifds"):
        gym.make(ID, action_mode="roll")
    with pytest.raises(ValueError, match="10m"):
        UAVConfig(preset="5m")
    with pytest.raises(ValueError, match="max_steps"):
        UAVConfig(max_steps=0)
    with pytest.raises(ValueError, match="z_min"):
        UAVConfig(z_min=3.0)
    with pytest.raises(ValueError, match="start"):
        UAVConfig(start=(0.0, 1.0))


def test_ten_metre_preset():
    c = gym.make(ID, preset="10m").unwrapped.config
    s = math.sqrt(10**2 + 8**2 + 0.5**2) / 3
    assert c.start == (0.0, 2.0, 5.0) and c.goal == (10.0, 10.0, 5.5)
    assert (c.obstacle_radius, c.v0, c.dt, c.arrival_distance) == (1.5, 1.0, 0.1, 0.2)
    for name, base in [("uav_radius", 0.1), ("threat_distance", 0.4), ("v_max", 0.5), ("z_min", 0.2), ("z_max", 2.5)]:
        assert math.isclose(getattr(c, name), base * s), name
    # an explicit value beats the preset
    assert UAVConfig(preset="10m", v0=2.0).v0 == 2.0
    # the paper's test obstacle circles the corridor midpoint at the scaled radius and speed
    env = gym.make(ID, preset="10m")
    _, info = env.reset(options={"scenario": "test"})
    np.testing.assert_allclose(info["obstacle_position"], (5.0 + 0.6 * s, 6.0, 5.25))
    np.testing.assert_allclose(info["obstacle_velocity"], (0.0, 0.3 * s, 0.0), atol=1e-12)


def _check_step(c, prev_info, obs, r, term, info, heading=None):
    p, o, v = info["uav_position"], info["obstacle_position"], info["obstacle_velocity"]
    R = c.obstacle_radius + c.uav_radius
    D = o - p
    d3 = np.linalg.norm(D)
    want = np.concatenate([D * (d3 - R) / d3, np.asarray(c.goal) - p, v] + ([heading] if heading is not None else []))
    np.testing.assert_allclose(obs, want, atol=1e-12)
    d_ou = np.linalg.norm(D[:2])
    d_eu = np.linalg.norm(np.asarray(c.goal) - p)
    d_es = np.linalg.norm(np.asarray(c.goal) - info["start_position"])
    if d_ou < R:
        want_r = (d_ou - R) / R - c.r_a - (c.r_t if c.collision_terminates else 0.0)
    else:
        thr = R + c.threat_distance
        want_r = -d_eu / d_es + ((d_ou - thr) / thr - c.r_d if d_ou < thr else 0.0) + (c.r_c if d_eu < 0.1 else 0.0)
    assert math.isclose(r, want_r, abs_tol=1e-12)
    assert info["collision"] == (d_ou < R)
    assert math.isclose(info["clearance"], d_ou - R, abs_tol=1e-12)
    assert info["reached_goal"] == (d_eu < c.arrival_distance)
    assert term == (d_eu < c.arrival_distance or (c.collision_terminates and d_ou < R))


@pytest.mark.parametrize("collision_terminates", [False, True])
def test_observation_and_reward_recomputed_from_info(collision_terminates):
    env = gym.make(ID, collision_terminates=collision_terminates)
    c = env.unwrapped.config
    rng = np.random.default_rng(0)
    seen = {"collision": 0, "threat": 0, "arrival": 0}
    for ep in range(12):
        options = {"scenario": "test"} if ep % 2 else None
        steps = rollout(env, lambda o: rng.uniform(-1, 1, 3), options=options, seed=ep)
        assert INFO_KEYS <= set(steps[0][5])
        for _a, obs, r, term, _trunc, info in steps[1:]:
            _check_step(c, None, obs, r, term, info)
            seen["collision"] += info["collision"]
            seen["threat"] += info["clearance"] < c.threat_distance
            seen["arrival"] += info["reached_goal"]
            # the module's own helpers agree with the independent formulas
            np.testing.assert_allclose(
                observe(info["uav_position"], info["obstacle_position"], info["obstacle_velocity"], c), obs, atol=1e-12
            )
            extra = c.r_t if (collision_terminates and info["collision"]) else 0.0
            assert math.isclose(
                uav_reward(info["uav_position"], info["obstacle_position"], info["start_position"], c) - extra, r
            )
            assert is_terminal_positions(info["uav_position"], info["obstacle_position"], c) == term
            assert is_terminal(obs, c) == term
            if abs(info["uav_position"][2] - c.obstacle_height) > 1e-6:  # else equ18 cannot tell inside/outside
                rec = positions_from_obs(obs, c)
                for got, key in zip(rec, ("uav_position", "obstacle_position", "obstacle_velocity")):
                    np.testing.assert_allclose(got, info[key], atol=1e-9)
        if collision_terminates and steps[-1][5]["collision"]:
            assert steps[-1][3] and not steps[-1][4]
    assert all(v > 0 for v in seen.values()), seen  # every reward branch was exercised


def test_time_indexing_on_the_test_obstacle():
    env = gym.make(ID)
    obs, info = env.reset(options={"scenario": "test"})
    np.testing.assert_allclose(info["start_position"], (-1.5, 0.0, 0.8))
    for k in range(1, 6):
        obs, r, term, trunc, info = env.step(np.zeros(3))
        t = 0.4 * k
        np.testing.assert_allclose(info["obstacle_position"], (0.6 * math.cos(0.5 * t), 0.6 * math.sin(0.5 * t), 0.8))
        np.testing.assert_allclose(info["obstacle_velocity"], (-0.3 * math.sin(0.5 * t), 0.3 * math.cos(0.5 * t), 0))


def test_heading_in_obs():
    env = gym.make(ID, heading_in_obs=True)
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(obs[9:], 0.0)
    prev = info["uav_position"]
    for _ in range(10):
        obs, r, term, trunc, info = env.step(np.zeros(3))
        d = info["uav_position"] - prev
        _check_step(env.unwrapped.config, None, obs, r, term, info, heading=d / np.linalg.norm(d))
        prev = info["uav_position"]


def _angles(d):
    return math.atan2(d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))


@pytest.mark.parametrize("mode", ["ifds", "velocity"])
def test_kinematic_limits_on_random_rollouts(mode):
    env = gym.make(ID, action_mode=mode, max_steps=120)
    c = env.unwrapped.config
    rng = np.random.default_rng(5)
    checked = 0
    for ep in range(6):
        steps = rollout(env, lambda o: rng.uniform(-1, 1, 3), seed=ep)
        ref = None
        for i in range(1, len(steps)):
            a, info = steps[i][0], steps[i][5]
            q0, q1 = steps[i - 1][5]["uav_position"], info["uav_position"]
            d = q1 - q0
            assert np.linalg.norm(d) <= c.v_max * c.dt + 1e-12
            assert c.z_min - 1e-12 <= q1[2] <= c.z_max + 1e-12
            at_bound = q1[2] <= c.z_min + 1e-12 or q1[2] >= c.z_max - 1e-12
            if np.linalg.norm(d) > 1e-9 and not at_bound:
                yaw, climb = _angles(d)
                assert abs(math.degrees(climb)) <= 75 + 1e-9
                if ref is not None:
                    dyaw = (yaw - ref[0] + math.pi) % (2 * math.pi) - math.pi
                    assert abs(math.degrees(dyaw)) <= 10 + 1e-9
                    assert abs(math.degrees(climb - ref[1])) <= 10 + 1e-9
                    checked += 1
                if mode == "velocity":
                    # step length = requested length * max(cos phi, 0.05)
                    req = np.clip(a, -1, 1) * c.v_max
                    req = req * min(1.0, c.v_max / np.linalg.norm(req)) * c.dt
                    cos_phi = req @ d / (np.linalg.norm(req) * np.linalg.norm(d))
                    assert math.isclose(np.linalg.norm(d), np.linalg.norm(req) * max(cos_phi, 0.05), rel_tol=1e-9)
            if math.hypot(d[0], d[1]) > 1e-12:
                ref = _angles(d)
    assert checked > 300


def test_far_obstacle_flies_straight_to_the_goal_at_v0():
    env = gym.make(ID).unwrapped  # the obstacle is 10 km away, outside the observation bounds of the family
    c = env.config
    far = UAVScenario("static", "far", start=c.start, centre=(0.0, 1e4), height=0.8)
    for action in (np.zeros(3), np.ones(3), -np.ones(3)):
        steps = rollout(env, lambda o, a=action: a, options={"scenario": far})
        path = np.array([s[5]["uav_position"] for s in steps])
        d = np.diff(path, axis=0)
        np.testing.assert_allclose(np.linalg.norm(d[:-1], axis=1), c.v0 * c.dt, rtol=1e-4)
        np.testing.assert_allclose(d / np.linalg.norm(d, axis=1, keepdims=True), [[1.0, 0, 0]] * len(d), atol=1e-4)
        # (a power law, Gamma^(-1/rho): at 10 km the obstacle still bends the flow by ~1e-5)
        # 3 m at 0.08 m/step: inside d_com = 0.1 after ceil(2.9 / 0.08) = 37 steps
        assert len(d) == 37 and steps[-1][3] and steps[-1][5]["reached_goal"]


def test_bad_actions():
    env = gym.make(ID)
    env.reset(seed=0)
    for bad in ([0.0, 0.0], np.zeros((3, 1)), [0.0, np.nan, 0.0], [np.inf, 0, 0], "abc"):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    # out of range is clipped: same trajectory as the clipped action
    for mode, big, clipped in [("ifds", [5.0, -7.0, 2.0], [1.0, -1.0, 1.0]), ("velocity", [3, 0, -2], [1, 0, -1])]:
        e1, e2 = gym.make(ID, action_mode=mode), gym.make(ID, action_mode=mode)
        o1, _ = e1.reset(seed=4)
        o2, _ = e2.reset(seed=4)
        for _ in range(5):
            o1 = e1.step(np.array(big, dtype=float))[0]
            o2 = e2.step(np.array(clipped, dtype=float))[0]
        np.testing.assert_array_equal(o1, o2)


def test_truncation_is_not_termination():
    env = gym.make(ID, max_steps=25, action_mode="velocity")
    steps = rollout(env, lambda o: np.zeros(3), seed=0)
    assert len(steps) == 26
    assert steps[-1][4] and not steps[-1][3]
    assert not any(s[4] for s in steps[:-1])


def test_reset_options_and_seeding():
    env = gym.make(ID)
    a = env.reset(seed=7)[0]
    b = env.reset(seed=7)[0]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, env.reset(seed=8)[0])
    scn = evaluation_scenarios(5)
    for seed in (0, 1):
        obs, info = env.reset(seed=seed, options={"scenario": 3})
        assert info["scenario"] == 3
        np.testing.assert_allclose(info["start_position"], scn[3].start)
        assert env.unwrapped.scenario == scn[3]
    with pytest.raises(ValueError, match="scenario"):
        env.reset(options={"scenario": "nope"})
    with pytest.raises(ValueError, match="unknown"):
        env.reset(options={"scnario": 1})


def _success(env, action, options=None, seed=None):
    steps = rollout(env, lambda o: action, options=options, seed=seed)
    infos = [s[5] for s in steps]
    assert steps[-1][5]["success"] == episode_success(infos)
    return episode_success(infos), min(i["clearance"] for i in infos)


def test_spec_facts_constant_actions():
    env = gym.make(ID)
    for action in (np.zeros(3), np.ones(3)):
        ok, clearance = _success(env, action, options={"scenario": "test"})
        assert ok and clearance > 0
    assert all(_success(env, np.zeros(3), options={"scenario": k})[0] for k in range(20))
    assert sum(_success(env, np.ones(3), options={"scenario": k})[0] for k in range(20)) >= 19
    train0 = np.mean([_success(env, np.zeros(3), seed=s)[0] for s in range(300)])
    train1 = np.mean([_success(env, np.ones(3), seed=s)[0] for s in range(300)])
    assert 0.88 <= train0 <= 0.99 and train1 >= 0.95, (train0, train1)


def test_random_actions_rarely_fly_the_test_obstacle_cleanly():
    env = gym.make(ID)
    rng = np.random.default_rng(0)
    wins = 0
    for _ in range(20):
        steps = rollout(env, lambda o: rng.uniform(-1, 1, 3), options={"scenario": "test"})
        wins += episode_success([s[5] for s in steps])
    assert wins <= 6


def test_render_and_plot():
    import matplotlib

    matplotlib.use("Agg")
    from mpc_bridge.envs.uav import plot_paths

    env = gym.make(ID, render_mode="rgb_array")
    env.reset(options={"scenario": "test"})
    for _ in range(3):
        env.step(np.zeros(3))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something was drawn
    ax = plot_paths([env.unwrapped.path, env.unwrapped.path + 0.1], "test", labels=["a", "b"])
    assert ax.name == "3d" and len(ax.lines) == 3  # obstacle path + two flights
    with pytest.raises(ValueError, match="paths"):
        plot_paths([np.zeros((4, 2))], "test")
    env.close()


def test_sphere_uses_3d_distances():
    # an obstacle centred 1.2 m above the flight height: the infinitely tall cylinder is hit, the sphere is not
    hits = {}
    for shape in ("cylinder", "sphere"):
        env = gym.make(ID, action_mode="velocity", obstacle_shape=shape)
        c = env.unwrapped.config
        high = UAVScenario("static", "high", start=c.start, centre=(0.0, 0.0), height=2.0)
        steps = rollout(env, lambda o: np.array([1.0, 0.0, 0.0]), options={"scenario": high})
        hits[shape] = sum(s[5]["collision"] for s in steps)
        for *_, info in steps[1:]:
            d = np.linalg.norm(info["obstacle_position"] - info["uav_position"])
            dh = np.linalg.norm((info["obstacle_position"] - info["uav_position"])[:2])
            assert math.isclose(info["clearance"] + 0.3, d if shape == "sphere" else dh, abs_tol=1e-12)
    assert hits["cylinder"] > 0 and hits["sphere"] == 0


def test_reset_and_step_info_have_the_same_keys():
    env = gym.make(ID)
    _, info0 = env.reset(seed=1)
    info1 = env.step(np.zeros(3))[4]
    assert set(info0) == set(info1) and INFO_KEYS <= set(info0)
    assert info0["collision"] is False and info0["reached_goal"] is False
