"""The "+ safety filter" rows of classical-vs-learned and compare (issue 28 part 5): an evaluation-time filter of
the stored agents, against independent truths (the filter's own projection, the plant's bounds, the store)."""

from __future__ import annotations

import csv

import control
import numpy as np
import pytest

import mpc_bridge  # noqa: F401  (registers the envs)
import studies.classical_vs_learned as cvl
from mpc_bridge.envs import EnvSpec, from_control, register_env_spec

# a double integrator (position, velocity) at 0.1 s that starts moving toward its position bound 1: with no braking
# it leaves the bound within 10 steps from every start; with full braking from every start it stays inside
DI = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), 0)


def _drift(env_id: str = "test/DriftDI-v0") -> str:
    return from_control(DI, id=env_id, G=np.diag([1.0, 0.1]), E=[[0.01]], u_min=-1, u_max=1, x0_low=[0.0, 0.5],
                        x0_high=[0.3, 0.8], max_steps=50, dt=0.1, x_min=[-1, -1.5], x_max=[1, 1.5], horizon=15,
                        replace=True)


class _Push:
    """Always full throttle toward the bound (the proposal a filter must change)."""

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return np.array([1.0])


def test_the_guard_applies_the_filters_projection_and_counts_each_episode():
    """The row's controller applies what a SafetyFilter built on the c2d matrices gives for the same state and
    proposal, the state never leaves the bounds, and the per-episode counts are the hand count of changed actions."""
    import gymnasium as gym

    from linear_mpc import SafetyFilter

    env_id = _drift()
    env = gym.make(env_id)
    guard = cvl.guarded(env_id, _Push(), **cvl.FILTER_DEFAULTS)
    A, B = (np.asarray(m) for m in (control.c2d(DI, 0.1).A, control.c2d(DI, 0.1).B))
    twin = SafetyFilter((A, B), 15, x_min=[-1, -1.5], x_max=[1, 1.5], u_min=-1, u_max=1, G=np.diag([1.0, 0.1]),
                        E=[[0.01]], solver="daqp")
    hand = []
    for episode in range(2):
        obs, _ = env.reset(seed=episode)
        guard.reset(seed=episode)
        twin.reset()
        changed = 0
        for _ in range(50):
            a = guard.act(obs)
            assert np.allclose(a, twin.filter(obs, np.array([1.0])).u, rtol=0, atol=1e-5)
            changed += int(not np.array_equal(a, [1.0]))
            obs, _, _, trunc, info = env.step(a)
            assert info["violation"] == 0 and obs[0] <= 1.0
            if trunc:
                break
        hand.append(changed)
    counts = guard.episode_counts()
    assert [c["interventions"] for c in counts] == hand and all(h > 20 for h in hand)
    assert [c["steps"] for c in counts] == [50, 50] and all(c["uncertified"] == 0 for c in counts)
    assert guard.identity["filter"]["horizon"] == 15 and guard.identity["filter"]["solver"] == "daqp"


def test_a_start_outside_the_filters_feasible_set_gets_the_backup_controller_and_is_counted():
    A, B = (np.asarray(m) for m in (control.c2d(DI, 0.1).A, control.c2d(DI, 0.1).B))
    K, _, _ = control.dlqr(A, B, np.diag([1.0, 0.1]), [[0.01]])  # the invariant set's LQR law
    guard = cvl.guarded(_drift(), _Push())
    guard.reset()
    x = np.array([0.99, 1.4])  # cannot stop before 1: infeasible, and no stored plan yet
    assert np.allclose(guard.act(x), np.clip(-np.asarray(K) @ x, -1, 1), atol=1e-9)
    assert guard.episode_counts()[0]["uncertified"] == 1


class _Dive:
    """The UAV's IFDS parameters all at -1 (the learners' action space): on scenario 6 it flies into the obstacle."""

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return -np.ones(3)


def _fly(env, ctrl, scenario):
    obs, _ = env.reset(seed=0, options={"scenario": scenario})
    ctrl.reset(seed=0)
    hits = steps = 0
    while True:
        obs, _, term, trunc, info = env.step(ctrl.act(obs))
        hits, steps = hits + int(info["collision"]), steps + 1
        if term or trunc:
            return hits, steps


def test_the_uav_row_guards_the_learners_ifds_actions_with_its_declared_keepout_filter():
    """The UAV's row takes the filter its declaration names, in the learners' own (IFDS) action mode: a proposal
    that collides on 6 steps of evaluation scenario 6 (the env's own collision flag) flies it without one, and the
    per-episode counts add up to the flight."""
    import gymnasium as gym

    env = gym.make(cvl.UAV)  # the learners' env: IFDS actions, the env's default
    assert _fly(env, _Dive(), 6)[0] >= 3
    guard = cvl.guarded(cvl.UAV, _Dive(), **cvl.FILTER_DEFAULTS)
    hits, steps = _fly(env, guard, 6)
    assert hits == 0
    (counts,) = guard.episode_counts()
    assert counts["steps"] == steps and 0 < counts["interventions"] <= steps
    assert guard.identity["filter"]["kind"] == "UAVKeepOutFilter"
    assert guard.identity["filter"]["action_mode"] == "ifds"


