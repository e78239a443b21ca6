"""Tabular suite: targets against hand-computed values, model discipline, settings, learning on Cliff Walking."""

import math

import gymnasium as gym
import numpy as np
import pytest

from learned_mpc.tabular import (
    DynaMPC,
    DynaQ,
    NStepTD,
    QLearning,
    TabularConfig,
    TabularModel,
    TabularRun,
    UnvisitedPairError,
    episodes_to_threshold,
    model_target,
    preset_config,
    run_tabular,
)
from learned_mpc.tabular.agents import model_rollout, rollout_targets
from learned_mpc.tabular.config import DYNA_MPC_UPDATES

# --- the N-step planning target (equ12, tabular) -------------------------------------------------------------
# A 1 x 5 corridor, states 0..4, actions 0 = left, 1 = right; 4 is terminal. Rewards -1 per step, +10 on
# entering 4. gamma = 0.5 so every number below is exact in binary.
LEFT, RIGHT = 0, 1


def corridor_model(skip=()):
    model = TabularModel(5, 2)
    for s in range(4):
        if (s, RIGHT) not in skip:
            model.update(s, RIGHT, 10.0 if s == 3 else -1.0, s + 1, s + 1 == 4)
    for s in range(1, 4):
        if (s, LEFT) not in skip:
            model.update(s, LEFT, -1.0, s - 1, False)
    return model


def corridor_q():
    q = np.zeros((5, 2))
    q[:, RIGHT] = [0.0, 2.0, 3.0, 4.0, 0.0]  # greedy is right everywhere
    q[:, LEFT] = [0.0, 1.0, 1.0, 1.0, 0.0]
    return q


def test_model_target_full_horizon_hand_computed():
    model, q = corridor_model(), corridor_q()
    # from (0, right): 0 -> 1 -> 2 -> 3, three rewards of -1, bootstrap 0.5^3 * max Q(3) = 0.125 * 4
    target, steps = model_target(q, model, 0, RIGHT, horizon=3, gamma=0.5)
    assert steps == 3
    assert target == -1 - 0.5 - 0.25 + 0.125 * 4.0
    assert model.lookups == 3


def test_model_target_stops_at_terminal_without_bootstrap():
    model, q = corridor_model(), corridor_q()
    q[4] = 100.0  # must not be used: 4 is terminal
    target, steps = model_target(q, model, 0, RIGHT, horizon=6, gamma=0.5)
    assert steps == 4
    assert target == -1 - 0.5 - 0.25 + 0.125 * 10.0


def test_model_target_stops_at_unvisited_pair_and_bootstraps_there():
    model, q = corridor_model(skip={(2, RIGHT)}), corridor_q()
    # greedy at 2 is right, which was never observed: stop at state 2, bootstrap 0.25 * max Q(2) = 0.25 * 3
    target, steps = model_target(q, model, 0, RIGHT, horizon=4, gamma=0.5)
    assert steps == 2
    assert target == -1 - 0.5 + 0.25 * 3.0
    assert model.lookups == 2  # (0, right) and (1, right); (2, right) was not read


def test_model_target_n1_is_one_step_q_target_and_first_step_can_be_real():
    model, q = corridor_model(), corridor_q()
    assert model_target(q, model, 1, LEFT, horizon=1, gamma=0.5) == (-1 + 0.5 * q[0].max(), 1)
    # a real first step replaces the model's outcome of (s, a) and is not a look-up
    lookups = model.lookups
    target, steps = model_target(q, model, 0, RIGHT, horizon=2, gamma=0.5, first=(5.0, 1, False))
    assert (target, steps) == (5.0 + 0.5 * -1.0 + 0.25 * 3.0, 2)
    assert model.lookups == lookups + 1


