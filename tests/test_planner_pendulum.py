"""LearnedMPC on Pendulum-v1: the exact model swings the pendulum up; a DDPG-MPC agent's nets plug in."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from learned_mpc.agents.ddpg import DDPGAgent, DDPGConfig
from learned_mpc.planner import LearnedMPC, plan_returns
from learned_mpc.termination import never
from mpc_bridge.dynamics import pendulum


def pendulum_step(s, a):
    """Pendulum-v1's exact step on observations ``(cos th, sin th, th_dot)``, batched torch: ``(s', r)``
    (the known model of :mod:`mpc_bridge.dynamics.pendulum`)."""
    return pendulum.step_obs(s, a), pendulum.reward_obs(s, a)


def zero(s):
    return torch.zeros(s.shape[0], dtype=s.dtype)


def test_exact_model_matches_the_env_step():
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    for k in range(20):
        obs, _ = env.reset(seed=k)
        a = rng.uniform(-2, 2, 1).astype(np.float32)
        nxt, r, *_ = env.step(a)
        s2, r2 = pendulum_step(torch.as_tensor(obs[None], dtype=torch.float64), torch.as_tensor(a[None]).double())
        assert s2[0].numpy() == pytest.approx(nxt, abs=1e-5)
        assert r2.item() == pytest.approx(r, abs=1e-4)


def _episode(env, ctrl, seed):
    obs, _ = env.reset(seed=seed)
    ctrl.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, r, terminated, truncated, _ = env.step(ctrl.act(obs))
        total += r
        done = terminated or truncated
    return total


class _Zero:
    def reset(self, seed=None):
        pass

    def act(self, obs):
        return np.zeros(1, dtype=np.float32)


def test_planner_with_the_exact_model_swings_up():
    # Horizon 10, 4 CEM iterations of 128 samples (sampling alone), joint (s', r) model, no terminal value: from the
    # seed-0 start (far from upright) it swings up and balances, far above the -200 "solved" level,
    # while doing nothing stays near the bottom.
    env = gym.make("Pendulum-v1")
    planner = LearnedMPC(pendulum_step, None, zero, 10, env.action_space, seed=0, samples=128, elites=16,
                         iterations=4, termination=never, grad_steps=0)
    ret = _episode(env, planner, 0)
    assert ret > -200
    assert _episode(env, _Zero(), 0) < -500
    assert len(planner.solve_times) == 200


def _agent(seed=0):
    cfg = DDPGConfig(use_model=True, horizon=2, hidden=(16, 16), model_hidden=(16, 16), gamma=0.98)
    return DDPGAgent(3, np.array([-2.0]), np.array([2.0]), cfg, termination_fn=never, seed=seed)


def test_from_agent_plans_over_the_agents_model_and_critic():
    agent = _agent()
    env = gym.make("Pendulum-v1")
    planner = LearnedMPC.from_agent(agent, 3, env.action_space, seed=0, samples=32, elites=4, iterations=2)
    assert planner.gamma == pytest.approx(0.98)
    obs, _ = env.reset(seed=4)
    a = planner.act(obs)
    assert env.action_space.contains(a)

    # The objective by hand: model rewards, then gamma^N Q(s_N, pi(s_N)), all from the agent's nets.
    plan = torch.as_tensor(planner.last_result.plan, dtype=torch.float32)
    with torch.no_grad():
        s, total = torch.as_tensor(obs[None]), 0.0
        for k in range(3):
            s, r = agent.model(s, plan[k][None])
            total += 0.98**k * r.item()
        total += 0.98**3 * agent.critic(s, agent.actor(s)).item()
    assert planner.last_result.value == pytest.approx(total, rel=1e-5, abs=1e-5)

    # Warm start: the actor's own plan is a candidate, so the chosen plan is at least as good.
    with torch.no_grad():
        s, steps = torch.as_tensor(obs[None]), []
        for _ in range(3):
            steps.append(agent.actor(s)[0])
            s = agent.model(s, steps[-1][None])[0]
        actor_value = plan_returns(agent.model, None, agent.critic, torch.as_tensor(obs), torch.stack(steps)[None],
                                   0.98, terminal_policy=agent.actor)
    assert planner.last_result.value >= actor_value.item() - 1e-6


def test_from_agent_uses_a_learned_termination_head():
    cfg = DDPGConfig(use_model=True, horizon=2, hidden=(16, 16), model_hidden=(16, 16))
    agent = DDPGAgent(3, np.array([-2.0]), np.array([2.0]), cfg, termination_fn=None, seed=0)
    assert agent.model.term_net is not None
    with torch.no_grad():  # make the head say "terminal" everywhere: only the first reward then counts
        last = agent.model.term_net[-1]
        last.weight.zero_()
        last.bias.fill_(10.0)
    planner = LearnedMPC.from_agent(agent, 3, seed=0, samples=8, elites=2, iterations=1)
    obs = np.array([1.0, 0.0, 0.0], dtype=np.float32)
    planner.act(obs)
    plan = torch.as_tensor(planner.last_result.plan[:1], dtype=torch.float32)
    with torch.no_grad():
        r0 = agent.model(torch.as_tensor(obs[None]), plan)[1].item()
    assert planner.last_result.value == pytest.approx(r0, rel=1e-5, abs=1e-6)


def test_from_agent_rejects_agents_without_a_model():
    cfg = DDPGConfig(use_model=False, horizon=1, hidden=(8,))
    agent = DDPGAgent(3, np.array([-2.0]), np.array([2.0]), cfg, seed=0)
    with pytest.raises(ValueError, match="agent must have a learned model"):
        LearnedMPC.from_agent(agent, 3)
    with pytest.raises(TypeError, match="unexpected keyword argument"):
        LearnedMPC.from_agent(_agent(), 3, proposal=None)


def test_from_checkpoint_loads_a_training_run(tmp_path):
    # A real (tiny) `mpc-bridge train` run folder: the planner rebuilds the agent from agent.pt and plans over
    # exactly its nets (the objective of its plan recomputed by hand with the loaded agent).
    from learned_mpc.run import TrainOptions, train
    from learned_mpc.training import load_agent

    run = tmp_path / "run"
    train(TrainOptions(env_id="Pendulum-v1", algo="ddpg-mpc", horizon=2, steps=200, seed=0, out=run, quick=True,
                       eval_every=200, eval_episodes=1, progress=False))
    env = gym.make("Pendulum-v1")
    planner = LearnedMPC.from_checkpoint(run, 2, env.action_space, seed=0, samples=16, elites=4, iterations=2)
    agent = load_agent(run)
    obs, _ = env.reset(seed=1)
    a = planner.act(obs)
    assert env.action_space.contains(a)
    plan = torch.as_tensor(planner.last_result.plan, dtype=torch.float32)[None]
    with torch.no_grad():
        value = plan_returns(agent.model, None, agent.critic, torch.as_tensor(obs), plan, agent.config.gamma,
                             terminal_policy=agent.actor)
    assert planner.last_result.value == pytest.approx(value.item(), rel=1e-5, abs=1e-5)
    with pytest.raises(ValueError, match="neither agent.pt nor checkpoint.pt"):
        LearnedMPC.from_checkpoint(tmp_path / "missing", 2)