def test_reasons_for_envs_without_rows_and_the_full_grid():
    from studies.jobs import canonical_options

    assert cvl.filter_reason(_drift()) is None
    assert cvl.filter_reason("CartPole-v1") is None  # the closest safe action of the two pushes
    assert cvl.filter_reason("mpc_bridge/CartPoleContinuous-v0") is None
    assert cvl.filter_reason("Pendulum-v1").startswith("the safety filter needs state bounds to keep")
    assert cvl.filter_reason(cvl.UAV) is None  # its declaration names its own filter (the keep-out one)
    register_env_spec(EnvSpec(id="test/NoPlantRows-v0"), entry_point="gymnasium.envs.classic_control:PendulumEnv",
                      replace=True)
    assert cvl.filter_reason("test/NoPlantRows-v0").startswith("the safety filter needs a plant declaration")
    assert "learned controllers + safety filter" in cvl.left_out_controllers("Pendulum-v1")
    # the full grid: each learned evaluation on the CartPoles once more behind the filter, the same training run
    specs = cvl.build(False, None)

    def key(s, method):
        return s.options["env_id"], method, s.options["mismatch"], s.options["seed"], repr(s.options["train"])

    plain = {key(s, s.options["method"]) for s in specs if s.kind == "evaluate-learned"}
    guarded = [s for s in specs if s.kind == "evaluate-learned-filtered"]
    assert len(guarded) == 126 + 54 and {s.options["env_id"] for s in guarded} == {"CartPole-v1", cvl.CARTPOLE_C,
                                                                                   cvl.UAV}
    assert {key(s, s.options["method"][: -len(cvl.FILTERED)]) for s in guarded} <= plain
    assert cvl.QUICK["safety_filter"] is False  # the quick preset runs none (this file runs them)
    kind, train = cvl.train_options("Pendulum-v1", "ddpg", 300, 100, cvl.Setting("nominal"), quick=True)
    base = {"env_id": "Pendulum-v1", "train_kind": kind, "train": train, "role": "policy", "method": "p"}
    with pytest.raises(ValueError, match=r"no '\+ safety filter' row for Pendulum-v1: the safety filter needs state"):
        canonical_options("evaluate-learned-filtered", base)
    kind, train = cvl.train_options(_drift(), "ddpg", 300, 100, cvl.Setting("nominal"), quick=True)
    base = {**base, "env_id": _drift(), "train_kind": kind, "train": train}
    assert canonical_options("evaluate-learned-filtered", base)["filter"] == cvl.FILTER_DEFAULTS
    with pytest.raises(ValueError, match=r"filter options \['eps'\] unknown; valid: \['fallback', 'horizon'"):
        canonical_options("evaluate-learned-filtered", {**base, "filter": {"eps": 1}})


def test_rows_from_the_stored_agents_beside_the_unfiltered_ones(tmp_path):
    """Every learned controller of the grid gets a "+ safety filter" evaluation of the same training run; through the
    runner and run store (the model-free row here, the cheapest), the filtered row is computed from the stored agent
    (one training, no more) and on this linear plant has no violation."""
    from studies.runner import run_study
    from studies.spec import Study, register_study

    env_id = _drift()
    true, identified, _ = cvl.methods(env_id)
    preset = {"envs": (env_id,), "seeds": 1, "budgets": (200,), "episodes": 2,
              "settings": {env_id: (cvl.Setting("nominal"),)}, "mismatch_budgets": (200,), "quick": True,
              "skip": {(env_id, m) for m in true + identified}, "planner": {"iterations": 2, "grad_steps": 0}}
    learned = ["LearnedMPC (DDPG-MPC N=2)", "policy (DDPG-MPC N=2)", "model-free (DDPG)"]
    specs = cvl.grid(preset)
    pairs = {(s.options["method"], s.kind): s.options["train"] for s in specs if s.kind.startswith("evaluate-learned")}
    assert set(pairs) == {(m, "evaluate-learned") for m in learned} | {
        (m + cvl.FILTERED, "evaluate-learned-filtered") for m in learned}
    assert all(pairs[(m + cvl.FILTERED, "evaluate-learned-filtered")] == pairs[(m, "evaluate-learned")]
               for m in learned)
    preset["skip"] |= {(env_id, m) for m in learned[:2]}

    def report(rows, runs, folder):
        return cvl.report(rows, runs, folder, name="test-safety-rows", left_out={env_id: {}})

    register_study(Study(name="test-safety-rows", description="filtered rows", build=lambda q, n, f: cvl.grid(preset),
                         report=report))
    folder = run_study("test-safety-rows", out=tmp_path, quick=True, workers=1, log=lambda line: None)
    rows = {r["method"]: r for r in csv.DictReader(open(folder / "results.csv"))}
    plain, guarded = rows["model-free (DDPG)"], rows["model-free (DDPG)" + cvl.FILTERED]
    assert len(rows) == 2 and len(list((tmp_path / "runs").glob("train-*"))) == 1
    assert guarded["kind"] == cvl.FILTER_KIND and int(guarded["violations"]) == 0
    assert int(guarded["uncertified"]) == 0 and float(guarded["intervention_rate"]) > 0
    assert plain["intervention_rate"] == "" and guarded["notes"].split(";")[0] == plain["notes"]
    # direction only (a 200-step learner): the unfiltered policy leaves the bounds of this drifting plant
    assert int(plain["violations"]) > 0
    text = (folder / "summary.md").read_text()
    assert "### The safety filter rows" in text and "| test/DriftDI-v0 | nominal | 200 | model-free (DDPG) |" in text