def test_model_target_on_cliff_walking_transitions():
    # Real CliffWalking-v1 steps from the start 36: up -> 24, right -> 25, right -> 26, each reward -1.
    env = gym.make("CliffWalking-v1")
    s, _ = env.reset(seed=0)
    model = TabularModel(48, 4)
    for a in (0, 1, 1):
        s2, r, term, trunc, _ = env.step(a)
        model.update(s, a, r, s2, term)
        s = s2
    assert model.pairs == [(36, 0), (24, 1), (25, 1)]
    q = np.zeros((48, 4))
    q[24, 1] = q[25, 1] = 0.5  # greedy right on the visited route
    q[26] = [-3.0, -2.0, -4.0, -5.0]
    target, steps = model_target(q, model, 36, 0, horizon=6, gamma=0.9)
    # 36 -up-> 24 -right-> 25 -right-> 26, then greedy at 26 is right (index 1), unvisited: bootstrap there
    assert steps == 3
    assert target == pytest.approx(-1 - 0.9 - 0.81 + 0.729 * -2.0, abs=1e-12)


def test_lookup_of_unvisited_pair_raises():
    model = TabularModel(5, 2)
    model.update(0, RIGHT, -1.0, 1, False)
    assert model.lookup(0, RIGHT) == (-1.0, 1, False)
    with pytest.raises(UnvisitedPairError, match=r"s=0, a=0"):
        model.lookup(0, LEFT)


class RecordingModel(TabularModel):
    """Records, for every outcome read, whether the pair had been observed at that moment."""

    def __init__(self, *args):
        super().__init__(*args)
        self.reads = []

    def lookup(self, s, a):
        self.reads.append(bool(self.visited[s, a]))
        return super().lookup(s, a)


def test_planning_never_reads_an_unvisited_pair():
    config = preset_config("dyna-mpc", horizon=6, n_planning=10)
    run = TabularRun(config, seed=3)
    run.agent.model = RecordingModel(48, 4)
    steps_before = []
    for _ in range(20):
        row = run.run_episode()
        steps_before.append(row["model_lookups"] / (row["length"] * (config.n_planning + 1)))
    reads = run.agent.model.reads
    assert len(reads) == run.agent.model_lookups > 0
    assert all(reads)
    # the early rollouts really were cut at unvisited pairs (otherwise every update would read ~N pairs)
    assert steps_before[0] < config.horizon - 1


# --- one Dyna-MPC planning update, by hand, in each of its three forms -----------------------------------------
class FixedDraw:
    """A stand-in generator whose every ``integers`` draw picks the model pair at ``index``."""

    def __init__(self, index):
        self.index = index

    def integers(self, low, high, size):
        assert 0 <= self.index < high
        return np.full(size, self.index)


def corridor_agent(form, horizon, skip=()):
    """Dyna-MPC with α 0.5, γ 0.5 on the corridor model and Q table above (Q(0, right) = 1 so every form moves it)."""
    config = TabularConfig("dyna-mpc", horizon=horizon, alpha=0.5, gamma=0.5, epsilon=0.0, n_planning=1,
                           dyna_mpc_update=form)
    agent = DynaMPC(config, 5, 2, np.random.default_rng(0))
    agent.model = corridor_model(skip)
    agent.q[:] = corridor_q()
    agent.q[0, RIGHT] = 1.0
    return agent


def plan_once(agent, pair):
    """One planning update of ``pair``; returns the changed entries {(s, a): (old, new)} and the counts spent."""
    before, lookups = agent.q.copy(), agent.model.lookups
    agent.rng = FixedDraw(agent.model.pairs.index(pair))
    agent.plan(1)
    changed = {(int(s), int(a)): (before[s, a], agent.q[s, a]) for s, a in zip(*np.nonzero(agent.q != before))}
    return changed, agent.value_updates, agent.model.lookups - lookups


