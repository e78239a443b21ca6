"""The UAV's safety filter (issue 28, part 4's UAV leg): :class:`studies.safety.UAVKeepOutFilter`.

Independent truths: the env's own step (its displacement, its ``info["collision"]`` and ``info["clearance"]``), the
geometry of a disc, and the run identities the safety-filter study had before the UAV joined its grid.
"""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest

import mpc_bridge  # noqa: F401  (registers the UAV)
from linear_mpc.safety import keepout_halfspaces
from mpc_bridge.envs.uav import positions_from_obs
from studies.safety import UAVKeepOutFilter, safety_monitor

UAV = "mpc_bridge/UAVObstacle-v0"


def _to_goal(obs: np.ndarray) -> np.ndarray:
    """Velocity mode: fly straight at the goal (at full speed until the last step), whatever is in the way."""
    g = obs[3:6]
    n = float(np.linalg.norm(g))
    return np.clip(g / max(n, 1e-9) * min(1.0, n / 0.2), -1.0, 1.0)


def _fly(env: gym.Env, policy, flt: UAVKeepOutFilter | None, scenario, steps: int = 150) -> dict:
    obs, info = env.reset(options={"scenario": scenario})
    if flt is not None:
        flt.reset()
    out = {"collisions": 0, "min_clearance": info["clearance"], "interventions": 0, "unchanged": True}
    for _ in range(steps):
        a = policy(obs)
        if flt is not None:
            f = flt.filter_action(obs, a)
            out["interventions"] += int(f.intervened)
            out["unchanged"] &= (not f.intervened) and np.array_equal(np.asarray(f.action), a)
            a = f.action
        obs, _, term, trunc, info = env.step(a)
        out["collisions"] += int(info["collision"])
        out["min_clearance"] = min(out["min_clearance"], info["clearance"])
        if term or trunc:
            break
    out["reached"] = bool(info["reached_goal"])
    return out


def test_keepout_halfspace_is_tangent_and_outside_the_disc():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 2)) * 2
    O = rng.normal(size=(50, 2))
    n, b = keepout_halfspaces(P, O, 0.3)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # the tangent point o + r n is on both the circle and the line; points of the half-plane are outside the disc
    assert np.allclose(np.einsum("ij,ij->i", n, O + 0.3 * n), b)
    for k in range(50):
        t = np.array([-n[k, 1], n[k, 0]])
        pts = (O[k] + 0.3 * n[k]) + rng.uniform(-3, 3, (200, 1)) * t + rng.uniform(0, 3, (200, 1)) * n[k]
        assert np.all(np.linalg.norm(pts - O[k], axis=1) >= 0.3 - 1e-12)
    n0, _ = keepout_halfspaces([[1.0, 1.0]], [[1.0, 1.0]], 0.3, away=[0.0, 2.0])  # on the centre: the given normal
    assert np.allclose(n0, [[0.0, 1.0]])
    with pytest.raises(ValueError, match="shape"):
        keepout_halfspaces(np.zeros((3, 2)), np.zeros((2, 2)), 0.3)
    with pytest.raises(ValueError, match="radius"):
        keepout_halfspaces(np.zeros((1, 2)), np.ones((1, 2)), 0.0)


@pytest.mark.parametrize("mode", ["velocity", "ifds"])
def test_the_filter_model_input_is_the_velocity_the_env_realises(mode):
    # the map action -> realised velocity that the filter's point mass takes as its input is the env's own step
    env = gym.make(UAV, action_mode=mode)
    flt = UAVKeepOutFilter(env.unwrapped.config)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(options={"scenario": 3})
    flt.reset()
    for _ in range(25):
        a = rng.uniform(-1, 1, 3)
        flt.filter_action(obs, a)  # tracks the heading reference from the observations
        q, o, v = positions_from_obs(obs, env.unwrapped.config)
        r = flt.realised(a, q, o, v)
        before = env.unwrapped.path[-1]
        obs, *_ = env.step(a)
        moved = env.unwrapped.path[-1] - before
        assert np.allclose(moved[:2], env.unwrapped.config.dt * r[:2], atol=1e-9)


def test_a_safe_proposal_passes_unchanged():
    env = gym.make(UAV, action_mode="velocity")
    flt = UAVKeepOutFilter(env.unwrapped.config)
    # scenario 4: the crossing obstacle stays > 1.6 m away from the straight flight to the goal
    out = _fly(env, _to_goal, flt, 4)
    assert out["reached"] and out["collisions"] == 0 and out["min_clearance"] > 1.0
    assert out["interventions"] == 0 and out["unchanged"]


def test_flying_into_the_obstacle_is_corrected_and_no_standard_start_collides():
    env = gym.make(UAV, action_mode="velocity")
    flt = UAVKeepOutFilter(env.unwrapped.config)
    unfiltered = [_fly(env, _to_goal, None, s)["collisions"] > 0 for s in (0, 2, 3, 5, 12, 15)]
    assert sum(unfiltered) >= 4  # the proposal does fly into the obstacle
    for scenario in [*range(20), "test"]:  # the evaluation scenarios and the paper's test obstacle
        out = _fly(env, _to_goal, flt, scenario)
        assert out["collisions"] == 0, (scenario, out)
        assert out["min_clearance"] >= 0.0


