"""Learned models: accuracy on a known linear system, one-hot discrete actions, state-change form."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from learned_mpc.agents.common import AgentConfig, ModelLearner
from learned_mpc.buffer import ReplayBuffer
from learned_mpc.models import DynamicsModel

A = np.array([[0.9, 0.2], [0.0, 0.8]])
B = np.array([[0.0], [0.5]])


def _lq_buffer(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(n, 2, 1, False, validation_fraction=0.1, seed=seed)
    for _ in range(n):
        s, a = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 1)
        buf.add(s, a, -(s @ s + 0.1 * a @ a), A @ s + B @ a, False, False)
    return buf


@pytest.mark.parametrize("kind", ["separate", "joint"])
def test_model_learns_a_linear_system(kind):
    torch.manual_seed(0)
    buf = _lq_buffer()
    cfg = AgentConfig(use_model=True, horizon=2, model=kind, model_hidden=(64, 64), batch_size=128,
                      model_lr=3e-3, gate_every=200, eps_m=0.01)
    learner = ModelLearner(cfg, 2, 1, False, termination_fn=None)
    first = learner.train_step(buf)
    for _ in range(1500):
        learner.train_step(buf)
    rng = np.random.default_rng(1)
    s, a = rng.uniform(-1, 1, (500, 2)), rng.uniform(-1, 1, (500, 1))
    with torch.no_grad():
        s2, r = learner.model(torch.tensor(s, dtype=torch.float32), torch.tensor(a, dtype=torch.float32))
    truth = s @ A.T + a @ B.T
    assert np.sqrt(np.mean((s2.numpy() - truth) ** 2)) < 0.02  # states are O(1)
    assert np.sqrt(np.mean((r.numpy() + (s * s).sum(1) + 0.1 * a[:, 0] ** 2) ** 2)) < 0.05  # rewards O(1)
    assert learner.last_loss < first / 20
    assert learner.gate_open and learner.val_error < 0.01  # measured on held-out slots


def test_state_change_parametrisation_and_one_hot():
    m = DynamicsModel(3, 2, discrete=True, kind="joint", hidden=(8,))
    stats = {"obs_mean": np.zeros(3), "obs_std": np.ones(3), "delta_mean": np.array([0.1, -0.2, 0.3]),
             "delta_std": np.ones(3), "reward_mean": np.array([2.0]), "reward_std": np.ones(1)}
    m.set_normalization(stats)
    with torch.no_grad():
        m.pr_net[-1].weight.zero_()
        m.pr_net[-1].bias.zero_()
    s = torch.randn(4, 3)
    s2, r = m(s, torch.tensor([0, 1, 1, 0]))
    # zero output = mean state change: s' = s + mean delta, r = mean reward
    torch.testing.assert_close(s2, s + torch.tensor([0.1, -0.2, 0.3]))
    torch.testing.assert_close(r, torch.full((4,), 2.0))
    x = m._inputs(s, torch.tensor([0, 1, 1, 0]))
    assert x[:, 3:].tolist() == [[1, 0], [0, 1], [0, 1], [1, 0]]


def test_discrete_model_on_cartpole_env_steps():
    torch.manual_seed(0)
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(4000, 4, 0, True, validation_fraction=0.1)
    obs, _ = env.reset(seed=0)
    while len(buf) < 4000:
        a = int(rng.integers(2))
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(obs, a, r, nxt, term, trunc)
        obs = env.reset()[0] if term or trunc else nxt
    cfg = AgentConfig(use_model=True, horizon=2, model_hidden=(64, 64), batch_size=128, model_lr=3e-3,
                      termination="learned", gate_every=100)
    learner = ModelLearner(cfg, 4, 2, True, termination_fn=None)
    for _ in range(1500):
        learner.train_step(buf)
    val = buf.gather(np.arange(9, 4000, 10))  # the held-out slots
    with torch.no_grad():
        s2, _ = learner.model(val["obs"], val["actions"])
        err = (s2 - val["next_obs"]).abs().max(0).values
        term = learner.model.termination_logit(val["obs"], val["actions"]) > 0
    assert float(err.max()) < 0.05  # a push changes the velocities by ~0.2-0.3 per step
    acc_t = float((term & val["terminated"]).sum() / val["terminated"].sum())
    acc_f = float((~term & ~val["terminated"]).sum() / (~val["terminated"]).sum())
    assert acc_t > 0.6 and acc_f > 0.95


def test_bad_model_arguments():
    with pytest.raises(ValueError, match="kind"):
        DynamicsModel(2, 1, False, kind="bogus")
    with pytest.raises(ValueError, match="lam"):
        DynamicsModel(2, 1, False, lam=0.0)
    with pytest.raises(ValueError, match="termination head"):
        DynamicsModel(2, 1, False).termination_logit(torch.zeros(1, 2), torch.zeros(1, 1))


def test_generator_initialisation_is_torchs_own_and_leaves_the_global_rng_alone():
    from learned_mpc.models import mlp

    for seed in (0, 7, 2**40):
        torch.manual_seed(seed)
        reference = mlp(5, (16, 8), 3)  # torch's default nn.Linear init from the global RNG
        state = torch.get_rng_state()
        net = mlp(5, (16, 8), 3, generator=torch.Generator().manual_seed(seed))
        assert torch.equal(torch.get_rng_state(), state)
        for a, b in zip(reference.parameters(), net.parameters()):
            assert torch.equal(a, b) and b.device.type == "cpu" and b.requires_grad
    torch.manual_seed(1)
    reference = DynamicsModel(4, 2, True, hidden=(8,), learn_termination=True)
    model = DynamicsModel(4, 2, True, hidden=(8,), learn_termination=True, generator=torch.Generator().manual_seed(1))
    for (name, a), b in zip(reference.state_dict().items(), model.state_dict().values()):
        assert torch.equal(a, b), name
    other = mlp(5, (16,), 3, generator=torch.Generator().manual_seed(8))
    assert not torch.equal(other[0].weight, net[0].weight)  # another seed, other weights