# From (0, right), N = 3: 0 -> 1 -> 2 -> 3 (greedy right at 1 and 2), rewards -1, -1, -1, bootstrap max Q(3) = 4.
#   equ12: y_2 = -1 + 0.5*4 = 1,  y_1 = -1 - 0.5 + 0.25*4 = -0.5,  y_0 = -1 - 0.5 - 0.25 + 0.125*4 = -1.25
#   equ10: y_0 = -1 + 0.5*max Q(1) = 0,  y_1 = -1 + 0.5*max Q(2) = 0.5,  y_2 = -1 + 0.5*max Q(3) = 1
FULL = {
    # rollout: Q(s_n, a_n) += α γ^n (y_n - Q): 1 + 0.5(-1.25 - 1), 2 + 0.25(-0.5 - 2), 3 + 0.125(1 - 3)
    "rollout": ({(0, RIGHT): (1.0, -0.125), (1, RIGHT): (2.0, 1.375), (2, RIGHT): (3.0, 2.75)}, 3),
    # sampled pair: only Q(0, right) += α (y_0 - Q)
    "sampled-pair": ({(0, RIGHT): (1.0, -0.125)}, 1),
    # one-step (equ10): unit weights, one-step targets: 1 + 0.5(0 - 1), 2 + 0.5(0.5 - 2), 3 + 0.5(1 - 3)
    "one-step": ({(0, RIGHT): (1.0, 0.5), (1, RIGHT): (2.0, 1.25), (2, RIGHT): (3.0, 2.0)}, 3),
}
# From (2, right), N = 6: 2 -> 3 (-1) -> 4 (+10, terminal): the rollout stops at the terminal state, no bootstrap
# (Q(4) = 100 must not enter).  equ12: y_1 = 10, y_0 = -1 + 0.5*10 = 4.  equ10: y_0 = -1 + 0.5*max Q(3) = 1, y_1 = 10.
TERMINAL = {
    "rollout": ({(2, RIGHT): (3.0, 3.5), (3, RIGHT): (4.0, 5.5)}, 2),  # 3 + 0.5(4 - 3), 4 + 0.25(10 - 4)
    "sampled-pair": ({(2, RIGHT): (3.0, 3.5)}, 1),
    "one-step": ({(2, RIGHT): (3.0, 2.0), (3, RIGHT): (4.0, 7.0)}, 2),  # 3 + 0.5(1 - 3), 4 + 0.5(10 - 4)
}
# From (0, right), N = 6, (2, right) never observed: 0 -> 1 -> 2, greedy right at 2 is unvisited: stop at 2 and
# bootstrap there with max Q(2) = 3.  equ12: y_1 = -1 + 0.5*3 = 0.5, y_0 = -1 - 0.5 + 0.25*3 = -0.75.
# equ10: y_0 = -1 + 0.5*max Q(1) = 0, y_1 = 0.5.
UNVISITED = {
    "rollout": ({(0, RIGHT): (1.0, 0.125), (1, RIGHT): (2.0, 1.625)}, 2),  # 1 + 0.5(-0.75 - 1), 2 + 0.25(0.5 - 2)
    "sampled-pair": ({(0, RIGHT): (1.0, 0.125)}, 1),
    "one-step": ({(0, RIGHT): (1.0, 0.5), (1, RIGHT): (2.0, 1.25)}, 2),  # 1 + 0.5(0 - 1), 2 + 0.5(0.5 - 2)
}


@pytest.mark.parametrize("form", DYNA_MPC_UPDATES)
def test_one_planning_update_full_rollout_hand_computed(form):
    agent = corridor_agent(form, horizon=3)
    changed, writes, lookups = plan_once(agent, (0, RIGHT))
    assert changed == FULL[form][0]
    assert writes == FULL[form][1]
    assert lookups == 3  # (0, right), (1, right), (2, right): every form rolls out to find its targets


@pytest.mark.parametrize("form", DYNA_MPC_UPDATES)
def test_one_planning_update_stops_at_the_terminal_state(form):
    agent = corridor_agent(form, horizon=6)
    agent.q[4] = 100.0
    changed, writes, lookups = plan_once(agent, (2, RIGHT))
    assert changed == TERMINAL[form][0]
    assert writes == TERMINAL[form][1] and lookups == 2


@pytest.mark.parametrize("form", DYNA_MPC_UPDATES)
def test_one_planning_update_stops_at_an_unvisited_pair(form):
    agent = corridor_agent(form, horizon=6, skip={(2, RIGHT)})
    agent.model = RecordingModel(5, 2)
    for s in range(4):
        if s != 2:
            agent.model.update(s, RIGHT, 10.0 if s == 3 else -1.0, s + 1, s + 1 == 4)
    for s in range(1, 4):
        agent.model.update(s, LEFT, -1.0, s - 1, False)
    changed, writes, lookups = plan_once(agent, (0, RIGHT))
    assert changed == UNVISITED[form][0]
    assert writes == UNVISITED[form][1]
    assert lookups == 2 and all(agent.model.reads)  # (2, right) was never read


