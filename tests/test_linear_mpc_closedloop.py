"""Closed loops: the OSQP docs quadcopter, python-control's MPT3 aircraft, python-control interconnection,
a gymnasium env through the Controller protocol, successive linearisation vs IPOPT NMPC on the pendulum."""

import casadi as ca
import control
import gymnasium as gym
import numpy as np
import pytest

import linear_mpc as L
import mpc_bridge
from linear_mpc.examples import aircraft, quadcopter


@pytest.mark.parametrize("solver", ["osqp", "daqp", "casadi"])
def test_quadcopter_closed_loop_reaches_reference_within_bounds(solver):
    d = quadcopter()
    mpc = L.LinearMPC((d["A"], d["B"]), d["G"], d["E"], 10, d["P"], x_min=d["x_min"], x_max=d["x_max"],
                      u_min=d["u_min"], u_max=d["u_max"], solver=solver, x_ref=d["x_ref"])
    x = d["x0"].copy()
    for _ in range(60):
        u = mpc.control(x)
        assert np.all(u >= d["u_min"] - 1e-6) and np.all(u <= d["u_max"] + 1e-6)
        x = d["A"] @ x + d["B"] @ u
        assert np.all(x >= d["x_min"] - 1e-5) and np.all(x <= d["x_max"] + 1e-5)
    assert abs(x[2] - 1.0) < 1e-3  # altitude reached
    assert np.abs(x[[3, 4, 5, 9, 10, 11]]).max() < 1e-3  # at rest


def test_aircraft_mpt3_tracks_steady_state():
    d = aircraft()
    plant = control.ss(d["A"], d["B"], np.eye(5), 0, d["dt"])
    mpc = L.LinearMPC(plant, d["G"], d["E"], 10, u_min=d["u_min"], u_max=d["u_max"], x_ref=d["x_ref"],
                      u_ref=d["u_ref"])
    x = d["x0"].copy()
    us = []
    for _ in range(80):
        u = mpc.control(x)
        us.append(u)
        x = d["A"] @ x + d["B"] @ u
    us = np.array(us)
    assert np.all(us >= d["u_min"] - 1e-6) and np.all(us <= d["u_max"] + 1e-6)
    np.testing.assert_allclose(d["C"] @ x, d["C"] @ d["x_ref"], atol=2e-3)
    np.testing.assert_allclose(us[-1], d["u_ref"], atol=2e-3)


def test_iosystem_loop_with_input_output_response_matches_manual_loop():
    d = aircraft()
    plant = control.ss(d["A"], d["B"], np.eye(5), 0, d["dt"])
    mpc = L.LinearMPC(plant, d["G"], d["E"], 8, "dare", u_min=d["u_min"], u_max=d["u_max"], x_ref=d["x_ref"],
                      u_ref=d["u_ref"])
    ctrl = mpc.to_iosystem(name="mpc")
    assert ctrl.dt == d["dt"] and ctrl.ninputs == 5 and ctrl.noutputs == 2
    closed = control.feedback(plant, ctrl, sign=1)
    T = np.arange(25) * d["dt"]
    resp = control.input_output_response(closed, T, U=np.zeros((2, len(T))), X0=d["x0"])
    mpc.reset()
    x = d["x0"].copy()
    xs = [x]
    for _ in range(len(T) - 1):
        x = d["A"] @ x + d["B"] @ mpc.control(x)
        xs.append(x)
    np.testing.assert_allclose(resp.states.T, np.array(xs), atol=1e-6)
    assert np.abs(resp.states[:, -1] - d["x_ref"]).max() < np.abs(d["x_ref"]).max()  # moving to the target


def test_linear_mpc_drives_linear_quadratic_env_as_controller():
    A = np.array([[1.1, 0.2], [0.0, 0.95]])
    B = np.array([[0.0], [0.1]])
    G, E = np.eye(2), np.eye(1)
    env = gym.make("mpc_bridge/LinearQuadratic-v0", A=A, B=B, G=G, E=E)
    mpc = L.LinearMPC((A, B), G, E, 10, "dare")
    assert isinstance(mpc, mpc_bridge.Controller)
    K, _, _ = control.dlqr(A, B, G, E)
    obs, _ = env.reset(seed=3)
    mpc.reset(seed=3)
    for _ in range(30):
        u = mpc.act(obs)
        np.testing.assert_allclose(u, -K @ obs, atol=1e-5)
        obs, reward, terminated, truncated, _ = env.step(u)
        assert not terminated
    assert np.linalg.norm(obs) < 0.2


def pendulum_step(x, u):
    """Gym Pendulum-v1 physics (g = 10, m = l = 1, dt = 0.05), no speed clip: a discrete CasADi-ready map."""
    g, dt = 10.0, 0.05
    thdot = x[1] + (3 * g / 2 * ca.sin(x[0]) + 3.0 * u[0]) * dt
    return ca.vertcat(x[0] + thdot * dt, thdot)


