"""``precision="bf16-mixed"``: what runs in bf16 and what stays fp32, determinism per seed, and the setting."""

import os

import gymnasium as gym
import numpy as np
import pytest
import torch

from learned_mpc.agents.ddpg import DDPGAgent, DDPGConfig
from learned_mpc.agents.dqn import DQNAgent, DQNConfig
from learned_mpc.buffer import ReplayBuffer
from learned_mpc.models import PRECISIONS, FP32Linear, autocast, mlp
from learned_mpc.options import FORCE_BF16_ENV, check_precision
from learned_mpc.presets import build_settings
from learned_mpc.termination import cartpole
from studies.cli import main

BF16_EPS = 2.0**-8  # unit roundoff of bfloat16 (8 significant bits)


def _buffer(env_id, n=800):
    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    space = env.action_space
    discrete = isinstance(space, gym.spaces.Discrete)
    buf = ReplayBuffer(n, env.observation_space.shape[0], 0 if discrete else space.shape[0], discrete, 0.1, seed=0)
    obs, _ = env.reset(seed=0)
    while len(buf) < n:
        a = int(rng.integers(space.n)) if discrete else rng.uniform(space.low, space.high)
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(obs, a, r, nxt, term, trunc)
        obs = env.reset()[0] if term or trunc else nxt
    return buf


def test_setting_is_validated_and_reaches_the_config_through_overrides():
    assert PRECISIONS == ("fp32", "bf16-mixed")
    assert DDPGConfig().precision == "fp32" and DQNConfig().precision == "fp32"
    with pytest.raises(ValueError, match=r"precision must be one of.*fp32.*bf16-mixed"):
        DDPGConfig(precision="fp16")
    with pytest.raises(ValueError, match="precision"):
        autocast("bf16")
    config, _ = build_settings("ddpg-mpc", "Pendulum-v1", quick=True, overrides={"precision": "bf16-mixed"})
    assert config.precision == "bf16-mixed" and config.to_dict()["precision"] == "bf16-mixed"


def test_hidden_products_are_bf16_and_the_ends_fp32():
    torch.manual_seed(0)
    net = mlp(3, (64, 48), 2, generator=torch.Generator().manual_seed(1))
    assert isinstance(net[0], FP32Linear) and type(net[2]) is torch.nn.Linear and isinstance(net[4], FP32Linear)
    net.requires_grad_(False)
    x = torch.randn(32, 3)
    with autocast("bf16-mixed"):
        y = net(x)
    assert y.dtype == torch.float32
    # emulation with explicit roundings: fp32 first layer, bf16 inputs/weights/output of the hidden product
    # (fp32 accumulation), fp32 last layer on the bf16 activations
    bf = lambda t: t.to(torch.bfloat16).float()  # noqa: E731
    h1 = torch.relu(x @ net[0].weight.T + net[0].bias)
    h2 = torch.relu(bf(bf(h1) @ bf(net[2].weight).T + bf(net[2].bias)))
    ref = h2 @ net[4].weight.T + net[4].bias
    scale = float(h2.abs().sum(1).max() * net[4].weight.abs().max())
    assert float((y - ref).abs().max()) < 4 * BF16_EPS * scale
    exact = net(x)  # fp32 outside autocast: nn.Linear exactly
    torch.testing.assert_close(exact, torch.relu(torch.relu(x @ net[0].weight.T + net[0].bias) @ net[2].weight.T
                                                 + net[2].bias) @ net[4].weight.T + net[4].bias)
    assert float((y - exact).abs().max()) > 1e-4  # the hidden product really ran in bf16