def test_the_real_step_is_a_sample_whose_first_step_is_real():
    # Rollout form, N = 2, n_planning 0: the real step (0, right, r = 5 -> 1) updates both pairs of its rollout.
    # y_1 = -1 + 0.5*max Q(2) = 0.5, y_0 = 5 - 0.5 + 0.25*3 = 5.25: Q(0, right) = 1 + 0.5*(5.25 - 1) = 3.125,
    # Q(1, right) = 2 + 0.25*(0.5 - 2) = 1.625. The real outcome is recorded in the model (overwriting -1).
    agent = corridor_agent("rollout", horizon=2)
    agent.config.n_planning = 0
    assert agent.start(0) == RIGHT  # ε = 0, greedy right at 0
    agent.step(5.0, 1, False, False)
    assert agent.q[0, RIGHT] == 3.125 and agent.q[1, RIGHT] == 1.625
    assert agent.value_updates == 2 and agent.model.lookups == 1  # only (1, right) read from the model
    assert agent.model.lookup(0, RIGHT) == (5.0, 1, False)


def test_rollout_targets_match_model_target_and_check_their_input():
    model, q = corridor_model(), corridor_q()
    states, actions, rewards, done = model_rollout(q, model, 0, RIGHT, horizon=6)
    assert (states, actions, rewards, done) == ([0, 1, 2, 3, 4], [RIGHT] * 4, [-1.0, -1.0, -1.0, 10.0], True)
    ys = rollout_targets(q, states, rewards, done, 0.5)
    for n in range(4):  # y_{k+n} is the equ12 target of the n-th pair over the rest of the rollout
        assert ys[n] == model_target(q, model, states[n], actions[n], horizon=6 - n, gamma=0.5)[0]
    with pytest.raises(ValueError, match="form must be one of"):
        rollout_targets(q, states, rewards, done, 0.5, form="two-step")
    with pytest.raises(ValueError, match="one more entry"):
        rollout_targets(q, states[:-1], rewards, done, 0.5)


@pytest.mark.parametrize("form", DYNA_MPC_UPDATES)
def test_optimal_values_are_a_fixed_point_of_every_form(form):
    # With the complete, exact model of CliffWalking-v1 and Q = Q* (value iteration), no update moves Q.
    P = gym.make("CliffWalking-v1").unwrapped.P
    agent = DynaMPC(preset_config("dyna-mpc", horizon=6, dyna_mpc_update=form), 48, 4, np.random.default_rng(0))
    for s in range(48):
        for a in range(4):
            (_, s2, r, term), = P[s][a]
            agent.model.update(s, a, r, s2, term)
    agent.q[:] = optimal_q()
    agent.plan(200)
    np.testing.assert_allclose(agent.q, optimal_q(), atol=1e-9)
    assert agent.value_updates >= 200


# --- n-step TD against hand-computed returns -------------------------------------------------------------------
def drive(agent, start, transitions):
    """Feed (r, s_next, terminated, truncated) steps to an agent; return the actions it chose."""
    actions = [agent.start(start)]
    for r, s_next, term, trunc in transitions:
        actions.append(agent.step(r, s_next, term, trunc))
    return actions


