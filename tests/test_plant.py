"""The plant declaration (SPEC 12): from_control, derived models and controllers, against independent truths."""

from __future__ import annotations

import json
from pathlib import Path

import control
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpc_bridge  # noqa: F401  (registers the envs)
from mpc_bridge.envs import EnvSpec, env_spec, from_control, register_env_spec
from mpc_bridge.plant import Plant

ROOT = Path(__file__).resolve().parents[1]

# a DC motor (speed, current; input the voltage): continuous StateSpace, ZOH at 0.05 s
J, b, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5
MOTOR = control.ss([[-b / J, K / J], [-K / L, -R / L]], [[0], [1 / L]], np.eye(2), 0)
G2, E1 = np.diag([1.0, 0.1]), np.array([[0.01]])


def _motor(env_id: str = "test/DCMotor-v0", **kw) -> str:
    args = dict(G=G2, E=E1, u_min=-10, u_max=10, x0_low=[-5, -1], x0_high=[5, 1], max_steps=40, dt=0.05,
                x_min=[-6, -5], x_max=[6, 5], replace=True)
    return from_control(MOTOR, id=env_id, **{**args, **kw})


def _duffing(t, x, u, params):  # a damped Duffing oscillator: x'' = -k x - a x^3 - c x' + u
    return np.array([x[1], -params["k"] * x[0] - params["a"] * x[0] ** 3 - params["c"] * x[1] + u[0]])


DUFFING = control.nlsys(_duffing, None, inputs=1, states=2, outputs=2, params={"k": 1.0, "a": 0.5, "c": 0.2})


def _duffing_env(env_id: str = "test/Duffing-v0", **kw) -> str:
    args = dict(G=np.eye(2), E=[[0.1]], u_min=-2, u_max=2, x0_low=[-1, -1], x0_high=[1, 1], max_steps=40, dt=0.1,
                replace=True)
    return from_control(DUFFING, id=env_id, **{**args, **kw})


# ------------------------------------------------------------------------------------------------ from_control
def test_state_space_env_is_the_zoh_model_with_the_bridge_reward_and_counted_bounds():
    env_id = _motor()
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    Ad, Bd = (np.asarray(m) for m in (control.c2d(MOTOR, 0.05).A, control.c2d(MOTOR, 0.05).B))
    obs, info = env.reset(seed=3)
    assert np.all(obs >= [-5, -1]) and np.all(obs <= [5, 1]) and info["violation"] == 0
    u = np.array([20.0])  # clipped to 10
    nxt, r, term, trunc, info = env.step(u)
    assert np.allclose(nxt, Ad @ obs + Bd @ [10.0], atol=1e-12)
    assert r == pytest.approx(-(obs @ G2 @ obs + 0.01 * 100.0), abs=1e-12)
    env.unwrapped.state = np.array([0.0, 4.99])
    nxt, *_, info = env.step(np.array([10.0]))
    assert nxt[1] > 5 and info["violation"] == 1  # counted, never clipped
    steps = 2
    while not (term or trunc):
        _, _, term, trunc, _ = env.step(np.zeros(1))
        steps += 1
    assert trunc and not term and steps == 40  # time limit: truncation, never a terminal state
    A, B = env_spec(env_id).get_plant().linearize()
    assert np.allclose(A, Ad, atol=1e-12) and np.allclose(B, Bd, atol=1e-12)