def test_weights_optimiser_state_and_losses_stay_fp32():
    buf = _buffer("Pendulum-v1")
    cfg = DDPGConfig(hidden=(64, 64), model_hidden=(32, 32), batch_size=64, use_model=True, horizon=2,
                     gate_every=20, eps_m=10.0, ramp_updates=0, precision="bf16-mixed")
    agent = DDPGAgent(3, [-2.0], [2.0], cfg, seed=0)
    for _ in range(30):
        out = agent.update(buf)
    assert agent.learner.gate_open  # the model rollout was in the targets
    assert all(np.isfinite(v) for v in out.values())
    nets = [agent.critic, agent.actor, agent.critic_target, agent.actor_target, agent.model]
    assert all(p.dtype == torch.float32 for net in nets for p in net.parameters())
    for opt in (agent.critic_optimizer, agent.actor_optimizer, agent.learner.optimizer):
        for state in opt.state.values():
            assert state["exp_avg"].dtype == torch.float32 and state["exp_avg_sq"].dtype == torch.float32
    b = buf.sample(64)
    t = agent.targets(b)
    assert t.y.dtype == torch.float32
    with agent.autocast():
        q = agent.q_values(t.states.flatten(0, 1), t.actions.flatten(0, 1))
        model_loss = agent.model.loss(b)
    assert q.dtype == torch.float32 and model_loss.dtype == torch.float32


def _train_twice_cli(tmp_path, precision, name):
    out = tmp_path / name
    rc = main(["train", "--env", "Pendulum-v1", "--algo", "ddpg-mpc", "--horizon", "2", "--steps", "400",
               "--seed", "5", "--eval-every", "200", "--eval-episodes", "1", "--no-progress", "--out", str(out),
               "--set", "hidden=[64, 64]", "--set", "model_hidden=[32, 32]", "--set", "batch_size=32",
               "--set", "learning_starts=100", "--set", "gate_every=50", "--set", "eps_m=10.0",
               "--set", "ramp_updates=100", "--set", f"precision={precision}"])
    assert rc == 0
    return (out / "eval.csv").read_bytes(), (out / "episodes.csv").read_bytes()


def test_bf16_training_is_deterministic_per_seed_and_differs_from_fp32(tmp_path, capsys, monkeypatch):
    # 300 updates of DDPG-MPC N = 2 through `mpc-bridge train --set precision=...`, with the gate open
    monkeypatch.setenv(FORCE_BF16_ENV, "1")  # the numbers, whatever CPU runs the test
    first = _train_twice_cli(tmp_path, "bf16-mixed", "a")
    second = _train_twice_cli(tmp_path, "bf16-mixed", "b")
    fp32 = _train_twice_cli(tmp_path, "fp32", "c")
    assert first == second
    assert first[1] != fp32[1]
    episodes = first[1].decode().splitlines()
    header = episodes[0].split(",")
    assert any(row.split(",")[header.index("gate")] == "1" for row in episodes[1:])


def test_dqn_mpc_bf16_is_deterministic_and_close_to_fp32():
    buf = _buffer("CartPole-v1")

    def run(precision, updates):
        cfg = DQNConfig(hidden=(64, 64), model_hidden=(32, 32), batch_size=64, use_model=True, horizon=2,
                        gate_every=20, eps_m=10.0, ramp_updates=0, target_update_interval=50, precision=precision)
        agent = DQNAgent(4, 2, cfg, termination_fn=cartpole, seed=3)
        buf.rng = np.random.default_rng(1)
        losses = [agent.update(buf)["q_loss"] for _ in range(updates)]
        return agent, losses

    a, la = run("bf16-mixed", 200)
    b, lb = run("bf16-mixed", 200)
    assert la == lb
    assert all(torch.equal(p, q) for p, q in zip(a.critic.parameters(), b.critic.parameters()))
    # the same learning to bf16 accuracy over two target periods (later, hard target copies amplify the
    # rounding differences as they would any perturbation): Q on real states within 2%, yet not equal
    a, la = run("bf16-mixed", 100)
    c, lc = run("fp32", 100)
    assert la != lc
    s = buf.gather(np.arange(200))["obs"]
    with torch.no_grad():
        qa, qc = a.critic(s), c.critic(s)
    assert float((qa - qc).abs().max() / qc.abs().max()) < 0.02