def test_n_step_q_learning_hand_computed_terminated_and_truncated():
    config = TabularConfig("n-step-td", horizon=2, alpha=1.0, gamma=0.5, epsilon=0.0)
    agent = NStepTD(config, 5, 2, np.random.default_rng(0))
    agent.q[:] = 0.0
    agent.q[3] = [8.0, 6.0]
    steps = [(1.0, 1, False, False), (2.0, 2, False, False), (4.0, 3, True, False)]
    acts = drive(agent, 0, steps)
    assert acts[-1] is None
    a0, a1, a2 = acts[:3]
    assert agent.q[0, a0] == 1 + 0.5 * 2 + 0.25 * 0.0  # max Q(2) = 0 when the update was made
    assert agent.q[1, a1] == 2 + 0.5 * 4  # terminal: no bootstrap from Q(3)
    assert agent.q[2, a2] == 4
    assert agent.value_updates == 3

    agent = NStepTD(config, 5, 2, np.random.default_rng(0))
    agent.q[3] = [8.0, 6.0]
    acts = drive(agent, 0, [(1.0, 1, False, False), (2.0, 2, False, False), (4.0, 3, False, True)])
    a0, a1, a2 = acts[:3]
    assert agent.q[1, a1] == 2 + 0.5 * 4 + 0.25 * 8.0  # truncated: bootstrap with max Q(3)
    assert agent.q[2, a2] == 4 + 0.5 * 8.0


def test_n_step_sarsa_bootstraps_on_the_behaviour_action():
    config = TabularConfig("n-step-td", horizon=2, alpha=1.0, gamma=0.5, epsilon=0.0, sarsa=True)
    agent = NStepTD(config, 5, 2, np.random.default_rng(0))
    agent.q[2] = [7.0, 3.0]  # greedy (epsilon 0) action at 2 is 0
    acts = drive(agent, 0, [(1.0, 1, False, False), (2.0, 2, False, False)])
    assert acts[2] == 0
    assert agent.q[0, acts[0]] == 1 + 0.5 * 2 + 0.25 * 7.0


def test_tree_backup_cuts_the_sum_at_a_non_greedy_action():
    config = TabularConfig("n-step-td", horizon=3, alpha=1.0, gamma=0.5, epsilon=0.0, tree_backup=True)
    agent = NStepTD(config, 6, 2, np.random.default_rng(0))
    agent.q[1] = [2.0, 2.0]
    agent.q[2] = [5.0, 9.0]
    a0 = agent.start(0)
    agent.step(1.0, 1, False, False)
    agent._actions[1] = 0  # tied at 1: greedy either way
    agent.step(2.0, 2, False, False)
    agent._actions[2] = 0  # non-greedy at 2 (Q(2,0) = 5 < 9): the target stops at s_2
    agent.step(4.0, 3, False, False)
    assert agent.q[0, a0] == 1 + 0.5 * 2 + 0.25 * 9.0


@pytest.mark.parametrize(("pair", "kwargs"), [
    (("n-step-td", "q-learning"), {"horizon": 1, "epsilon": 0.01}),
    *((("dyna-mpc", "dyna-q"), {"horizon": 1, "dyna_mpc_update": form}) for form in DYNA_MPC_UPDATES),
])
def test_n_equals_one_reduces_exactly(pair, kwargs):
    a = run_tabular(preset_config(pair[0], **kwargs), episodes=40, seed=5)
    b = run_tabular(preset_config(pair[1]), episodes=40, seed=5)
    np.testing.assert_array_equal(a.agent.q, b.agent.q)
    assert a.episode_rows == b.episode_rows


# --- compute accounting ---------------------------------------------------------------------------------------
def test_compute_accounting_per_real_step():
    ql = run_tabular(preset_config("q-learning"), episodes=5, seed=0)
    assert ql.agent.value_updates == ql.total_steps and ql.agent.model_lookups == 0
    dq = run_tabular(preset_config("dyna-q", n_planning=7), episodes=5, seed=0)
    assert dq.agent.value_updates == 8 * dq.total_steps
    assert dq.agent.model_lookups == 7 * dq.total_steps  # the real update reads the real transition
    sp = run_tabular(preset_config("dyna-mpc", horizon=3, n_planning=7, dyna_mpc_update="sampled-pair"),
                     episodes=5, seed=0)
    assert sp.agent.value_updates == 8 * sp.total_steps  # one write per sample
    assert 7 * sp.total_steps <= sp.agent.model_lookups <= (7 * 3 + 2) * sp.total_steps
    rows = sp.episode_rows
    assert sum(r["model_lookups"] for r in rows) == rows[-1]["cumulative_model_lookups"] == sp.agent.model_lookups
    assert all(r["value_updates_per_step"] == 8 for r in rows)
    for form in ("rollout", "one-step"):
        dm = run_tabular(preset_config("dyna-mpc", horizon=3, n_planning=7, dyna_mpc_update=form), episodes=5, seed=0)
        # one write per pair of each rollout: a planning rollout of M pairs reads M outcomes, the real one M - 1
        assert dm.agent.value_updates == dm.agent.model_lookups + dm.total_steps
        assert 8 * dm.total_steps < dm.agent.value_updates <= 8 * 3 * dm.total_steps