def test_nonlinear_iosystem_is_integrated_by_rk4_and_linearised_exactly():
    env_id = _duffing_env()
    check_env(gym.make(env_id).unwrapped, skip_render_check=True)
    plant = env_spec(env_id).get_plant()
    assert plant.casadi_error() is None
    # a linear updfcn: one RK4 step is the 4th-order Taylor polynomial of expm(h A) (hand-computed truth)
    Ac = np.array([[0.0, 1.0], [-1.0, -0.2]])
    lin = control.nlsys(lambda t, x, u, p: Ac @ x + np.array([0.0, u[0]]), None, inputs=1, states=2, outputs=2)
    pid = from_control(lin, id="test/LinRK4-v0", G=np.eye(2), E=[[1.0]], u_min=-1, u_max=1, x0_low=-1,
                       x0_high=1, max_steps=10, dt=0.1, replace=True)
    A, _ = env_spec(pid).get_plant().linearize()
    hA = 0.1 * Ac
    taylor = np.eye(2) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    assert np.allclose(A, taylor, atol=1e-14)
    # the duffing linearisation at 0 is the linear part's (the cubic term has zero slope there)
    A, B = plant.linearize()
    hA = 0.1 * np.array([[0.0, 1.0], [-1.0, -0.2]])
    assert np.allclose(A, np.eye(2) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24, atol=1e-14)
    # mismatch scales the declared parameters, and an unknown name lists them
    env = env_spec(env_id).scale(gym.make(env_id), k=2.0)
    assert env.unwrapped.params["k"] == 2.0
    with pytest.raises(ValueError, match="unknown parameter 'mass'.*declared: a, c, k"):
        plant.scaled_params({"mass": 2.0})


def test_bad_declarations_get_one_line_naming_the_argument():
    with pytest.raises(ValueError, match=r"G must have shape \(2, 2\), got \(3, 3\)"):
        _motor("test/Bad-v0", G=np.eye(3))
    with pytest.raises(ValueError, match="dt is required"):
        from_control(MOTOR, id="test/Bad2-v0", G=G2, E=E1, u_min=-1, u_max=1, x0_low=0, x0_high=1, max_steps=5)
    with pytest.raises(ValueError, match="not an equilibrium"):
        _motor("test/Bad3-v0", x_eq=[1.0, 0.0])
    with pytest.raises(ValueError, match="StateSpace has no parameters"):
        _motor("test/Bad4-v0", params={"R": 1.0})
    with pytest.raises(TypeError, match="unexpected"):
        _motor("test/Bad5-v0", horizn=3)


