"""LearnedMPC with the true LQ model, reward and terminal value picks equ6's first action (SPEC section 4).

With ``s' = As + Ba``, reward ``-(s'Gs + a'Ea)``, gamma = 1 and terminal value ``-s'Ps`` (P the DARE solution), or
the terminal critic ``Q(s, a) = -(s'Gs + a'Ea + (As+Ba)'P(As+Ba))`` at the LQR policy ``a = -Ks`` (SPEC 4), equ8's
objective is minus equ6's cost, so both pick the same first action, ``-K s`` for every horizon. The truth is
``linear_mpc.LinearMPC(P="dare")`` (DAQP, an exact active-set QP solver) and the bridge's LQR gain.

Stated tolerance of the defaults (CEM 128 samples x 4 iterations, 16 elites, then L-BFGS for 15 iterations, float32):
``|a - a_mpc|_inf <= 1e-2 max(1, |a_mpc|_inf)`` on the double integrator and a 4-state system (two coupled masses,
m = 2) for N = 1..10 and on a 3-state unstable system (m = 2) at N = 3 and 8, from cold (no shifted plan). Sampling
alone cannot get there on the ill-conditioned cases (its diagonal Gaussian stalls): the same defaults with
``grad_steps=0`` are off by more than 10% on the 4-state system at N = 10 (measured 0.4-1.0 over N = 1..10, see
``benchmarks/planner_timing.py --sweep-only``). MPPI (fixed covariance) reaches ``1e-2 max(1, |a_mpc|_inf)`` on the
double integrator for N <= 3.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch

import mpc_bridge  # noqa: F401  (registers mpc_bridge/LinearQuadratic-v0)
from learned_mpc.planner import LearnedMPC
from linear_mpc import LinearMPC
from mpc_bridge.lq import LQProblem

DINT = (np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), np.eye(2), np.array([[0.1]]))
TWO_MASSES = (
    np.array([[1.0, 0.1, 0.0, 0.0], [-0.1, 0.98, 0.1, 0.0], [0.0, 0.0, 1.0, 0.1], [0.1, 0.0, -0.1, 0.98]]),
    np.array([[0.005, 0.0], [0.1, 0.0], [0.0, 0.005], [0.0, 0.1]]),
    np.eye(4),
    0.1 * np.eye(2),
)
UNSTABLE = (
    np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.3], [0.1, 0.0, 0.95]]),
    np.array([[1.0, 0.0], [0.0, 0.5], [0.3, 1.0]]),
    np.diag([1.0, 2.0, 0.5]),
    np.diag([0.5, 1.0]),
)
SYSTEMS = {"double-integrator": (DINT, 5.0), "unstable-3x2": (UNSTABLE, 1.0), "two-masses": (TWO_MASSES, 5.0)}
CEM = dict(samples=512, elites=32, iterations=30, momentum=0.3, dtype="float64")
TOL = 1e-3
BOUND = 10.0  # input bound of the defaults test: not active on the optimal plans from its states (checked)


def _states(n, k=3, seed=0):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (k, n))


def _err(a, ref):
    return np.max(np.abs(a - ref)) / max(1.0, np.max(np.abs(ref)))


def _unbounded(m):
    return gym.spaces.Box(-np.inf, np.inf, (m,), np.float64)


def _critic_terminal(problem):
    """SPEC 4's terminal critic Q*(s, a) with P from the DARE, and the LQR policy pi(s) = -K s (torch, float32)."""
    dyn, rew, value = problem.torch_model()
    K = torch.as_tensor(problem.gain(), dtype=torch.float32)

    def q(s, a):
        return rew(s, a) + value(dyn(s, a))

    def pi(s):
        return -s @ K.T

    return dyn, rew, q, pi


