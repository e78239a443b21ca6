"""Training loop: determinism, resume, the done marker, learning on CartPole / Pendulum / the LQ problem."""

import csv

import control
import gymnasium as gym
import numpy as np
import pytest
import torch

import mpc_bridge  # noqa: F401
from learned_mpc.run import TrainOptions, train
from learned_mpc.training import EPISODE_COLUMNS, EVAL_COLUMNS, load_agent
from mpc_bridge.io import read_csv
from mpc_bridge.runs import RunKilled

TINY = {"hidden": [32, 32], "model_hidden": [32, 32], "batch_size": 32, "learning_starts": 200}


def _opts(tmp_path, name, **kw):
    base = dict(env_id="CartPole-v1", algo="dqn-mpc", out=tmp_path / name, steps=900, eval_every=400,
                eval_episodes=1, progress=False, quick=True,
                overrides={**TINY, "train_freq": 1, "gradient_steps": 1, "checkpoint_every": 300})
    base.update(kw)
    return TrainOptions(**base)


def _bytes(folder):
    return (folder / "eval.csv").read_bytes(), (folder / "episodes.csv").read_bytes()


@pytest.mark.parametrize("algo,env_id", [("dqn-mpc", "CartPole-v1"), ("ddpg-mpc", "Pendulum-v1")])
def test_same_seed_same_csv_and_resume_is_identical(tmp_path, algo, env_id):
    kw = dict(algo=algo, env_id=env_id)
    full = train(_opts(tmp_path, "a", **kw))
    assert full["steps"] == 900
    again = train(_opts(tmp_path, "b", **kw))
    assert _bytes(tmp_path / "a") == _bytes(tmp_path / "b")
    # a killed run: stopped right after its second checkpoint, then resumed from it
    with pytest.raises(RunKilled):
        train(_opts(tmp_path, "c", **kw), stop_after_checkpoints=2)
    assert (tmp_path / "c" / "checkpoint.pt").exists() and not (tmp_path / "c" / "summary.json").exists()
    assert 0 < int(read_csv(tmp_path / "c" / "episodes.csv")[-1]["step"]) < 900
    resumed = train(_opts(tmp_path, "c", **kw))
    assert _bytes(tmp_path / "a") == _bytes(tmp_path / "c")
    assert resumed["final_eval_return"] == full["final_eval_return"] == again["final_eval_return"]
    other = train(_opts(tmp_path, "d", seed=1, steps=400, **kw))
    assert _bytes(tmp_path / "d")[1] != (tmp_path / "a" / "episodes.csv").read_bytes()[: len(_bytes(tmp_path / "d")[1])]
    assert other["steps"] == 400