# --- settings -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "message"), [
    ({"algo": "n-step-td", "horizon": 0}, "horizon must be > 0"),
    ({"algo": "dyna-mpc", "horizon": -2}, "horizon must be > 0"),
    ({"algo": "n-step-td", "horizon": 2.5}, "horizon must be an integer"),
    ({"algo": "q-learning", "alpha": 0.0}, r"alpha must be in \(0, 1\]"),
    ({"algo": "q-learning", "alpha": 1.5}, r"alpha must be in \(0, 1\]"),
    ({"algo": "dyna-q", "alpha": -0.1}, r"alpha must be in \(0, 1\]"),
    ({"algo": "q-learning", "gamma": 1.1}, r"gamma must be in \[0, 1\]"),
    ({"algo": "q-learning", "epsilon": -0.5}, r"epsilon must be in \[0, 1\]"),
    ({"algo": "q-learning", "horizon": 3}, "horizon must be 1"),
    ({"algo": "q-learning", "n_planning": 5}, "n_planning must be 0"),
    ({"algo": "dyna-q", "n_planning": -1}, "n_planning must be >= 0"),
    ({"algo": "dyna-q", "sarsa": True}, "sarsa=True applies to n-step-td"),
    ({"algo": "sarsa"}, "algo must be one of"),
    ({"algo": "q-learning", "eval_max_steps": 0}, "eval_max_steps must be > 0"),
    ({"algo": "dyna-mpc", "dyna_mpc_update": "rollouts"},
     r"dyna_mpc_update must be one of \['rollout', 'sampled-pair', 'one-step'\], got 'rollouts'"),
    ({"algo": "dyna-q", "dyna_mpc_update": "one-step"}, "dyna_mpc_update='one-step' applies to dyna-mpc only"),
])
def test_bad_settings_raise_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TabularConfig(**kwargs)


def test_presets_and_unknown_fields():
    paper = preset_config("dyna-mpc", "paper")
    assert (paper.alpha, paper.gamma, paper.epsilon, paper.n_planning, paper.horizon) == (0.1, 0.9, 0.01, 20, 2)
    assert paper.dyna_mpc_update == "rollout"  # Algorithm 2 as equ11/equ12 read; the other forms are ablations
    assert preset_config("dyna-mpc", dyna_mpc_update="one-step").dyna_mpc_update == "one-step"
    assert preset_config("n-step-td", "paper").epsilon == 0.1
    assert preset_config("n-step-td", "tuned").epsilon == 0.01
    assert TabularConfig("q-learning", alpha=1.0).alpha == 1.0  # alpha = 1 is allowed
    with pytest.raises(TypeError, match="n_plannig"):
        preset_config("dyna-q", n_plannig=3)
    with pytest.raises(ValueError, match="preset must be one of"):
        preset_config("dyna-q", "best")


def test_non_discrete_env_is_rejected():
    with pytest.raises(ValueError, match="Discrete observation"):
        TabularRun(preset_config("q-learning"), env_id="CartPole-v1")


# --- evaluation and thresholds ---------------------------------------------------------------------------------
def test_greedy_evaluation_is_capped():
    # All-zero Q: the greedy action is 0 (up) everywhere, so the walker climbs to the top wall and stays there.
    run = TabularRun(preset_config("q-learning", eval_max_steps=7), seed=0)
    assert run.evaluate() == (-7.0, 0.0)
    run.agent.q[:] = 0.0
    run.agent.q[36, 0] = run.agent.q[24:35, 1] = run.agent.q[35, 2] = 1.0  # the optimal route
    run.config.eval_max_steps = 100
    assert run.evaluate() == (-13.0, 0.0)