def _defaults_errors(system, horizon, **settings):
    A, B, G, E = system
    problem = LQProblem(A, B, G, E)
    dyn, rew, q, pi = _critic_terminal(problem)
    space = gym.spaces.Box(-BOUND, BOUND, (B.shape[1],), np.float32)
    mpc = LinearMPC((A, B), G, E, horizon, P="dare", u_min=-BOUND, u_max=BOUND, solver="daqp")
    planner = LearnedMPC(dyn, rew, q, horizon, space, terminal_policy=pi, seed=horizon, **settings)
    errs = []
    for x in _states(A.shape[0], seed=100 + horizon):
        res = mpc.solve(x)
        assert np.max(np.abs(res.u)) < BOUND  # the bound is inactive, so equ6 is the unconstrained LQR
        assert res.u[0] == pytest.approx(problem.optimal_action(x), abs=1e-6)
        planner.reset()
        errs.append(_err(planner.act(x), res.u[0]))
    return errs


@pytest.mark.parametrize("horizon", range(1, 11))
@pytest.mark.parametrize("system", ["double-integrator", "two-masses"])
def test_defaults_match_linear_mpc_dare_within_one_percent(system, horizon):
    errs = _defaults_errors(SYSTEMS[system][0], horizon)
    assert max(errs) <= 1e-2, errs


@pytest.mark.parametrize("horizon", [3, 8])
def test_defaults_on_the_ill_conditioned_unstable_system(horizon):
    # N = 8: the condensed Hessian's condition number is 279, where CEM alone stalled near 3e-2.
    assert max(_defaults_errors(UNSTABLE, horizon)) <= 1e-2


def test_sampling_alone_misses_one_percent():
    # The same defaults without the gradient refinement: the diagonal Gaussian stalls on the 4-state system.
    assert max(_defaults_errors(TWO_MASSES, 10, grad_steps=0)) > 0.1


@pytest.mark.parametrize(
    ("system", "horizon"),
    [("double-integrator", 1), ("double-integrator", 3), ("double-integrator", 8), ("unstable-3x2", 1),
     ("unstable-3x2", 3)],
)
def test_first_action_matches_linear_mpc_dare(system, horizon):
    (A, B, G, E), std = SYSTEMS[system]
    env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E)
    problem = env.unwrapped.problem
    dyn, rew, value = problem.torch_model()
    mpc = LinearMPC((A, B), G, E, horizon, P="dare", solver="daqp")
    planner = LearnedMPC(dyn, rew, value, horizon, env.action_space, seed=horizon, noise_std=std, **CEM)
    for x in _states(A.shape[0], seed=horizon):
        planner.reset()
        a_mpc = mpc.control(x)
        assert a_mpc == pytest.approx(problem.optimal_action(x), abs=1e-6)  # equ6 with the DARE P is LQR
        a = planner.act(x)
        assert _err(a, a_mpc) <= TOL, (a, a_mpc)
        # and its objective is minus equ6's optimal cost
        assert planner.last_result.value == pytest.approx(-problem.cost_to_go(x), rel=1e-6)


def test_terminal_critic_with_the_optimal_policy():
    # Terminal Q*(s, a) = -(s'Gs + a'Ea + (As+Ba)'P(As+Ba)) evaluated at pi(s) = -K s equals -s'Ps.
    A, B, G, E = DINT
    problem = LQProblem(A, B, G, E)
    dyn, rew, _ = problem.torch_model()
    P, K = (torch.as_tensor(M) for M in (problem.P, problem.gain()))

    def q_star(s, a):
        nxt = dyn(s, a)
        return rew(s, a) - ((nxt @ P) * nxt).sum(1)

    def pi(s):
        return -s @ K.T

    planner = LearnedMPC(dyn, rew, q_star, 3, _unbounded(1), terminal_policy=pi, seed=0, noise_std=5.0, **CEM)
    mpc = LinearMPC((A, B), G, E, 3, P="dare", solver="daqp")
    for x in _states(2):
        planner.reset()
        assert _err(planner.act(x), mpc.control(x)) <= TOL


