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


def _random_buffer(env_id, n, draw):
    """``n`` transitions of uniformly random actions ``draw(rng)`` in ``env_id``, resets at episode ends."""
    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    space = env.action_space
    discrete = isinstance(space, gym.spaces.Discrete)
    buf = ReplayBuffer(n, env.observation_space.shape[0], 0 if discrete else space.shape[0], discrete,
                       validation_fraction=0.1, seed=0)
    obs, _ = env.reset(seed=0)
    while len(buf) < n:
        a = draw(rng)
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(obs, a, r, nxt, term, trunc)
        obs = env.reset()[0] if term or trunc else nxt
    return buf


def _cartpole_buffer(n=600):
    return _random_buffer("CartPole-v1", n, lambda rng: int(rng.integers(2)))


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
    return _random_buffer("Pendulum-v1", n, lambda rng: rng.uniform(-2, 2, 1))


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


# -- the agents' own generators: determinism without the process-wide torch RNG ----------------------------
def _mpc_agent(kind, seed):
    """A DQN-MPC or DDPG-MPC agent whose gate opens at the first update (so the rollout, and for DDPG-MPC the
    smoothing noise, run in every update)."""
    shared = dict(use_model=True, horizon=3, hidden=(16,), model_hidden=(16,), batch_size=32, gate_every=1,
                  eps_m=1e9, ramp_updates=0)
    if kind == "dqn":
        return DQNAgent(4, 2, DQNConfig(target_update_interval=2, **shared), termination_fn=cartpole, seed=seed)
    cfg = DDPGConfig(imagined_noise=0.5, **shared)
    return DDPGAgent(3, [-2.0], [2.0], cfg, termination_fn=termination_for("Pendulum-v1"), seed=seed)


def _buffer(kind):
    return _cartpole_buffer() if kind == "dqn" else _pendulum_buffer()


def _tensors(obj):
    """Every tensor of a (nested) state dict, in a fixed order."""
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str):
            yield from _tensors(obj[k])
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _tensors(v)


def _same(a, b):
    ta, tb = list(_tensors(a.state_dict())), list(_tensors(b.state_dict()))
    return len(ta) == len(tb) and all(torch.equal(x, y) for x, y in zip(ta, tb))


def _run(agent, buffer, n, disturb=False):
    losses = []
    for i in range(n):
        if disturb:  # whatever the rest of the process does with the global torch RNG
            torch.manual_seed(123 + i)
            torch.rand(7)
        losses.append(agent.update(buffer))
    return losses


@pytest.mark.parametrize("kind", ["dqn", "ddpg"])
def test_global_torch_rng_changes_nothing(kind):
    before = torch.get_rng_state()
    agent = _mpc_agent(kind, seed=3)
    assert torch.equal(torch.get_rng_state(), before)  # construction neither reads nor reseeds it
    losses = _run(agent, _buffer(kind), 8)
    assert agent.learner.gate_open and all(np.isfinite(v) for d in losses for v in d.values())
    torch.manual_seed(999)
    twin = _mpc_agent(kind, seed=3)
    assert _run(twin, _buffer(kind), 8, disturb=True) == losses
    assert _same(agent, twin)  # bit for bit: weights, optimisers, model, generator
    other = _mpc_agent(kind, seed=4)
    assert _run(other, _buffer(kind), 8) != losses and not _same(agent, other)


@pytest.mark.parametrize("kind", ["dqn", "ddpg"])
def test_restored_agent_continues_bit_for_bit(kind):
    import io

    whole, buf = _mpc_agent(kind, seed=0), _buffer(kind)
    reference = _run(whole, buf, 6)
    first, buf = _mpc_agent(kind, seed=0), _buffer(kind)
    assert _run(first, buf, 3) == reference[:3]
    blob = io.BytesIO()
    torch.save({"agent": first.state_dict(), "buffer": buf.state_dict()}, blob)
    blob.seek(0)
    saved = torch.load(blob, weights_only=False)

    def resume(state):
        agent, b = _mpc_agent(kind, seed=7), _buffer(kind)  # another seed: everything comes from the state
        agent.load_state_dict(state)
        b.load_state_dict(saved["buffer"])
        torch.manual_seed(5)
        return agent, _run(agent, b, 3, disturb=True)

    resumed, rest = resume(saved["agent"])
    assert rest == reference[3:] and _same(resumed, whole)
    if kind == "ddpg":  # the smoothing noise is part of the state: a fresh noise generator gives another run
        fresh = {**saved["agent"], "generator": torch.Generator().manual_seed(0).get_state()}
        assert resume(fresh)[1] != reference[3:]