def test_episodes_to_threshold_needs_the_threshold_to_hold():
    assert episodes_to_threshold([-20, -13, -15, -13, -13, -13]) == 4  # the last 3 hold (SPEC 8's least span)
    assert episodes_to_threshold([-13, -13, -13]) == 1
    assert episodes_to_threshold([-20, -13, -15, -13, -13]) is None  # 2 at the end: reached at the end, no hold
    assert episodes_to_threshold([-13, -20]) is None
    assert episodes_to_threshold([]) is None


def test_training_truncation_is_not_termination():
    run = run_tabular(preset_config("q-learning", max_episode_steps=5), episodes=4, seed=0)
    assert all(r["length"] <= 5 for r in run.episode_rows)
    assert not any(r["terminated"] for r in run.episode_rows if r["length"] == 5)
    budget = run_tabular(preset_config("dyna-q"), steps=123, seed=0)
    assert budget.total_steps == 123


def test_same_seed_same_rows_other_seed_other_rows():
    a = run_tabular(preset_config("dyna-mpc", horizon=3), episodes=15, seed=11)
    b = run_tabular(preset_config("dyna-mpc", horizon=3), episodes=15, seed=11)
    c = run_tabular(preset_config("dyna-mpc", horizon=3), episodes=15, seed=12)
    assert a.episode_rows == b.episode_rows and a.eval_rows == b.eval_rows
    assert a.episode_rows != c.episode_rows


# --- learning on Cliff Walking ---------------------------------------------------------------------------------
def optimal_q(gamma=0.9):
    """Q* of CliffWalking-v1 by value iteration on the env's own transition table (an independent truth)."""
    P = gym.make("CliffWalking-v1").unwrapped.P
    q = np.zeros((48, 4))
    for _ in range(200):
        for s in range(48):
            for a in range(4):
                (_, s2, r, term), = P[s][a]
                q[s, a] = r + (0.0 if term else gamma * q[s2].max())
    return q


OPTIMAL_ROUTE_STATES = [36, *range(24, 36)]


@pytest.mark.parametrize(("algo", "kwargs", "episodes", "values_tol"), [
    ("q-learning", {}, 500, 1e-6),
    ("n-step-td", {"horizon": 3, "epsilon": 0.1, "alpha": 0.5, "tree_backup": True}, 1500, None),
    ("dyna-q", {}, 150, 1e-6),
    ("dyna-mpc", {"horizon": 2}, 150, 1e-6),
    ("dyna-mpc", {"horizon": 3}, 150, 1e-6),
    ("dyna-mpc", {"horizon": 6}, 150, 1e-6),
])
def test_greedy_policy_reaches_the_optimal_return(algo, kwargs, episodes, values_tol):
    run = run_tabular(preset_config(algo, **kwargs), episodes=episodes, seed=1)
    if values_tol is not None:  # the values along the optimal route are the optimal values
        route = OPTIMAL_ROUTE_STATES
        np.testing.assert_allclose(run.agent.q.max(axis=1)[route], optimal_q().max(axis=1)[route], atol=values_tol)
    returns = run.eval_returns()
    assert returns[0] < -13  # it starts far from optimal ...
    assert episodes_to_threshold(returns) is not None  # ... and ends holding -13
    # the greedy route of the learned table is the 13-step optimum: up, 11 x right, down
    env = gym.make("CliffWalking-v1")
    s, _ = env.reset(seed=0)
    route = []
    for _ in range(13):
        a = run.agent.act(s)
        route.append(a)
        s, r, term, trunc, _ = env.step(a)
    assert term and route == [0] + [1] * 11 + [2]


def test_dyna_mpc_n2_needs_fewer_episodes_than_q_learning_over_10_seeds():
    def to_threshold(algo, episodes, **kwargs):
        return [episodes_to_threshold(run_tabular(preset_config(algo, **kwargs), episodes=episodes, seed=s)
                                      .eval_returns()) for s in range(10)]

    # measured: Dyna-MPC holds from episodes 7-15, Q-learning from 337-386; Dyna-MPC's 100 episodes (it then holds
    # for 85 or more) cost what its 500 did five times over
    mpc = to_threshold("dyna-mpc", 100, horizon=2)
    ql = to_threshold("q-learning", 500)
    assert None not in mpc and None not in ql, (mpc, ql)
    assert np.median(mpc) < np.median(ql)
    assert max(mpc) < min(ql), (mpc, ql)  # not only the median: every seed