def test_the_filtered_action_keeps_the_clearance_on_each_step():
    # a proposal that chases the obstacle centre: every filtered step keeps the env's clearance >= 0 (static one)
    env = gym.make(UAV, action_mode="velocity")
    cfg = env.unwrapped.config
    flt = UAVKeepOutFilter(cfg)

    def chase(obs):
        p, o, _ = positions_from_obs(obs, cfg)
        d = (o - p) * np.array([1.0, 1.0, 0.0])
        return d / np.linalg.norm(d)

    assert _fly(env, chase, None, 0, 60)["collisions"] > 0
    out = _fly(env, chase, flt, 0, 60)
    assert out["collisions"] == 0 and out["min_clearance"] >= 0.0 and out["interventions"] > 0


def test_monitor_of_the_uav_and_its_one_line_refusals():
    m = safety_monitor(UAV, env_kwargs={"action_mode": "velocity"})
    f = m.new_filter()
    assert isinstance(f, UAVKeepOutFilter) and not f.ifds
    assert m.record()["filter"]["action_mode"] == "velocity" and m.record()["filtered"]
    assert isinstance(safety_monitor(UAV).new_filter(), UAVKeepOutFilter)  # the env's default, IFDS mode
    assert safety_monitor(UAV).new_filter().ifds
    assert m.violations(None, {"collision": True}) == 1 and m.violations(None, {"collision": False}) == 0
    assert safety_monitor(UAV, filtered=False).new_filter() is None
    with pytest.raises(ValueError, match="tighten and e_scale"):
        safety_monitor(UAV, tighten=0.9)
    with pytest.raises(ValueError, match="cylinder"):
        safety_monitor(UAV, env_kwargs={"obstacle_shape": "sphere"})
    with pytest.raises(TypeError):
        UAVKeepOutFilter(gym.make(UAV).unwrapped.config, bogus=1)


def test_the_study_grid_gains_the_uav_and_keeps_the_identities_of_its_runs():
    from studies import safety_filter as sfs
    from studies.store import identity

    for quick, count, digest in (
        (True, 16, "b2e7bfff11f8244576dd812554da12c743a430a0e941ab3a98703426ae367168"),
        (False, 180, "824be64e2ff0c97df76a7ef94731f6a0826c12bfa216997dec40b066a97508f8"),
    ):
        specs = sfs.build(quick, None)
        old = sorted(identity(s.kind, s.options) for s in specs if s.options["base_env"] != UAV)
        # the sorted identities of the grid before the UAV joined it (commit a6dce11a)
        assert len(old) == count and hashlib.sha256(",".join(old).encode()).hexdigest() == digest
        uav = [s for s in specs if s.options["base_env"] == UAV]
        assert len(uav) == (2 if quick else 4) * 4 * (1 if quick else 5)
        assert all(s.options["train"]["overrides"]["env_kwargs"]["action_mode"] == "velocity" for s in uav)


def test_training_under_the_filter_records_collisions_and_interventions_per_episode(tmp_path):
    from learned_mpc.options import TrainOptions
    from mpc_bridge.io import read_csv, read_json
    from studies.safety import train_with_safety_filter

    opts = TrainOptions(env_id=UAV, algo="ddpg", out=tmp_path / "run", quick=True, steps=40, eval_every=40,
                        eval_episodes=1, seed=100, progress=False,
                        overrides={"learning_starts": 100, "env_kwargs": {"action_mode": "velocity", "max_steps": 20}})
    summary = train_with_safety_filter(opts)
    eps = read_csv(tmp_path / "run" / "episodes.csv")
    assert len(eps) == 2 and all(int(e["length"]) == 20 for e in eps)
    assert sum(int(e["violations"]) for e in eps) == summary["train_violations"]
    assert sum(int(e["interventions"]) for e in eps) == summary["train_interventions"]
    record = read_json(tmp_path / "run" / "config.json")["safety"]
    assert record["filter"]["kind"] == "UAVKeepOutFilter" and record["filter"]["action_mode"] == "velocity"


def test_the_uav_filter_comes_from_its_declaration_and_a_bad_one_is_named():
    """No per-env branch: the monitor is what the plant declaration names (``Plant.safety_monitor``)."""
    from dataclasses import replace

    import studies.safety as safety
    from mpc_bridge.envs.uav import PLANT

    assert PLANT.safety_monitor == "studies.safety:uav_safety_monitor"
    monitor = safety_monitor(UAV, env_kwargs={"action_mode": "velocity"}, filtered=False)
    assert monitor.identity["violations"].startswith("steps inside the keep-out radius")
    with pytest.raises(ValueError, match="safety_monitor of plant uav must be a 'module:function' string"):
        replace(PLANT, safety_monitor="studies.safety.uav_safety_monitor")
    with pytest.raises(ValueError, match="CartPole-v1: uav_safety_monitor needs an env whose unwrapped.config is a "
                                         "UAVConfig"):
        safety.uav_safety_monitor("CartPole-v1", None, filtered=False, horizon=None, solver="daqp",
                                  fallback="backup", tighten=None, e_scale=1.0)