def test_parity_study_shares_the_fp32_runs_and_reports_parity_quick(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(FORCE_BF16_ENV, "1")
    from mpc_bridge.io import read_csv
    from studies.runner import get_study
    from studies.store import identity

    study = get_study("precision-parity")
    full = study.build(False, None, None)
    assert len(full) == 5 * 8 and min(s.options["seed"] for s in full) == 100
    shared = {identity(s.kind, s.options) for s in get_study("sample-efficiency").build(False, None, None)}
    fp32 = [s for s in full if s.tags["method"].endswith(" fp32")]
    bf16 = [s for s in full if s.tags["method"].endswith(" bf16")]
    assert all(identity(s.kind, s.options) in shared for s in fp32)  # computed once for both studies
    assert all(s.options["overrides"]["precision"] == "bf16-mixed" for s in bf16)
    assert main(["study", "precision-parity", "--quick", "--workers", "1", "--out", str(tmp_path)]) == 0
    runs = read_csv(tmp_path / "precision-parity-quick" / "runs.csv")
    assert len(runs) == 8 and all(r["status"] == "done" for r in runs)
    summary = (tmp_path / "precision-parity-quick" / "summary.md").read_text()
    table = summary[summary.index("## Parity of bf16-mixed"):]
    for method in ("| DDPG |", "| DDPG-MPC N=2 |", "| DQN |", "| DQN-MPC N=2 |"):
        assert method in table


def test_bf16_is_refused_on_a_cpu_without_native_bf16_unless_forced(tmp_path, capsys, monkeypatch):
    import mpc_bridge.machine as machine

    monkeypatch.delenv(FORCE_BF16_ENV, raising=False)
    avx2 = frozenset({"sse4_2", "avx", "avx2", "fma"})
    with pytest.raises(ValueError, match=r"precision 'bf16-mixed' refused: this CPU has no native bf16 \(none of the "
                                         r"flags avx512_bf16, amx_bf16, bf16; it has avx2\)"
                                         r".*--force-bf16 \(MPC_BRIDGE_FORCE_BF16=1\)"):
        check_precision("bf16-mixed", flags=avx2)
    check_precision("fp32", flags=avx2)
    check_precision("bf16-mixed", flags=avx2 | {"avx512f", "avx512_bf16"})  # Zen 4 / Sapphire Rapids
    check_precision("bf16-mixed", flags=avx2 | {"amx_bf16"})
    check_precision("bf16-mixed", flags=frozenset({"asimd", "bf16"}))  # arm64 with the bf16 feature
    # an AVX-512 CPU without AVX512-BF16 (torch says "AVX512" there too) is refused as well
    with pytest.raises(ValueError, match="it has avx512f"):
        check_precision("bf16-mixed", flags=avx2 | {"avx512f"})
    check_precision("bf16-mixed", flags=avx2, force=True)
    # the CLI on such a CPU: one line, nothing written; the environment variable forces it
    monkeypatch.setattr(machine, "cpu_flags", lambda: avx2)
    args = ["train", "--env", "Pendulum-v1", "--algo", "ddpg", "--steps", "200", "--seed", "5", "--eval-every", "200",
            "--eval-episodes", "1", "--no-progress", "--quick", "--set", "learning_starts=100",
            "--set", "precision=bf16-mixed", "--out", str(tmp_path / "r")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no native bf16" in err and "avx512_bf16" in err
    assert not (tmp_path / "r" / "eval.csv").exists()
    assert main([*args, "--force-bf16"]) == 0  # the flag sets the environment variable (workers see it)
    assert os.environ.get(FORCE_BF16_ENV) == "1"
    monkeypatch.delenv(FORCE_BF16_ENV)
    assert main(args) == 0  # a done run reads back on any CPU: nothing is run
