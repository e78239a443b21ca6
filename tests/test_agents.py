"""DQN(-MPC) and DDPG(-MPC): configs, the model target against a literal loop, gate and ramp, terminations."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from learned_mpc.agents.ddpg import DDPGAgent, DDPGConfig
from learned_mpc.agents.dqn import DQNAgent, DQNConfig
from learned_mpc.buffer import ReplayBuffer
from learned_mpc.termination import cartpole, termination_for


def test_bad_configs():
    with pytest.raises(ValueError, match="horizon"):
        DQNConfig(horizon=0, use_model=True)
    with pytest.raises(ValueError, match="use_model"):
        DDPGConfig(horizon=3)
    with pytest.raises(ValueError, match="model must be one of"):
        DQNConfig(model="bogus")
    with pytest.raises(ValueError, match="gamma"):
        DDPGConfig(gamma=1.0)
    with pytest.raises(ValueError, match="target_mode"):
        DDPGConfig(target_mode="x")
    with pytest.raises(ValueError, match="hidden"):
        DQNConfig(hidden=(64, -1))
    with pytest.raises(TypeError):
        DQNConfig(bogus=1)
    with pytest.raises(ValueError, match="finite action bounds"):
        DDPGAgent(3, [-np.inf], [1.0], DDPGConfig())


def _cartpole_buffer(n=600):
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(n, 4, 0, True, validation_fraction=0.1, seed=0)
    obs, _ = env.reset(seed=0)
    while len(buf) < n:
        a = int(rng.integers(2))
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(obs, a, r, nxt, term, trunc)
        obs = env.reset()[0] if term or trunc else nxt
    return buf


def test_cartpole_termination_function_matches_the_env():
    buf = _cartpole_buffer(2000)
    b = buf.gather(np.arange(2000))
    np.testing.assert_array_equal(cartpole(b["next_obs"]).numpy(), b["terminated"].numpy())
    assert b["terminated"].any()
    assert termination_for("CartPole-v1") is cartpole
    assert termination_for("SomethingElse-v0") is None


def _open_gate(agent):
    agent.learner.gate_open, agent.learner.opened_at = True, agent.learner.updates - 10**6


def test_dqn_mpc_target_equals_a_literal_rollout():
    buf = _cartpole_buffer()
    cfg = DQNConfig(use_model=True, horizon=3, hidden=(16,), model_hidden=(16,), gamma=0.9, batch_size=32)
    agent = DQNAgent(4, 2, cfg, termination_fn=cartpole, seed=0)
    agent.learner.model.set_normalization(buf.statistics())
    _open_gate(agent)
    b = buf.gather(np.arange(40))
    b["terminated"][3] = True  # a real termination at step 0
    t = agent.targets(b)
    m, q, qt = agent.model, agent.q, agent.q_target
    with torch.no_grad():
        for i in range(40):
            states = [b["obs"][i], b["next_obs"][i]]
            rewards, dones = [float(b["rewards"][i])], [bool(b["terminated"][i])]
            s = b["next_obs"][i]
            for _ in range(2):
                a = int(q(s[None]).argmax())
                s2, r = m(s[None], torch.tensor([a]))
                s = s2[0]
                states.append(s)
                rewards.append(float(r))
                dones.append(bool(cartpole(s2)))
            v = float(qt(states[3][None]).max())
            for n in range(3):
                alive = not any(dones[:n])
                assert bool(t.valid[i, n]) == alive
                if not alive:
                    continue
                y, disc = 0.0, 1.0
                for j in range(n, 3):
                    y += disc * rewards[j]
                    disc *= 0.9
                    if dones[j]:
                        break
                else:
                    y += disc * v
                assert float(t.y[i, n]) == pytest.approx(y, rel=1e-5, abs=1e-5)
                torch.testing.assert_close(t.states[i, n], states[n])
    assert t.gamma == 0.9 and t.weights is None


def _pendulum_buffer(n=400):
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(n, 3, 1, False, validation_fraction=0.1, seed=0)
    obs, _ = env.reset(seed=0)
    while len(buf) < n:
        a = rng.uniform(-2, 2, 1)
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(obs, a, r, nxt, term, trunc)
        obs = env.reset()[0] if term or trunc else nxt
    return buf


def test_ddpg_mpc_gate_ramp_and_literal_target():
    buf = _pendulum_buffer()
    cfg = DDPGConfig(use_model=True, horizon=2, hidden=(16,), model_hidden=(16,), gamma=0.9, imagined_noise=0.0,
                     ramp_updates=100)
    agent = DDPGAgent(3, [-2.0], [2.0], cfg, termination_fn=termination_for("Pendulum-v1"), seed=0)
    agent.learner.model.set_normalization(buf.statistics())
    b = buf.gather(np.arange(16))
    base = DDPGAgent(3, [-2.0], [2.0], DDPGConfig(hidden=(16,), gamma=0.9), seed=0)
    # Gate closed: exactly the baseline's one-step TD target (same initial networks).
    torch.testing.assert_close(agent.targets(b).y, base.targets(b).y)
    # Gate open for a long time: the 2-step target along the model.
    _open_gate(agent)
    t = agent.targets(b)
    with torch.no_grad():
        s1 = b["next_obs"]
        a1 = agent.actor(s1)
        s2, r1 = agent.model(s1, a1)
        y0 = b["rewards"] + 0.9 * r1 + 0.81 * agent.critic_target(s2, agent.actor_target(s2))
        y1 = r1 + 0.9 * agent.critic_target(s2, agent.actor_target(s2))
    torch.testing.assert_close(t.y, torch.stack([y0, y1], 1))
    # Just opened: weight 0 -> TD target; half way: step 0 blended, imagined term weighted 0.5.
    agent.learner.opened_at = agent.learner.updates
    assert agent.learner.weight() == 0.0
    agent.learner.opened_at = agent.learner.updates - 50
    t = agent.targets(b)
    torch.testing.assert_close(t.y[:, 0], 0.5 * base.targets(b).y[:, 0] + 0.5 * y0)
    assert t.weights.tolist() == [1.0, 0.5]


def test_imagined_actions_stay_in_bounds_and_as_coded_mode():
    buf = _pendulum_buffer()
    cfg = DDPGConfig(use_model=True, horizon=3, hidden=(16,), model_hidden=(16,), imagined_noise=0.5,
                     target_mode="as-coded", rollout_start="predicted")
    agent = DDPGAgent(3, [-2.0], [2.0], cfg, termination_fn=termination_for("Pendulum-v1"), seed=0)
    agent.learner.model.set_normalization(buf.statistics())
    _open_gate(agent)
    b = buf.gather(np.arange(32))
    t = agent.targets(b)
    assert t.gamma == 1.0 and t.y.shape == (32, 3)
    assert float(t.actions[:, 1:].abs().max()) <= 2.0
    with torch.no_grad():  # step 0 of the as-coded target is the real one-step TD target
        s1 = b["next_obs"]
        y0 = b["rewards"] + cfg.gamma * agent.critic_target(s1, agent.actor_target(s1))
        pred = agent.model(b["obs"], b["actions"])[0]
    torch.testing.assert_close(t.y[:, 0], y0)
    torch.testing.assert_close(t.states[:, 1], pred)  # the chain restarts from the predicted s_{k+1}


def test_updates_change_parameters_and_report_losses():
    buf = _pendulum_buffer()
    cfg = DDPGConfig(use_model=True, horizon=2, hidden=(16,), model_hidden=(16,), batch_size=32)
    agent = DDPGAgent(3, [-2.0], [2.0], cfg, termination_fn=termination_for("Pendulum-v1"), seed=0)
    before = [p.clone() for p in agent.critic.parameters()]
    out = agent.update(buf)
    assert set(out) == {"q_loss", "actor_loss", "model_loss"}
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.critic.parameters()))
    state = agent.state_dict()
    clone = DDPGAgent(3, [-2.0], [2.0], cfg, termination_fn=termination_for("Pendulum-v1"), seed=5)
    clone.load_state_dict(state)
    x = torch.randn(5, 3)
    torch.testing.assert_close(clone.actor(x), agent.actor(x))


def test_known_terminations_of_the_project_envs():
    import mpc_bridge  # noqa: F401
    from mpc_bridge.envs.uav import is_terminal

    obs = np.random.default_rng(0).normal(size=(400, 9)) * 0.08
    for collide in (False, True):
        env = gym.make("mpc_bridge/UAVObstacle-v0", collision_terminates=collide)
        fn = termination_for("mpc_bridge/UAVObstacle-v0", env)
        ref = is_terminal(obs, env.unwrapped.config)
        assert ref.any() and not ref.all()
        np.testing.assert_array_equal(fn(torch.tensor(obs, dtype=torch.float32)).numpy(), ref)
    lq = dict(A=[[1.0, 0.0], [0.0, 1.0]], B=[[1.0], [0.0]], G=np.eye(2), E=[[1.0]])
    assert termination_for("mpc_bridge/LinearQuadratic-v0", gym.make("mpc_bridge/LinearQuadratic-v0", **lq))(
        torch.full((3, 2), 1e6)).tolist() == [False] * 3
    env = gym.make("mpc_bridge/LinearQuadratic-v0", x_min=-1.0, x_max=1.0, **lq)
    fn = termination_for("mpc_bridge/LinearQuadratic-v0", env)
    env.reset(seed=0, options={"state": np.array([0.5, 0.0])})
    for a, expect in ((0.2, False), (0.5, True)):  # 0.7 stays inside, 1.2 leaves the box
        nxt, _, terminated, _, _ = env.step(np.array([a]))
        assert terminated == expect == bool(fn(torch.tensor(nxt[None], dtype=torch.float32))[0])
