"""LearnedMPC: the objective, warm starts, bounds, seeding, timing and bad configurations."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from learned_mpc.planner import LearnedMPC, PlannerConfig, plan_returns
from mpc_bridge import Controller

# A scalar integrator s' = s + a with reward -(s^2 + a^2): small enough to check by hand.


def integ_dynamics(s, a):
    return s + a


def integ_reward(s, a):
    return -(s**2).sum(1) - (a**2).sum(1)


def zero_value(s):
    return torch.zeros(s.shape[0], dtype=s.dtype)


BOX1 = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)


def test_plan_returns_matches_hand_computation():
    # s0 = 1, plan (0.5, -0.25), gamma 0.9, terminal V(s) = -2 s^2.
    # s1 = 1.5, s2 = 1.25; J = -(1 + 0.25) + 0.9 * -(2.25 + 0.0625) + 0.81 * -2 * 1.5625 = -5.59375
    s0 = torch.tensor([1.0], dtype=torch.float64)
    plans = torch.tensor([[[0.5], [-0.25]]], dtype=torch.float64)
    J = plan_returns(integ_dynamics, integ_reward, lambda s: -2 * (s**2).sum(1), s0, plans, 0.9)
    assert J.shape == (1,)
    assert J.item() == pytest.approx(-(1 + 0.25) + 0.9 * -(2.25 + 0.0625) + 0.81 * -2 * 1.5625, abs=1e-12)


def test_plan_returns_terminal_critic_and_termination():
    # Reward 1 per step, terminal Q(s, a) = 10 + a with pi(s) = 0.5; the episode ends when s' > 1.5.
    s0 = torch.zeros(1, dtype=torch.float64)
    plans = torch.tensor([[[1.0], [1.0], [1.0]], [[0.1], [0.1], [0.1]]], dtype=torch.float64)

    def ones(s, a):
        return torch.ones(s.shape[0], dtype=s.dtype)

    def crit(s, a):
        return 10.0 + a[:, 0]

    def pi(s):
        return torch.full((s.shape[0], 1), 0.5, dtype=s.dtype)

    def done(s_next):
        return s_next[:, 0] > 1.5

    J = plan_returns(integ_dynamics, ones, crit, s0, plans, 0.5, terminal_policy=pi, termination=done)
    # First plan: s = 1, 2 (terminal at step 1): rewards 1 + 0.5, then nothing, no bootstrap.
    # Second plan never terminates: 1 + 0.5 + 0.25 + 0.125 * 10.5.
    assert J.tolist() == pytest.approx([1.5, 1.75 + 0.125 * 10.5], abs=1e-12)


def test_plan_returns_diverging_model_gives_minus_inf():
    s0 = torch.ones(1, dtype=torch.float64)
    plans = torch.zeros(2, 1, 1, dtype=torch.float64)

    def bad(s, a):
        return torch.stack([s[:, 0] * torch.tensor([1.0, float("nan")], dtype=s.dtype)], 1)

    J = plan_returns(bad, integ_reward, lambda s: -(s**2).sum(1), s0, plans)
    assert J[0].item() == -2.0 and J[1].item() == -np.inf


def test_horizon_one_picks_the_one_step_optimum():
    # N = 1, V = 0: maximise -(s^2 + a^2) over a: a = 0; with V(s') = -s'^2: a = -s/2 (inside the bounds).
    p = LearnedMPC(integ_dynamics, integ_reward, lambda s: -(s**2).sum(1), 1, BOX1, seed=0, dtype="float64",
                   iterations=15)
    a = p.act(np.array([0.8]))
    assert a.shape == (1,) and a.dtype == np.float64
    assert a[0] == pytest.approx(-0.4, abs=1e-4)


def test_actions_stay_inside_the_bounds():
    # The reward grows with the action, so the optimum is the upper bound of each dimension.
    box = gym.spaces.Box(np.array([-2.0, -0.5], np.float32), np.array([2.0, 0.3], np.float32), dtype=np.float32)
    p = LearnedMPC(lambda s, a: s, lambda s, a: a.sum(1), zero_value, 4, box, seed=1, iterations=15)
    a = p.act(np.zeros(3))
    assert a.dtype == np.float32
    assert box.contains(a)
    assert a == pytest.approx([2.0, 0.3], abs=1e-3)
    assert np.all(p.last_result.plan <= box.high + 1e-7) and np.all(p.last_result.plan >= box.low - 1e-7)


def test_proposal_warm_start_keeps_an_optimal_actor_plan():
    # The exact one-step optimum a = -s/2 as the actor: one poor iteration cannot beat it, so the planner
    # returns it; without the actor the same poor search is visibly off.
    def actor(s):
        return -0.5 * s

    def value(s):
        return -(s**2).sum(1)

    kw = dict(seed=3, dtype="float64", iterations=1, samples=4, elites=2, noise_std=1.0, grad_steps=0)
    with_actor = LearnedMPC(integ_dynamics, integ_reward, value, 1, BOX1, proposal=actor, **kw)
    without = LearnedMPC(integ_dynamics, integ_reward, value, 1, BOX1, **kw)
    s = np.array([0.8])
    assert with_actor.act(s)[0] == pytest.approx(-0.4, abs=1e-12)
    assert abs(without.act(s)[0] + 0.4) > 1e-3


def test_shifted_plan_accumulates_the_search_across_steps():
    # A weak search (one CEM iteration of 16 samples per step, N = 5) on a time-invariant problem whose
    # optimal plan is the constant 0.3 (reward -(a - 0.3)^2, static state, J* = 0): the shifted optimal plan
    # stays optimal, so carrying it over lets the search continue from step to step and the gap to J* keeps
    # shrinking; restarted cold (reset before every act) it stays at the one-iteration level.
    def run(reset_each_step):
        p = LearnedMPC(lambda s, a: s, lambda s, a: -((a - 0.3) ** 2).sum(1), zero_value, 5, BOX1, seed=7,
                       dtype="float64", iterations=1, samples=16, elites=4, noise_std=0.5, grad_steps=0)
        gaps = []
        for _ in range(25):
            if reset_each_step:
                p.reset()
            p.act(np.zeros(1))
            gaps.append(-p.last_result.value)
        return gaps

    warm, cold = run(False), run(True)
    assert all(b <= a + 1e-15 for a, b in zip(warm, warm[1:]))  # the best plan never gets worse
    assert np.mean(warm[-5:]) < 0.1 * np.mean(cold[-5:])


@pytest.mark.parametrize("method", ["cem", "mppi"])
def test_same_seed_same_actions_and_reset_reseeds(method):
    def make(seed):
        return LearnedMPC(integ_dynamics, integ_reward, zero_value, 3, BOX1, seed=seed, method=method,
                          iterations=2, samples=8, elites=2)

    obs = [np.array([0.3]), np.array([-0.7]), np.array([0.1])]
    p = make(5)
    a = [p.act(o) for o in obs]
    p = make(5)
    b = [p.act(o) for o in obs]
    assert np.array_equal(np.array(a), np.array(b))
    p6 = make(6)
    c = [p6.act(o) for o in obs]
    assert not np.array_equal(np.array(a), np.array(c))
    p.reset(seed=5)
    assert np.array_equal(np.array([p.act(o) for o in obs]), np.array(b))


def test_controller_protocol_and_solve_times():
    p = LearnedMPC(integ_dynamics, integ_reward, zero_value, 2, BOX1, seed=0, iterations=2, samples=8, elites=2,
                   grad_steps=0)
    assert isinstance(p, Controller)
    p.reset(seed=0)
    for _ in range(3):
        p.act(np.array([0.5]))
    p.reset()
    p.act(np.array([0.5]))
    assert len(p.solve_times) == 4 and all(t > 0 for t in p.solve_times)
    assert len(p.cpu_times) == 4 and all(t >= 0 for t in p.cpu_times)
    assert p.last_solve_time == p.solve_times[-1] == p.last_result.solve_time
    # one warm-start candidate, 2 iterations of 8 samples and the final mean
    assert p.last_result.evaluations == 1 + 2 * 8 + 1


def test_env_step_with_the_planner():
    # It acts in a real env: Pendulum-v1 with a trivial model accepts every action it returns.
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    p = LearnedMPC(lambda s, a: s, lambda s, a: -(a**2).sum(1), zero_value, 3, env.action_space, seed=0)
    for _ in range(3):
        a = p.act(obs)
        assert env.action_space.contains(a)
        obs, *_ = env.step(a)
    env.close()


# ---------------------------------------------------------------------- bad configurations
def _make(**kw):
    args = dict(dynamics=integ_dynamics, reward=integ_reward, terminal_value=zero_value, horizon=3,
                action_space=BOX1)
    args.update(kw)
    return LearnedMPC(**args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(method="random"), r"method must be one of \['cem', 'mppi', 'enumerate'\]"),
        (dict(horizon=0), "horizon must be > 0"),
        (dict(horizon=2.5), "horizon must be an integer"),
        (dict(gamma=1.5), r"gamma must be a number in \[0, 1\]"),
        (dict(samples=1), "samples must be >= 2"),
        (dict(samples=8, elites=9), r"elites must be <= samples \(8\)"),
        (dict(iterations=0), "iterations must be > 0"),
        (dict(temperature=0.0), "temperature must be > 0"),
        (dict(momentum=1.0), r"momentum must be in \[0, 1\)"),
        (dict(noise_std=-1.0), "noise_std must be None, a positive number"),
        (dict(noise_std=[1.0, 2.0]), "noise_std must have shape"),
        (dict(dtype="float16"), r"dtype must be one of \['float32', 'float64'\]"),
        (dict(seed=-3), "seed must be None or a non-negative integer"),
        (dict(dynamics="not a function"), "dynamics must be callable"),
        (dict(proposal=3), "proposal must be None or callable"),
        (dict(action_space=gym.spaces.Box(-1.0, 1.0, (2, 2))), "action_space must be a 1-D gymnasium.spaces.Box or"),
        (dict(action_space=gym.spaces.MultiDiscrete([2, 2])), "action_space must be a 1-D gymnasium.spaces.Box or"),
        (dict(grad_method="sgd"), r"grad_method must be one of \['adam', 'lbfgs'\]"),
        (dict(grad_steps=-1), "grad_steps must be >= 0"),
        (dict(grad_steps=2.0), "grad_steps must be an integer"),
        (dict(grad_lr=0.0), "grad_lr must be > 0"),
        (dict(keep_elites="yes"), "keep_elites must be True or False"),
        (dict(min_std=-1.0), "min_std must be >= 0"),
        (dict(device="gpu0"), "device must be a torch device string"),
        (dict(action_space=gym.spaces.Box(-np.inf, np.inf, (1,))), "noise_std must be given"),
        (dict(config="fast"), "config must be a PlannerConfig"),
    ],
)
def test_bad_configurations_raise_value_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _make(**kwargs)


def test_unknown_setting_is_a_type_error():
    with pytest.raises(TypeError, match="unexpected keyword argument.*sample_count"):
        _make(sample_count=10)


def test_config_and_keyword_settings_combine():
    cfg = PlannerConfig(samples=64, elites=8, iterations=3)
    p = _make(config=cfg, iterations=5)
    assert (p.config.samples, p.config.elites, p.config.iterations) == (64, 8, 5)


def test_settings_are_validated_when_set():
    # The config is frozen: a setting cannot be changed past its validation; dataclasses.replace re-validates.
    p = _make()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.config.samples = 1
    with pytest.raises(ValueError, match="samples must be >= 2"):
        dataclasses.replace(p.config, samples=1)


def test_callables_with_wrong_shapes_are_named():
    p = _make(reward=lambda s, a: -(s**2))  # (B, 1) is accepted as (B,)
    p.act(np.array([0.2]))
    p = _make(reward=lambda s, a: torch.zeros(3))
    with pytest.raises(ValueError, match=r"reward must return shape \(\d+,\)"):
        p.act(np.array([0.2]))
    p = _make(dynamics=lambda s, a: s.sum())
    with pytest.raises(ValueError, match="dynamics must return shape"):
        p.act(np.array([0.2]))
    p = _make(terminal_value=lambda s: s.numpy())
    with pytest.raises(ValueError, match="terminal_value must return a torch.Tensor"):
        p.act(np.array([0.2]))


def test_bad_observation():
    p = _make()
    with pytest.raises(ValueError, match="obs must be a finite 1-D array"):
        p.act(np.array([[0.1]]))
    with pytest.raises(ValueError, match="obs must be a finite 1-D array"):
        p.act(np.array([np.nan]))
    with pytest.raises(ValueError, match="seed must be None or a non-negative integer"):
        p.reset(seed=1.5)


# ---------------------------------------------------------------------- gradient refinement
def test_gradient_refinement_reaches_the_optimum_that_sampling_misses():
    # N = 1, V(s') = -s'^2: the optimum is a = -s/2. One iteration of 4 samples misses it; the same search
    # followed by a gradient refinement of the action gets closer (and says so in the result).
    kw = dict(seed=3, dtype="float64", iterations=1, samples=4, elites=2, noise_std=1.0)
    value = lambda s: -(s**2).sum(1)  # noqa: E731
    s = np.array([0.8])
    coarse = LearnedMPC(integ_dynamics, integ_reward, value, 1, BOX1, grad_steps=0, **kw)
    assert abs(coarse.act(s)[0] + 0.4) > 1e-3 and not coarse.last_result.refined
    for method in ("lbfgs", "adam"):
        fine = LearnedMPC(integ_dynamics, integ_reward, value, 1, BOX1, grad_steps=30, grad_method=method, **kw)
        a = fine.act(s)
        assert fine.last_result.refined and fine.last_result.value > coarse.last_result.value
        # L-BFGS solves this quadratic; Adam's fixed-schedule steps only get close (why L-BFGS is the default)
        assert a[0] == pytest.approx(-0.4, abs=1e-6 if method == "lbfgs" else 2e-2)
        assert fine.last_result.evaluations > coarse.last_result.evaluations


def test_gradient_refinement_is_projected_onto_the_box():
    # Reward grows with the action: the gradient pushes past the upper bound, the plan stays on it.
    p = LearnedMPC(lambda s, a: s, lambda s, a: 3.0 * a.sum(1), zero_value, 3, BOX1, seed=0, grad_steps=10,
                   iterations=1, samples=4, elites=2, dtype="float64")
    p.act(np.zeros(1))
    assert np.all(p.last_result.plan <= 1.0) and p.last_result.plan == pytest.approx(np.ones((3, 1)), abs=1e-9)


def test_non_differentiable_model_falls_back_to_sampling():
    # A numpy model (``.numpy()`` on a tensor that requires grad raises) and a model that detaches its output:
    # one warning, the reason kept, and the plan is exactly the one of the sampling search alone, same seed.
    def numpy_dynamics(s, a):
        return torch.as_tensor(s.numpy() + a.numpy())

    def detached_dynamics(s, a):
        return (s + a).detach()

    for dynamics in (numpy_dynamics, detached_dynamics):
        kw = dict(seed=4, iterations=2, samples=16, elites=4)
        plain = LearnedMPC(dynamics, lambda s, a: -(s**2).sum(1).detach(), zero_value, 3, BOX1, grad_steps=0, **kw)
        refined = LearnedMPC(dynamics, lambda s, a: -(s**2).sum(1).detach(), zero_value, 3, BOX1, grad_steps=5, **kw)
        with pytest.warns(RuntimeWarning, match="not differentiable"):
            a = refined.act(np.array([0.5]))
        assert refined.gradient_error is not None
        assert np.array_equal(a, plain.act(np.array([0.5])))
        assert np.array_equal(refined.last_result.plan, plain.last_result.plan)
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the second step does not try (or warn) again
            assert np.array_equal(refined.act(np.array([0.1])), plain.act(np.array([0.1])))


def test_refinement_leaves_network_gradients_alone():
    # Planning through a torch net must not accumulate .grad on its parameters (a training loop owns those).
    torch.manual_seed(0)
    net = torch.nn.Linear(2, 1)

    def dynamics(s, a):
        return net(torch.cat([s, a], 1))

    p = LearnedMPC(dynamics, integ_reward, lambda s: -(s**2).sum(1), 3, BOX1, seed=0, grad_steps=5,
                   iterations=1, samples=8, elites=2)
    p.act(np.array([0.3]))
    assert all(q.grad is None for q in net.parameters())
