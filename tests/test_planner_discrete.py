"""LearnedMPC over Discrete action spaces: exact enumeration, categorical CEM, CartPole-v1 with its known model.

The truth of the small problems is an independent numpy brute force over every plan (``itertools.product``);
CartPole-v1's truth is the env itself.
"""

import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch

from learned_mpc.planner import LearnedMPC
from mpc_bridge.dynamics import cartpole

# A discretised LQ problem: the double integrator with the force taken from LEVELS by the action index.
A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([0.005, 0.1])
G = np.diag([1.0, 0.1])
E = 0.05
LEVELS = np.array([-4.0, -1.5, 0.0, 1.0, 3.0])  # asymmetric, so no two plans tie by symmetry
P_TERMINAL = np.diag([5.0, 2.0])
START = 2  # the env's actions are 2..6 (gymnasium's Discrete(start=...)), index = action - START
SPACE = gym.spaces.Discrete(len(LEVELS), start=START)

At, Bt, Gt, Pt, Lt = (torch.as_tensor(M, dtype=torch.float32) for M in (A, B, G, P_TERMINAL, LEVELS))


def dyn(s, a):
    u = Lt[a - START]
    return s @ At.T + u[:, None] * Bt


def rew(s, a):
    u = Lt[a - START]
    return -((s @ Gt) * s).sum(1) - E * u**2


def value(s):
    return -((s @ Pt) * s).sum(1)


def brute_force(x0, horizon):
    """Every plan's return with numpy (independent of the planner): the best plan, its return, all returns sorted.

    Plans are rolled out all at once (``(n**N, N)`` index array); ties go to the first plan in lexicographic
    order, as ``numpy.argmax`` does.
    """
    plans = np.array(list(itertools.product(range(len(LEVELS)), repeat=horizon)), dtype=int).reshape(-1, horizon)
    x = np.tile(np.asarray(x0, dtype=float), (len(plans), 1))
    total = np.zeros(len(plans))
    for k in range(horizon):
        u = LEVELS[plans[:, k]]
        total -= np.einsum("bi,ij,bj->b", x, G, x) + E * u * u
        x = x @ A.T + u[:, None] * B
    total -= np.einsum("bi,ij,bj->b", x, P_TERMINAL, x)
    best = int(np.argmax(total))
    return plans[best] + START, total[best], np.sort(total)[::-1]


X0S = [np.array([1.0, -0.5]), np.array([-0.8, 1.2]), np.array([0.3, 0.9])]


@pytest.mark.parametrize("horizon", [1, 3, 5])
def test_enumeration_finds_the_brute_force_optimum_exactly(horizon):
    p = LearnedMPC(dyn, rew, value, horizon, SPACE, seed=0)
    assert p._enumerate  # 5**5 = 3125 <= 4096: the default "cem" enumerates
    for x0 in X0S:
        plan, best, returns = brute_force(x0, horizon)
        assert returns[0] - returns[1] > 1e-4  # a unique optimum, above float32 round-off
        a = p.act(x0)
        assert isinstance(a, np.integer) and SPACE.contains(a)
        assert np.array_equal(p.last_result.plan, plan)
        assert a == plan[0]
        assert p.last_result.value == pytest.approx(best, rel=1e-5)
        assert p.last_result.evaluations == len(LEVELS) ** horizon


def test_categorical_cem_finds_the_optimum_with_high_probability():
    # N = 7: 5**7 = 78125 plans, above enumerate_max, so "cem" is the categorical CEM (512 samples x 10
    # iterations evaluate at most 5121 plans, 6.6% of them). Over 20 seeds it must find the optimal first
    # action at least 18 times and, when it does not, come within 1% of the optimal return.
    horizon = 7
    x0 = X0S[0]
    plan, best, returns = brute_force(x0, horizon)
    hits = 0
    for seed in range(20):
        p = LearnedMPC(dyn, rew, value, horizon, SPACE, seed=seed, samples=512, elites=32, iterations=10)
        assert not p._enumerate
        a = p.act(x0)
        assert SPACE.contains(a)
        hits += int(a == plan[0])
        assert p.last_result.value >= best - 0.01 * abs(best)
        assert p.last_result.evaluations < 0.07 * len(returns)
    print(f"categorical CEM found the optimal first action on {hits} of 20 seeds")
    assert hits >= 18, hits