def _constant(a):
    return lambda obs: np.array(a, dtype=float)


def test_ifds_rollout_clearance_is_the_env_own_clearance_of_the_held_action():
    # the IFDS filter's lookahead: each candidate held for k steps through the env's transition against the predicted
    # obstacle; on the evaluation scenarios (circles, crossings, static) it is the env's own info["clearance"]
    env = gym.make(UAV, action_mode="ifds")
    cfg = env.unwrapped.config
    flt = UAVKeepOutFilter(cfg)
    rng = np.random.default_rng(3)
    for scenario in range(8):
        obs, _ = env.reset(options={"scenario": scenario})
        flt.reset()
        before = rng.uniform(-1, 1, (10, 3))
        for a in before:
            flt.filter_action(obs, a)  # the filter tracks the heading and the obstacle's last velocity
            obs, *_ = env.step(a)
        q, o, v = positions_from_obs(obs, cfg)
        d = q - flt._prev_p  # the heading reference of this observation, as filter_action takes it
        flt._ref = (np.arctan2(d[1], d[0]), np.arctan2(d[2], np.hypot(d[0], d[1])))
        held = rng.uniform(-1, 1, (4, 3))
        predicted = flt.rollout_clearance(held, q, o, v, steps=6)
        for i, a in enumerate(held):  # the truth: the same flight replayed, then the action held for 6 env steps
            env.reset(options={"scenario": scenario})
            for b in before:
                env.step(b)
            truth = min(env.step(a)[4]["clearance"] for _ in range(6))
            assert abs(predicted[i] - truth) < 1e-9, (scenario, i, predicted[i], truth)


def test_ifds_mode_a_diving_proposal_no_longer_collides_where_the_old_rule_made_it_worse():
    # constant -1 (the slowest, most obstacle-bound flow field): the env's own collision flag counts 1, 7 and 4 steps
    # bare on scenarios 0, 2 and 5; the s33 rule (the grid candidate nearest the QP's stopping plan, else fleeing)
    # made them 68, 11 and 10; the rollout rule leaves none, and the flights still reach the goal
    env = gym.make(UAV)  # the default IFDS mode
    flt = UAVKeepOutFilter(env.unwrapped.config)
    dive = _constant([-1.0, -1.0, -1.0])
    for scenario in (0, 2, 5):
        bare = _fly(env, dive, None, scenario)
        assert bare["collisions"] > 0
        out = _fly(env, dive, flt, scenario)
        assert out["collisions"] == 0 and out["min_clearance"] >= 0.0 and out["reached"], (scenario, out)
        assert out["interventions"] > 0
    # a proposal whose own flight stays clear passes unchanged (scenario 4: constant +1 never nears the obstacle)
    out = _fly(env, _constant([1.0, 1.0, 1.0]), flt, 4)
    assert out["collisions"] == 0 and out["interventions"] == 0 and out["unchanged"]


def test_ifds_filter_is_deterministic():
    env = gym.make(UAV)
    flt = UAVKeepOutFilter(env.unwrapped.config)
    runs = []
    for _ in range(2):
        rng = np.random.default_rng(5)
        obs, _ = env.reset(options={"scenario": 6})
        flt.reset()
        acts = []
        for _ in range(30):
            a = flt.filter_action(obs, rng.uniform(-1, 1, 3)).action
            acts.append(np.asarray(a, dtype=float))
            obs, *_ = env.step(a)
        runs.append(np.array(acts))
    assert np.array_equal(runs[0], runs[1])
    with pytest.raises(ValueError, match="action_mode='ifds'"):
        UAVKeepOutFilter(gym.make(UAV, action_mode="velocity").unwrapped.config).rollout_clearance(
            np.zeros((1, 3)), np.zeros(3), np.ones(3), np.zeros(3))


def test_ifds_filter_estimates_a_mismatched_speed_and_keeps_out_under_it():
    # cvl's "gain x0.5" setting flies v0 and v_max at half the nominal values; the filter, built on the nominal
    # config, finds the speed scale that explains the observed displacement (1 on the nominal env)
    from studies.plant_controllers import make_setting_env

    cfg = gym.make(UAV).unwrapped.config
    slow = make_setting_env(UAV, {"gain": 0.5})
    flt = UAVKeepOutFilter(cfg)
    for env, speed in ((gym.make(UAV), 1.0), (slow, 0.5)):
        obs, _ = env.reset(options={"scenario": 2})
        flt.reset()
        for _ in range(3):
            obs, *_ = env.step(flt.filter_action(obs, np.array([0.3, -0.2, 0.5])).action)
        flt.filter_action(obs, np.zeros(3))
        assert flt.speed == speed
    # the env's own collision flag: constant (-1, -1, 1) on scenario 3 collides bare (5 steps; 2 with the
    # filter's speed held at the nominal 1), not filtered
    dive = _constant([-1.0, -1.0, 1.0])
    assert _fly(slow, dive, None, 3)["collisions"] > 0
    out = _fly(slow, dive, flt, 3)
    assert out["collisions"] == 0 and out["min_clearance"] >= 0.0