def test_finished_run_is_not_rerun_and_outputs_have_their_columns(tmp_path):
    opts = _opts(tmp_path, "a", steps=600)
    first = train(opts)
    mtime = (tmp_path / "a" / "eval.csv").stat().st_mtime_ns
    assert train(opts) == first
    assert (tmp_path / "a" / "eval.csv").stat().st_mtime_ns == mtime
    with open(tmp_path / "a" / "eval.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == EVAL_COLUMNS and [int(r["step"]) for r in rows] == [0, 400, 600]
    assert all(r["eval_return_std"] == "0.0" for r in rows)  # one evaluation episode
    with open(tmp_path / "a" / "episodes.csv") as fh:
        eps = list(csv.DictReader(fh))
    assert tuple(eps[0]) == EPISODE_COLUMNS
    assert sum(int(r["length"]) for r in eps) <= 600 and int(eps[-1]["step"]) <= 600
    assert (tmp_path / "a" / "config.json").exists() and (tmp_path / "a" / "timing.csv").exists()
    with pytest.raises(ValueError, match="finished run in .* asked for steps=700 but it ran steps=600: use another"):
        train(_opts(tmp_path, "a", steps=700))


def test_episode_budget_and_loaded_agent(tmp_path):
    s = train(_opts(tmp_path, "e", steps=None, episodes=5))
    assert s["episodes"] == 5
    agent = load_agent(tmp_path / "e")
    obs = torch.zeros(3, 4)
    s2, r = agent.model.dynamics(obs, torch.tensor([0, 1, 1])), agent.model.reward(obs, torch.tensor([0, 1, 1]))
    assert s2.shape == (3, 4) and r.shape == (3,)
    assert agent.actor is None and agent.critic(obs).shape == (3, 2)
    torch.testing.assert_close(agent.value(obs), agent.critic(obs).max(1).values)
    assert isinstance(agent.act(np.zeros(4)), int)


def _eval_returns(summary):
    with open(summary["eval_csv"]) as fh:
        return [float(r["eval_return_mean"]) for r in csv.DictReader(fh)]


@pytest.mark.parametrize("seed", [0, 1])
def test_dqn_mpc_improves_on_cartpole(tmp_path, seed):
    # quick preset: 64-64 nets, RL-Zoo schedule (128 updates every 256 steps), N = 2, 4000 steps
    s = train(TrainOptions(env_id="CartPole-v1", algo="dqn-mpc", out=tmp_path / "cp", quick=True, seed=seed,
                           progress=False))
    ev = _eval_returns(s)
    assert ev[0] < 30  # the untrained greedy policy falls at once
    assert max(ev[-2:]) > 100


@pytest.mark.parametrize("seed", [0, 1])
def test_ddpg_mpc_improves_on_pendulum_and_no_seed_collapses(tmp_path, seed):
    # quick preset: 64-64 nets, N = 2, 5000 steps; a collapse (SPEC 5) is an actor stuck at one bound. Measured
    # evaluations at 0, 1k, ..., 5k: seed 0 -1166 -1166 -1386 -557 -127 -126, seed 1 -1384 -1384 -1478 -1406 -259 -203
    # (seed 1 learns last; seed 2, -339 at 5k, left out for the suite's time: 17 s a seed)
    s = train(TrainOptions(env_id="Pendulum-v1", algo="ddpg-mpc", out=tmp_path / "pd", quick=True, seed=seed,
                           steps=5000, progress=False))
    ev = _eval_returns(s)
    assert ev[0] < -1000
    assert max(ev[-2:]) > -600 and ev[-1] > -900  # collapsed runs stay near -1400 (SPEC 5)
    agent = load_agent(tmp_path / "pd")
    env = gym.make("Pendulum-v1")
    states = np.array([env.observation_space.sample() for _ in range(200)])
    states[:, :2] /= np.linalg.norm(states[:, :2], axis=1, keepdims=True)
    with torch.no_grad():
        a = agent.actor(torch.tensor(states, dtype=torch.float32)).numpy()
    assert np.mean(a > 1.98) < 0.9 and np.mean(a < -1.98) < 0.9  # not stuck at one bound


def test_ddpg_mpc_gain_approaches_lqr_on_the_lq_env(tmp_path):
    # 2 states, 1 input, gamma 0.9, linear actor, 64-64 critic, 4000 env steps
    A = [[0.9, 0.2], [0.0, 0.8]]
    B = [[0.0], [0.5]]
    G, E, gamma = [[1.0, 0.0], [0.0, 1.0]], [[0.1]], 0.9
    env_kwargs = dict(A=A, B=B, G=G, E=E, gamma=gamma, u_min=-2.0, u_max=2.0, max_steps=50)
    ov = dict(gamma=gamma, hidden=[64, 64], actor_hidden=[], model_hidden=[32, 32], batch_size=64,
              learning_starts=500, exploration_noise=0.3, buffer_size=20000, tau=0.005, critic_lr=1e-3,
              actor_lr=3e-4, env_kwargs=env_kwargs)
    train(TrainOptions(env_id="mpc_bridge/LinearQuadratic-v0", algo="ddpg-mpc", out=tmp_path / "lq", steps=4000,
                       eval_every=1000, overrides=ov, progress=False))
    agent = load_agent(tmp_path / "lq")
    K, _, _ = control.dlqr(np.sqrt(gamma) * np.array(A), np.sqrt(gamma) * np.array(B), G, E)  # discounted LQR
    env = gym.make("mpc_bridge/LinearQuadratic-v0", **env_kwargs)
    np.testing.assert_allclose(K, env.unwrapped.problem.gain(), rtol=1e-8)
    S = np.random.default_rng(0).uniform(-0.5, 0.5, (500, 2))
    with torch.no_grad():
        U = agent.actor(torch.tensor(S, dtype=torch.float32)).numpy()
    coef = np.linalg.lstsq(np.c_[S, np.ones(len(S))], U, rcond=None)[0]
    K_learned = -coef[:2].T
    assert np.linalg.norm(K_learned - K) / np.linalg.norm(K) < 0.2
    assert abs(coef[2, 0]) < 0.1
    # the learned model is close to the true (A, B) and reward
    s = torch.tensor(np.random.default_rng(1).uniform(-1, 1, (300, 2)), dtype=torch.float32)
    a = torch.tensor(np.random.default_rng(2).uniform(-1, 1, (300, 1)), dtype=torch.float32)
    with torch.no_grad():
        s2, r = agent.model(s, a)
    truth = s @ torch.tensor(A).float().T + a @ torch.tensor(B).float().T
    assert float((s2 - truth).abs().max()) < 0.1
    assert float((r + (s * s).sum(1) + 0.1 * a[:, 0] ** 2).abs().mean()) < 0.1


def test_buffer_capacity_changes_nothing_until_the_buffer_fills(tmp_path):
    # The claim behind the sample-efficiency table: halving a preset buffer that never fills under the step
    # cap gives the identical run; a capacity below the step count does change it.
    big = train(_opts(tmp_path, "big", buffer_size=5000, steps=700))
    half = train(_opts(tmp_path, "half", buffer_size=2500, steps=700))
    assert _bytes(tmp_path / "big") == _bytes(tmp_path / "half")
    assert big["final_eval_return"] == half["final_eval_return"]
    train(_opts(tmp_path, "small", buffer_size=300, steps=700))
    assert _bytes(tmp_path / "small")[1] != _bytes(tmp_path / "big")[1]