def test_mpc_variant_starts_from_the_baselines_networks():
    # The MPC variant differs from its baseline only in the target: same seed, same Q network.
    base = DQNAgent(4, 2, DQNConfig(hidden=(16,)), seed=11)
    mpc = DQNAgent(4, 2, DQNConfig(hidden=(16,), use_model=True, horizon=2), termination_fn=cartpole, seed=11)
    assert all(torch.equal(a, b) for a, b in zip(base.q.parameters(), mpc.q.parameters()))
    assert base.targets == base.td_targets and mpc.targets == mpc.model_targets
    assert base.critic is base.q and base.actor is None and base.learner is None and base.model is None
    b = _cartpole_buffer().gather(np.arange(50))
    torch.testing.assert_close(mpc.targets(b).y, base.targets(b).y)  # gate closed: the TD target
    y = b["rewards"] + 0.99 * (~b["terminated"]) * base.q_target(b["next_obs"]).max(1).values
    torch.testing.assert_close(base.targets(b).y[:, 0], y)


def test_dqn_hard_target_copy_every_interval():
    buf = _cartpole_buffer()
    agent = DQNAgent(4, 2, DQNConfig(hidden=(16,), batch_size=32, target_update_interval=3), seed=0)
    start = [p.clone() for p in agent.q_target.parameters()]
    for i in range(1, 7):
        out = agent.update(buf)
        assert set(out) == {"q_loss"}
        same = all(torch.equal(a, b) for a, b in zip(agent.q_target.parameters(), agent.q.parameters()))
        assert same == (i % 3 == 0)
        if i < 3:
            assert all(torch.equal(a, b) for a, b in zip(agent.q_target.parameters(), start))


def test_agent_checks():
    with pytest.raises(ValueError, match="config must be a DQNConfig"):
        DQNAgent(4, 2, DDPGConfig())
    with pytest.raises(ValueError, match="seed"):
        DQNAgent(4, 2, DQNConfig(), seed=-1)
    with pytest.raises(ValueError, match="n_actions"):
        DQNAgent(4, 0, DQNConfig())
    with pytest.raises(ValueError, match="obs_dim"):
        DDPGAgent(0, [-1.0], [1.0], DDPGConfig())
    dqn, ddpg = DQNAgent(4, 2, DQNConfig(hidden=(8,))), DDPGAgent(4, [-1.0], [1.0], DDPGConfig(hidden=(8,)))
    with pytest.raises(ValueError, match="buffer holds"):
        ddpg.update(_cartpole_buffer(100))
    with pytest.raises(ValueError, match="not a DQNAgent state"):
        dqn.load_state_dict(ddpg.state_dict())
    with pytest.raises(ValueError, match="not a DDPGAgent state"):
        ddpg.load_state_dict(dqn.state_dict())
    mpc = DQNAgent(4, 2, DQNConfig(hidden=(8,), use_model=True), seed=1)
    with pytest.raises(ValueError, match="learned model"):
        mpc.load_state_dict(dqn.state_dict())


def test_dqn_reads_states_written_before_the_shared_base():
    old = DQNAgent(4, 2, DQNConfig(hidden=(8,)), seed=2)
    s = old.state_dict()
    legacy = {"q": s["critic"], "q_target": s["critic_target"], "optimizer": s["critic_optimizer"],
              "updates": 17, "learner": None}  # the key names of the earlier DQNAgent.state_dict
    agent = DQNAgent(4, 2, DQNConfig(hidden=(8,)), seed=3)
    agent.load_state_dict(legacy)
    assert agent.updates == 17
    for net, ref in ((agent.q, old.q), (agent.q_target, old.q_target)):
        assert all(torch.equal(a, b) for a, b in zip(net.parameters(), ref.parameters()))