class _Cart(gym.Env):
    """A hand-written env: a cart on a line (position, velocity) pushed left, not at all, or right."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = gym.spaces.Discrete(3)
        self.state = np.zeros(2)

    def _get_obs(self):
        return self.state.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-1, 1, 2)
        self._k = 0
        return self._get_obs(), {}

    def step(self, a):
        u = (-1.0, 0.0, 1.0)[int(a)]
        x = self.state
        r = -float(x @ x + 0.1 * u * u)
        self.state = _cart_step(x, np.array([u]), {})
        self._k += 1
        return self._get_obs(), r, False, self._k >= 30, {}


def _cart_step(x, u, p):
    return np.array([x[0] + 0.1 * x[1], x[1] + 0.1 * u[0]]) if isinstance(x, np.ndarray) else \
        __import__("casadi").vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * u[0])


CART = Plant(n=2, m=1, step=_cart_step, G=np.eye(2), E=[[0.1]], u_min=-1, u_max=1,
             action_inputs=[[-1.0], [0.0], [1.0]], noise_index=(1,), name="cart")


def test_a_hand_written_env_declares_its_plant_and_wrong_dimensions_are_refused():
    spec = register_env_spec(EnvSpec(id="test/Cart-v0", plant=CART), entry_point=_Cart, replace=True)
    assert spec.get_plant() is CART
    bad = Plant(n=3, m=1, step=lambda x, u, p: x, G=np.eye(3), E=[[1.0]])
    with pytest.raises(ValueError, match=r"n=3 disagrees with the observation space of test/Cart3-v0 of shape \(2,\)"):
        register_env_spec(EnvSpec(id="test/Cart3-v0", plant=bad), entry_point=_Cart, replace=True)
    few = Plant(n=2, m=1, step=_cart_step, G=np.eye(2), E=[[1.0]], action_inputs=[[-1.0], [1.0]])
    with pytest.raises(ValueError, match="action_inputs has 2 rows but the action space of test/Cart2-v0 has 3"):
        register_env_spec(EnvSpec(id="test/Cart2-v0", plant=few), entry_point=_Cart, replace=True)


# ------------------------------------------------------------------------------------------------ controllers
def test_linear_mpc_from_the_declaration_equals_linear_mpc_on_the_same_matrices():
    from linear_mpc import LinearMPC
    from studies.plant_controllers import TRUE_LINEAR, true_controller

    env_id = _motor()
    env = gym.make(env_id)
    ctrl = true_controller(env_id, TRUE_LINEAR, env)
    Ad, Bd = (np.asarray(m) for m in (control.c2d(MOTOR, 0.05).A, control.c2d(MOTOR, 0.05).B))
    ref = LinearMPC((Ad, Bd), G2, E1, 20, P="dare", u_min=-10, u_max=10, x_min=[-6, -5], x_max=[6, 5], solver="daqp")
    rng = np.random.default_rng(0)
    for x in rng.uniform([-5, -1], [5, 1], size=(20, 2)):
        assert np.allclose(ctrl.policy.solve(x).u, ref.solve(x).u, atol=1e-9)


def test_least_squares_recovers_a_noiseless_linear_plant_and_its_mpc_matches_the_true_one():
    from mpc_bridge.evaluation import evaluate
    from studies.plant_controllers import (
        LS_ID,
        TRUE_LINEAR,
        identified_controller,
        learner_transitions,
        true_controller,
    )

    env_id = _motor()
    X, U, Xn = learner_transitions(env_id, 200, seed=100)
    env = gym.make(env_id)
    ctrl, info = identified_controller(env_id, LS_ID, (X, U, Xn), env)
    Ad, Bd = (np.asarray(m) for m in (control.c2d(MOTOR, 0.05).A, control.c2d(MOTOR, 0.05).B))
    assert np.allclose(info["A"], Ad, atol=1e-8) and np.allclose(info["B"], Bd, atol=1e-8)
    assert np.allclose(info["c"], 0, atol=1e-8)
    ours = evaluate(ctrl, env, episodes=2, seed=7).summary()["return_mean"]
    true = evaluate(true_controller(env_id, TRUE_LINEAR, env), env, episodes=2, seed=7).summary()["return_mean"]
    assert ours == pytest.approx(true, rel=1e-6)


def test_sindy_recovers_the_cubic_term_of_the_duffing_plant():
    from studies.plant_controllers import SINDY_ID, identified_controller, learner_transitions

    env_id = _duffing_env(sindy={"degree": 3})
    X, U, Xn = learner_transitions(env_id, 600, seed=100)
    _, info = identified_controller(env_id, SINDY_ID, (X, U, Xn), gym.make(env_id))
    speed = info["terms"]["1"]  # the change of x1 over one RK4 step of dt = 0.1: about dt (-k x0 - a x0^3 ...)
    assert speed.get("x0^3") == pytest.approx(-0.5 * 0.1, abs=0.01)
    assert speed.get("x0") == pytest.approx(-1.0 * 0.1, abs=0.01) and speed.get("u0") == pytest.approx(0.1, abs=0.01)


def test_methods_leave_out_what_the_declaration_cannot_support():
    from studies.plant_controllers import LS_ID, SINDY_ID, TRUE_LINEAR, TRUE_NMPC, methods

    def step(x, u, p):  # not traceable by CasADi: an if on the state
        return np.array([x[0] + 0.1 * u[0] if x[0] < 10 else x[0]])

    plant = Plant(n=1, m=1, step=step, G=[[1.0]], E=[[1.0]], u_min=-1, u_max=1)
    lin = control.ss([[1.0]], [[0.1]], [[1.0]], 0, dt=0.1)
    env_id = from_control(lin, id="test/Scalar-v0", G=[[1.0]], E=[[1.0]], u_min=-1, u_max=1, x0_low=-1, x0_high=1,
                          max_steps=10, replace=True)
    spec = env_spec(env_id)
    register_env_spec(EnvSpec(id="test/Untraceable-v0", plant=plant), entry_point=gym.registry[env_id].entry_point,
                      replace=True)
    true, identified, left = methods("test/Untraceable-v0")
    assert true == [TRUE_LINEAR] and identified == [LS_ID]
    assert "cannot be traced by CasADi" in left[TRUE_NMPC] and "cannot be traced" in left[SINDY_ID]
    assert spec.get_plant() is not None
    register_env_spec(EnvSpec(id="test/CartNoInputs-v0", plant=Plant(n=2, m=1, step=_cart_step, G=np.eye(2),
                                                                       E=[[1.0]])), entry_point=_Cart, replace=True)
    _, _, left = methods("test/CartNoInputs-v0")
    assert "discrete actions without their inputs" in left[TRUE_LINEAR]


# ------------------------------------------------------------------------------------------------ the built-ins
def test_the_builtin_study_reads_its_envs_through_the_declarations_with_the_same_identities():
    import studies.catalog  # noqa: F401
    from studies import classical_vs_learned as cvl
    from studies.store import RunStore

    stored = json.loads((ROOT / "results/classical-vs-learned/study.json").read_text())
    store = RunStore(ROOT / "results/runs")
    # the "+ safety filter" rows (issue 28 part 5) are not in the committed run yet: compared without them
    pending = "evaluate-learned-filtered"
    assert [store.entry(s).identity for s in cvl.build(False, None) if s.kind != pending] == [
        r["identity"] for r in stored["runs"] if r["kind"] != pending]
    for env_id in cvl.ENVS:
        assert env_spec(env_id).get_plant() is not None


def test_a_stored_run_reproduces_through_the_declaration(tmp_path):
    """The first episode of the committed CartPole-v1 true LinearMPC run (seed 100, nominal), rerun now."""
    import csv

    import studies.catalog  # noqa: F401
    from studies.jobs import JOBS

    stored = json.loads((ROOT / "results/classical-vs-learned/study.json").read_text())
    run = next(r for r in stored["runs"] if r["kind"] == "evaluate-controller-mismatch" and r["env"] == "CartPole-v1"
               and r["method"] == "LinearMPC (true lin.)" and r["seed"] == 100 and r["model"] == "length x4")
    folder = (ROOT / "results/classical-vs-learned" / run["folder"]).resolve()
    job = json.loads((folder / "job.json").read_text())
    options = {**job["options"], "episodes": 1}
    JOBS[job["kind"]].run(JOBS[job["kind"]].normalise(options), tmp_path)
    new = next(csv.DictReader(open(tmp_path / "episodes.csv")))
    old = next(csv.DictReader(open(folder / "episodes.csv")))
    assert (new["return"], new["success"], new["violations"]) == (old["return"], old["success"], old["violations"])


# ------------------------------------------------------------------------------------------------ end to end
def _fragile(t, x, u, params):  # the Duffing oscillator, whose model returns inf once its gain is scaled past 1.5
    if params["gain"] > 1.5:
        return np.array([np.inf, np.inf])
    return np.array([x[1], -x[0] - 0.5 * x[0] ** 3 - 0.2 * x[1] + params["gain"] * u[0]])


def test_compare_on_a_nonlinear_iosystem_runs_the_grid_and_fails_only_the_runs_whose_dynamics_blow_up(tmp_path):
    from studies.compare import compare
    from studies.runner import RunsFailed

    sys_ = control.nlsys(_fragile, None, inputs=1, states=2, outputs=2, params={"gain": 1.0})
    env_id = from_control(sys_, id="test/Fragile-v0", G=np.eye(2), E=[[0.1]], u_min=-2, u_max=2, x0_low=-1,
                          x0_high=1, max_steps=30, dt=0.1, replace=True)
    with pytest.raises(RunsFailed) as failed:
        compare(env_id, out=tmp_path, quick=True, budgets=[150], episodes=1, workers=1, mismatch=["gain=2"],
                log=lambda line: None)
    folder = failed.value.folder
    assert failed.value.failed and all("non-finite state" in err for err in failed.value.failed.values())
    rows = list(__import__("csv").DictReader(open(folder / "results.csv")))
    nominal = {r["method"] for r in rows if r["mismatch"] == "nominal"}
    assert nominal == {"LinearMPC (true lin.)", "SL-MPC (true)", "NMPC (true)", "LinearMPC (LS id.)",
                       "NMPC (SINDy id.)", "LearnedMPC (DDPG-MPC N=2)", "policy (DDPG-MPC N=2)", "model-free (DDPG)"}
    assert not [r for r in rows if r["mismatch"] == "gain x2"]  # every run at the blowing-up setting failed
    summary = (folder / "summary.md").read_text()
    assert "Failed runs" in summary and "QUICK PRESET" in summary and "| nominal |" in summary
    for png in ("return_vs_samples.png", "return_vs_compute.png"):
        assert (folder / png).stat().st_size > 10_000


def test_compare_on_a_hand_written_env_and_its_bad_input(tmp_path, capsys):
    from studies.cli import main
    from studies.compare import compare

    register_env_spec(EnvSpec(id="test/Cart-v0", plant=CART), entry_point=_Cart, replace=True)
    folder = compare("test/Cart-v0", out=tmp_path, quick=True, budgets=[150], episodes=1, workers=1,
                     log=lambda line: None)
    rows = {r["method"]: r for r in __import__("csv").DictReader(open(folder / "results.csv"))}
    assert {"LinearMPC (true lin.)", "NMPC (true)", "LinearMPC (LS id.)", "LearnedMPC (DQN-MPC N=2)",
            "model-free (DQN)"} <= set(rows)
    # the true-model LinearMPC regulates the cart better than a DQN trained for 150 steps
    assert float(rows["LinearMPC (true lin.)"]["return"]) > float(rows["model-free (DQN)"]["return"])
    assert main(["compare", "--env", "test/Cart-v0", "--mismatch", "mass=2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown --mismatch parameter 'mass' of test/Cart-v0; declared: none" in err and err.count("\n") == 1


def test_an_env_without_a_plant_gets_the_learners_only_and_says_why():
    from studies.compare import compare_study
    from studies.plant_controllers import methods

    register_env_spec(EnvSpec(id="test/CartNoPlant-v0"), entry_point=_Cart, replace=True)
    true, identified, left = methods("test/CartNoPlant-v0")
    assert true == [] and identified == [] and len(left) == 5
    assert all("no plant declaration" in why for why in left.values())
    specs = compare_study("test/CartNoPlant-v0", quick=True, budgets=[150]).build(True, None, None)
    assert {s.kind for s in specs} == {"train", "evaluate-learned"} and len(specs) == 5  # 2 trainings, 3 evaluations


def test_the_safety_filter_of_a_declaration_is_the_filter_of_its_matrices_and_bounds():
    from linear_mpc import SafetyFilter

    di = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), 0)
    env_id = from_control(di, id="test/DoubleIntegrator-v0", G=np.eye(2), E=[[0.1]], u_min=-1, u_max=1,
                          x0_low=-0.5, x0_high=0.5, max_steps=50, dt=0.1, x_min=[-1, -1], x_max=[1, 1], horizon=10,
                          replace=True)
    plant = env_spec(env_id).get_plant()
    ours = SafetyFilter.from_plant(plant, solver="daqp")
    A, B = (np.asarray(m) for m in (control.c2d(di, 0.1).A, control.c2d(di, 0.1).B))
    ref = SafetyFilter((A, B), 10, x_min=[-1, -1], x_max=[1, 1], u_min=-1, u_max=1, G=np.eye(2), E=[[0.1]],
                       solver="daqp")
    rng = np.random.default_rng(3)
    for x, u in zip(rng.uniform(-0.6, 0.6, (30, 2)), rng.uniform(-1, 1, (30, 1))):
        a, r = ours.filter(x, u), ref.filter(x, u)
        assert np.array_equal(a.u, r.u) and a.intervened == r.intervened
    with pytest.raises(ValueError, match="equilibrium at the origin"):
        SafetyFilter.from_plant(Plant(n=1, m=1, step=lambda x, u, p: [0.5 * x[0] + u[0] + 0.5], G=[[1.0]], E=[[1.0]],
                                      x_eq=[1.0], u_eq=[0.0]))