def test_discounted_problem_matches_the_scaled_equ6():
    # With gamma < 1 the discounted problem equals an undiscounted one on (sqrt(g) A, sqrt(g) B) in the scaled
    # variables gamma^(k/2) x_k, gamma^(k/2) u_k, whose first input is unscaled: LinearMPC gives the truth.
    A, B, G, E = DINT
    gamma = 0.8
    problem = LQProblem(A, B, G, E, gamma=gamma)
    dyn, rew, value = problem.torch_model()
    planner = LearnedMPC(dyn, rew, value, 4, _unbounded(1), gamma=gamma, seed=1, noise_std=5.0, **CEM)
    mpc = LinearMPC((np.sqrt(gamma) * A, np.sqrt(gamma) * B), G, E, 4, P="dare", solver="daqp")
    for x in _states(2, seed=1):
        planner.reset()
        a_mpc = mpc.control(x)
        assert a_mpc == pytest.approx(problem.optimal_action(x), abs=1e-6)
        assert _err(planner.act(x), a_mpc) <= TOL


def test_active_input_bounds_match_constrained_equ6():
    # |u| <= 1 binds from this state (the unconstrained first input is about -4.6): the planner, which clips
    # its samples to the Box, solves the same box-constrained problem as LinearMPC(P="dare", u_min, u_max).
    A, B, G, E = DINT
    env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E, u_min=-1.0, u_max=1.0)
    dyn, rew, value = env.unwrapped.problem.torch_model()
    x = np.array([1.5, 0.5])
    for horizon in (3, 6):
        mpc = LinearMPC((A, B), G, E, horizon, P="dare", u_min=-1.0, u_max=1.0, solver="daqp")
        res = mpc.solve(x)
        assert np.max(np.abs(res.u)) == pytest.approx(1.0)  # the bound is active
        planner = LearnedMPC(dyn, rew, value, horizon, env.action_space, seed=2, noise_std=1.0, **CEM)
        a = planner.act(x)
        assert env.action_space.contains(a)
        assert np.all(np.abs(planner.last_result.plan) <= 1.0)
        assert _err(a, res.u[0]) <= TOL
        assert np.max(np.abs(planner.last_result.plan - res.u)) <= 1e-2


def test_closed_loop_return_matches_linear_mpc_on_the_env():
    A, B, G, E = DINT
    env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E, max_steps=25)
    dyn, rew, value = env.unwrapped.problem.torch_model()
    controllers = {
        "planner": LearnedMPC(dyn, rew, value, 3, env.action_space, seed=3, noise_std=5.0,
                              **{**CEM, "iterations": 20}),
        "mpc": LinearMPC((A, B), G, E, 3, P="dare", solver="daqp"),
    }
    returns = {}
    for name, ctrl in controllers.items():
        obs, _ = env.reset(seed=11)
        ctrl.reset(seed=0)
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = env.step(ctrl.act(obs))
            total += r
            done = terminated or truncated
        returns[name] = total
    assert returns["planner"] == pytest.approx(returns["mpc"], rel=1e-5)
    assert returns["mpc"] < -1e-2  # a real episode, not a zero-cost one


@pytest.mark.parametrize("horizon", [1, 3])
def test_mppi_reaches_equ6_within_its_looser_tolerance(horizon):
    A, B, G, E = DINT
    problem = LQProblem(A, B, G, E)
    dyn, rew, value = problem.torch_model()
    planner = LearnedMPC(dyn, rew, value, horizon, _unbounded(1), method="mppi", seed=0, samples=256,
                         iterations=30, noise_std=0.3, temperature=1e-3, dtype="float64")
    for x in _states(2, seed=5):
        planner.reset()
        assert _err(planner.act(x), problem.optimal_action(x)) <= 1e-2


def test_cold_search_is_far_from_equ6():
    # The tolerance tests can fail: two CEM iterations from zero are visibly off.
    A, B, G, E = DINT
    problem = LQProblem(A, B, G, E)
    dyn, rew, value = problem.torch_model()
    planner = LearnedMPC(dyn, rew, value, 3, _unbounded(1), seed=0, noise_std=5.0,
                         **{**CEM, "iterations": 2, "grad_steps": 0})
    errs = [_err(planner.act(x), problem.optimal_action(x)) for x in _states(2)]
    assert max(errs) > 10 * TOL