def test_successive_linearisation_agrees_with_nmpc_near_upright():
    G, E = np.diag([1.0, 0.1]), np.array([[0.001]])
    kw = dict(n=2, m=1, u_min=-2.0, u_max=2.0)
    sl = L.SuccessiveLinearizationMPC(pendulum_step, G, E, 15, "dare", iterations=3, **kw)
    nm = L.NonlinearMPC(pendulum_step, G, E, 15, "dare", **kw)
    F = sl.F
    for x0 in ([0.2, 0.0], [-0.1, 0.5]):
        a, b = sl.solve(x0), nm.solve(x0)
        np.testing.assert_allclose(a.u, b.u, atol=1e-4)
        assert a.cost == pytest.approx(b.cost, rel=1e-4)
        # the NMPC plan obeys the nonlinear model
        for k in range(15):
            np.testing.assert_allclose(np.array(F(b.x[k], b.u[k])).ravel(), b.x[k + 1], atol=1e-7)
    # closed loop on the true model: both stabilise upright
    for ctrl in (sl, nm):
        ctrl.reset()
        x = np.array([0.4, 0.0])
        for _ in range(100):
            x = np.array(F(x, ctrl.act(x))).ravel()
        assert np.abs(x).max() < 1e-3


def test_successive_linearisation_continuous_model_with_rk4():
    # continuous vector field of the pendulum, integrated by RK4 over dt: the Jacobians come from CasADi AD
    def xdot(x, u):
        return ca.vertcat(x[1], 15.0 * ca.sin(x[0]) + 3.0 * u[0])

    sl = L.SuccessiveLinearizationMPC(xdot, np.eye(2), np.eye(1), 10, "dare", n=2, m=1, dt=0.05, continuous=True,
                                      substeps=2, u_min=-2, u_max=2)
    A0, B0 = sl.mpc.A, sl.mpc.B
    Ad, Bd = L.discretize([[0, 1], [15.0, 0]], [[0], [3.0]], 0.05)
    np.testing.assert_allclose(A0, Ad, atol=1e-5)  # RK4 of a linear system ~ the exact ZOH map
    np.testing.assert_allclose(B0, Bd, atol=1e-5)
    assert sl.dt == 0.05
    x = np.array([0.3, 0.0])
    for _ in range(60):
        x = np.array(sl.F(x, sl.act(x))).ravel()
    assert np.abs(x).max() < 1e-3


def test_nonlinear_controllers_errors_and_protocol():
    kw = dict(n=2, m=1, u_min=-2.0, u_max=2.0)
    nm = L.NonlinearMPC(pendulum_step, np.eye(2), np.eye(1), 5, x_min=[0.5, -np.inf], **kw)
    sl = L.SuccessiveLinearizationMPC(pendulum_step, np.eye(2), np.eye(1), 5, x_min=[0.5, -np.inf], **kw)
    assert isinstance(nm, mpc_bridge.Controller) and isinstance(sl, mpc_bridge.Controller)
    # from theta = 0 at rest, theta_1 = (15 sin 0 + 3 u) dt^2 <= 0.015 < 0.5: infeasible at step 1
    with pytest.raises(L.InfeasibleError):
        nm.solve([0.0, 0.0])
    with pytest.raises(L.InfeasibleError) as info:
        sl.solve([0.0, 0.0])
    assert (info.value.bound, info.value.step, info.value.component) == ("x_min", 1, 0)
    with pytest.raises(ValueError, match="n and m"):
        L.NonlinearMPC(pendulum_step, np.eye(2), np.eye(1), 5)
    with pytest.raises(ValueError, match="f must be a casadi.Function or a callable"):
        L.SuccessiveLinearizationMPC("pendulum", np.eye(2), np.eye(1), 5, n=2, m=1)
    with pytest.raises(ValueError, match="f\\(x, u\\) must return 2 values"):
        L.NonlinearMPC(lambda x, u: x[0], np.eye(2), np.eye(1), 5, n=2, m=1)
    with pytest.raises(ValueError, match="dt is required"):
        L.NonlinearMPC(pendulum_step, np.eye(2), np.eye(1), 5, n=2, m=1, continuous=True)
    with pytest.raises(TypeError):
        L.NonlinearMPC(pendulum_step, np.eye(2), np.eye(1), 5, n=2, m=1, soft_states=True)  # unknown keyword


@pytest.mark.parametrize("solver", ["daqp", "casadi"])
def test_successive_linearisation_backends_agree(solver):
    G, E = np.diag([1.0, 0.1]), np.array([[0.01]])
    kw = dict(n=2, m=1, u_min=-2.0, u_max=2.0, x_min=[-0.5, -np.inf], x_max=[0.5, np.inf])
    ref = L.SuccessiveLinearizationMPC(pendulum_step, G, E, 15, "dare", **kw)
    other = L.SuccessiveLinearizationMPC(pendulum_step, G, E, 15, "dare", solver=solver, **kw)
    x = np.array([0.3, -0.2])
    for _ in range(5):  # along a closed loop: the LTV matrices change every step
        a, b = ref.solve(x), other.solve(x)
        np.testing.assert_allclose(b.u, a.u, atol=1e-4)
        x = np.array(ref.F(x, a.u[0])).ravel()