def test_categorical_cem_can_fail_with_a_tiny_budget():
    # The probability test above is not vacuous: one iteration of 4 samples rarely finds the optimum.
    horizon = 7
    x0 = X0S[0]
    _, best, _ = brute_force(x0, horizon)
    values = []
    for seed in range(10):
        p = LearnedMPC(dyn, rew, value, horizon, SPACE, seed=seed, samples=4, elites=2, iterations=1)
        p.act(x0)
        values.append(p.last_result.value)
    assert np.mean(np.isclose(values, best, rtol=1e-5)) < 0.5


@pytest.mark.parametrize("enumerate_max", [4096, 0])
def test_same_seed_same_plan(enumerate_max):
    def run(seed):
        p = LearnedMPC(dyn, rew, value, 6, SPACE, seed=seed, samples=64, elites=8, iterations=3,
                       enumerate_max=enumerate_max)
        return [p.act(x0) for x0 in X0S], p.last_result.plan

    (a1, plan1), (a2, plan2) = run(3), run(3)
    assert a1 == a2 and np.array_equal(plan1, plan2)


def test_warm_start_from_the_actor_and_the_shifted_plan():
    # An actor that plays the optimal plan's first action everywhere is a candidate: a one-sample search keeps
    # its plan whenever that plan is better than the single draw.
    horizon = 7
    x0 = X0S[0]
    plan, best, _ = brute_force(x0, horizon)

    def actor(s):
        return torch.full((s.shape[0],), int(plan[0]), dtype=torch.int64)

    p = LearnedMPC(dyn, rew, value, horizon, SPACE, proposal=actor, seed=0, samples=2, elites=1, iterations=1,
                   enumerate_max=0)
    p.act(x0)
    actor_plan = np.full(horizon, plan[0])
    assert p.last_result.value >= _plan_return(x0, actor_plan) - 1e-5
    # the shifted plan is kept as a candidate at the next step
    first = p.last_result.plan.copy()
    x1 = A @ x0 + B * LEVELS[first[0] - START]
    p.act(x1)
    shifted = np.concatenate([first[1:], [plan[0]]])
    assert p.last_result.value >= max(_plan_return(x1, shifted), _plan_return(x1, actor_plan)) - 1e-5


def _plan_return(x0, plan):
    x, total = np.array(x0, dtype=float), 0.0
    for u in LEVELS[np.asarray(plan) - START]:
        total -= x @ G @ x + E * u * u
        x = A @ x + B * u
    return total - x @ P_TERMINAL @ x


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(method="mppi"), "method 'mppi' needs a Box action space; for a Discrete one use 'cem' or 'enumerate'"),
        (dict(method="enumerate", horizon=6), r"n\*\*N = 5\*\*6 plans, more than enumerate_max=4096"),
        (dict(enumerate_max=-1), "enumerate_max must be >= 0"),
    ],
)
def test_discrete_bad_settings(kwargs, match):
    args = dict(dynamics=dyn, reward=rew, terminal_value=value, horizon=3, action_space=SPACE)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        LearnedMPC(**args)
    with pytest.raises(ValueError, match="method 'enumerate' needs a Discrete action space"):
        LearnedMPC(dyn, rew, value, 3, gym.spaces.Box(-1.0, 1.0, (1,)), method="enumerate")


# ---------------------------------------------------------------------- CartPole-v1, known model
def cartpole_step(s, a):
    """CartPole-v1's step on a batch: the torch branch of :mod:`mpc_bridge.dynamics.cartpole` (batched).

    Action 1 pushes with +10 N, action 0 with -10 N (the env's rule).
    """
    force = torch.where(a == 1, cartpole.FORCE_MAG, -cartpole.FORCE_MAG).to(s.dtype)[:, None]
    return cartpole.step(s, force)