def test_agents_implement_the_controller_protocol():
    from mpc_bridge.controller import Controller

    for cls, algo in ((QLearning, "q-learning"), (NStepTD, "n-step-td"), (DynaQ, "dyna-q"), (DynaMPC, "dyna-mpc")):
        agent = cls(preset_config(algo), 48, 4, np.random.default_rng(0))
        assert isinstance(agent, Controller)
        agent.q[36] = [0.0, 0.0, 0.0, 1.0]
        assert agent.act(36) == 3
        agent.reset(seed=1)


def test_evaluation_every_k_episodes_maps_the_threshold_to_episodes():
    every = run_tabular(preset_config("dyna-mpc", horizon=3, eval_every=5), episodes=60, seed=4)
    assert [r["episode"] for r in every.eval_rows] == list(range(5, 61, 5))
    full = run_tabular(preset_config("dyna-mpc", horizon=3), episodes=60, seed=4)
    assert every.eval_returns() == full.eval_returns()[4::5]  # evaluation does not disturb training
    index = episodes_to_threshold(every.eval_returns())
    assert index is not None and every.episodes_to_threshold() == 5 * index


# --- the paper-cliffwalking report: first hold and verdicts from results.csv rows ---------------------------------
def _rows(method, holds_at, episodes=20, seeds=range(100, 110)):
    """Curves at -100 until episode ``h`` (per seed), then -13 to the end; ``None``: never reaches -13."""
    return [{"method": method, "seed": s, "episode": e, "eval_return": -13.0 if h is not None and e >= h else -100.0}
            for s, h in zip(seeds, holds_at) for e in range(1, episodes + 1)]


def test_report_claims_read_first_hold_with_rliable_intervals():
    from studies.cliffwalking_report import claim_rows, hold_by_run

    rows = (_rows("fast", [2] * 10) + _rows("slow", [15] * 10) + _rows("never", [None] * 10)  # never: later than any
            + _rows("mixed", [2, 15] * 5))
    holds = hold_by_run(rows)
    assert holds["fast"] == dict.fromkeys(range(100, 110), 2.0) and holds["slow"][105] == 15.0
    assert all(math.isnan(h) for h in holds["never"].values())
    claims = [("fast before slow", "fast", "slow"), ("never before never", "never", "never"),
              ("mixed before slow", "mixed", "slow"), ("fast before absent", "fast", "absent")]
    out = {c["claim"]: c for c in claim_rows(rows, claims, reps=100)}
    assert (out["fast before slow"]["p"], out["fast before slow"]["verdict"]) == (1.0, "agrees")
    assert (out["never before never"]["p"], out["never before never"]["verdict"]) == (0.5, "disagrees")  # a tie
    # half the seeds earlier, half tied: P = 0.5 * 1 + 0.5 * 0.5 = 0.75, the interval straddles 0.5 or not
    assert out["mixed before slow"]["p"] == pytest.approx(0.75)
    assert out["mixed before slow"]["low"] <= 0.75 <= out["mixed before slow"]["high"]
    assert out["fast before absent"]["verdict"] == "not run"
    assert out["fast before slow"]["method_hold"]["median"] == 2.0
    assert "interim" not in out["fast before slow"]
    # 10 of 12 planned "fast" seeds done: the verdict stands as of now, marked; the table says so under it
    from studies.cliffwalking_report import _claims_markdown

    table = claim_rows(rows, claims[:1], reps=100, planned={"fast": 12, "slow": 10})
    assert table[0]["verdict"] == "agrees" and table[0]["interim"] == "interim: 10/10 of 12/10 seeds"
    text = "\n".join(_claims_markdown("t", table))
    assert "| **agrees** (interim: 10/10 of 12/10 seeds) |" in text and "1 of 1 claims are interim." in text