def upright_reward(s, a):
    """1 per step, minus the squared pole angle and cart position in units of their termination limits."""
    return 1.0 - (s[:, 2] / cartpole.THETA_THRESHOLD) ** 2 - 0.1 * (s[:, 0] / cartpole.X_THRESHOLD) ** 2


def cartpole_done(s):
    return cartpole.terminated(s)


def test_cartpole_model_matches_the_env():
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=0)
    for k in range(20):
        a = k % 2
        nxt, *_ = env.step(a)
        pred = cartpole_step(torch.as_tensor(obs[None], dtype=torch.float64), torch.tensor([a]))
        assert pred[0].numpy() == pytest.approx(nxt, abs=1e-6)
        obs = nxt


def test_cartpole_balances_for_200_steps():
    env = gym.make("CartPole-v1")
    p = LearnedMPC(cartpole_step, upright_reward, lambda s: torch.zeros(s.shape[0], dtype=s.dtype), 8,
                   env.action_space, termination=cartpole_done, seed=0, dtype="float64")
    assert p._enumerate  # 2**8 = 256 plans
    obs, _ = env.reset(seed=0)
    p.reset(seed=0)
    steps = 0
    for _ in range(200):
        obs, _, terminated, truncated, _ = env.step(p.act(obs))
        assert not terminated
        steps += 1
    assert steps == 200
    # and the model is not the one doing the work alone: always pushing right falls within 200 steps
    env.reset(seed=0)
    assert any(env.step(1)[2] for _ in range(200))


def test_cartpole_balances_with_the_categorical_cem():
    # N = 10 with enumeration off: a categorical CEM of 64 samples x 3 iterations (16 elites) plans every step.
    env = gym.make("CartPole-v1")
    p = LearnedMPC(cartpole_step, upright_reward, lambda s: torch.zeros(s.shape[0], dtype=s.dtype), 10,
                   env.action_space, termination=cartpole_done, seed=1, enumerate_max=0, samples=64, iterations=3)
    assert not p._enumerate
    obs, _ = env.reset(seed=1)
    for _ in range(200):
        obs, _, terminated, _, _ = env.step(p.act(obs))
        assert not terminated


def test_from_agent_plans_over_a_dqn_mpc_agents_model_and_q():
    # A (tiny, untrained) DQN-MPC agent on CartPole's dimensions with the known termination: the planner
    # enumerates 2**3 plans over its learned model with terminal value max_a Q(s_N, a); the objective of its plan,
    # recomputed by hand from the agent's nets, is the best of all 8.
    from learned_mpc.agents.dqn import DQNAgent, DQNConfig

    cfg = DQNConfig(use_model=True, horizon=2, hidden=(16, 16), model_hidden=(16, 16), gamma=0.9)
    agent = DQNAgent(4, 2, cfg, termination_fn=cartpole_done, seed=0)
    planner = LearnedMPC.from_agent(agent, 3, seed=0)
    assert isinstance(planner.action_space, gym.spaces.Discrete) and planner.gamma == pytest.approx(0.9)
    obs = np.array([0.01, -0.02, 0.03, 0.04], dtype=np.float32)
    a = planner.act(obs)
    assert a in (0, 1)

    def by_hand(plan):
        with torch.no_grad():
            s, total = torch.as_tensor(obs[None]), 0.0
            for k, ak in enumerate(plan):
                s, r = agent.model(s, torch.tensor([int(ak)]))
                total += 0.9**k * r.item()
                if cartpole.terminated(s[0].numpy()):  # the known termination: no later reward, no bootstrap
                    return total
            return total + 0.9**3 * agent.critic(s).max(1).values.item()

    values = {plan: by_hand(plan) for plan in itertools.product((0, 1), repeat=3)}
    assert planner.last_result.value == pytest.approx(by_hand(planner.last_result.plan), rel=1e-5, abs=1e-5)
    assert planner.last_result.value == pytest.approx(max(values.values()), rel=1e-5, abs=1e-5)
