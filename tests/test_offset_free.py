"""Offset-free tracking (OffsetFreeMPC): zero steady-state error under constant mismatch and disturbances.

Independent truths: the plant's own equilibrium (the input that holds it at the set-point, e.g. ``u = -w`` against
a constant force ``w``), a plain LinearMPC that keeps a measurable offset on the same plant, and the steady-state
Kalman gain from scipy's DARE next to the one python-control's ``dlqe`` gives.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import linear_mpc as L
import mpc_bridge
from linear_mpc.examples import cartpole
from mpc_bridge.dynamics import cartpole as cartpole_dynamics

DT = 0.1
A2 = np.array([[1.0, DT], [0.0, 1.0]])
B2 = np.array([[DT * DT / 2], [DT]])
G2, E2 = np.diag([10.0, 1.0]), np.array([[0.1]])
POSITION = [[1.0, 0.0]]


def run(ctrl, plant, x0, steps):
    x = np.asarray(x0, dtype=float)
    us = []
    for _ in range(steps):
        u = ctrl.act(x)
        us.append(u)
        x = plant(x, u)
    return x, np.array(us)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_double_integrator_with_scaled_input_and_constant_force_tracks_without_offset(solver):
    w = 0.3  # constant input disturbance; the actuator delivers 70% of the commanded force

    def plant(x, u):
        return A2 @ x + 0.7 * B2 @ (u + w)

    kw = dict(u_min=-2.0, u_max=2.0, solver=solver)
    plain = L.LinearMPC((A2, B2), G2, E2, 20, "dare", x_ref=[1.0, 0.0], **kw)
    x_plain, _ = run(plain, plant, [0.0, 0.0], 300)
    assert abs(x_plain[0] - 1.0) > 1e-2 and abs(x_plain[1]) < 1e-9  # settled, with an offset

    of = L.OffsetFreeMPC(L.LinearMPC((A2, B2), G2, E2, 20, "dare", **kw), setpoint=1.0, tracked=POSITION)
    x, us = run(of, plant, [0.0, 0.0], 300)
    assert abs(x[0] - 1.0) < 1e-6 and abs(x[1]) < 1e-6
    assert us[-1, 0] == pytest.approx(-w, abs=1e-6)  # the plant's equilibrium input at rest
    assert of.d_hat[0] == pytest.approx(w, abs=1e-6)  # B (u + d) = 0 in the nominal model at rest
    assert np.abs(us).max() <= 2.0 + 1e-6 and us.max() > 2.0 - 1e-6  # saturated on the way (to the QP tolerance)
    of.setpoint = [-0.5]  # a new set-point, reached without offset too
    x, _ = run(of, plant, x, 300)
    assert abs(x[0] + 0.5) < 1e-6


def test_cartpole_linearisation_with_scaled_input_and_constant_force_tracks_the_cart_position():
    cp = cartpole()
    A, B = cp["A"], cp["B"]

    def plant(x, u):  # the actuator delivers 80% of the force; a constant 1 N push
        return A @ x + 0.8 * B @ u + B @ [1.0]

    kw = dict(x_min=cp["x_min"], x_max=cp["x_max"], u_min=cp["u_min"], u_max=cp["u_max"], solver="daqp")
    r = 0.5
    plain = L.LinearMPC((A, B), cp["G"], cp["E"], 30, "dare", x_ref=[r, 0, 0, 0], **kw)
    x_plain, _ = run(plain, plant, cp["x0"], 800)
    assert abs(x_plain[0] - r) > 0.1 and np.abs(x_plain[1:]).max() < 1e-6
    of = L.OffsetFreeMPC(L.LinearMPC((A, B), cp["G"], cp["E"], 30, "dare", **kw), setpoint=r,
                         tracked=[[1.0, 0.0, 0.0, 0.0]])
    x, us = run(of, plant, cp["x0"], 800)
    assert abs(x[0] - r) < 1e-6 and np.abs(x[1:]).max() < 1e-6
    assert us[-1, 0] == pytest.approx(-1.0 / 0.8, abs=1e-6)  # 0.8 u + 1 = 0 at rest
    x_s, u_s = of.target
    np.testing.assert_allclose(x_s, [r, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(u_s, -of.d_hat, atol=1e-12)


def test_gym_cartpole_physics_with_a_heavier_pole_and_a_constant_push():
    # the nonlinear env step (Euler, pole mass x2) against the ZOH linearisation of the nominal model
    cp = cartpole()
    params = dict(cartpole_dynamics.PARAMS, masspole=2 * cartpole_dynamics.MASS_POLE)

    def plant(x, u):
        return np.asarray(cartpole_dynamics.step(x, u + 1.0, params=params), dtype=float)

    kw = dict(x_min=cp["x_min"], x_max=cp["x_max"], u_min=cp["u_min"], u_max=cp["u_max"], solver="daqp")
    plain = L.LinearMPC((cp["A"], cp["B"]), cp["G"], cp["E"], 30, "dare", x_ref=[0.5, 0, 0, 0], **kw)
    assert abs(run(plain, plant, cp["x0"], 800)[0][0] - 0.5) > 0.05
    of = L.OffsetFreeMPC(L.LinearMPC((cp["A"], cp["B"]), cp["G"], cp["E"], 30, "dare", **kw), setpoint=0.5,
                         tracked=[[1.0, 0.0, 0.0, 0.0]])
    x, us = run(of, plant, cp["x0"], 800)
    assert abs(x[0] - 0.5) < 1e-6 and np.abs(x[1:]).max() < 1e-6
    assert us[-1, 0] == pytest.approx(-1.0, abs=1e-6)  # at rest upright the force must cancel the push


def test_stable_plant_with_gain_mismatch_and_sensor_bias_output_disturbance():
    A, B = np.array([[0.9]]), np.array([[0.1]])

    def plant(x, u):  # true gain 1.5x the model's
        return 0.9 * x + 0.15 * u

    def sensor(x):
        return x + 0.2  # a constant sensor bias

    r = 1.0
    u_s = r * (1 - 0.9) / 0.1  # the model's equilibrium input for x = r
    plain = L.LinearMPC((A, B), np.eye(1), 0.1 * np.eye(1), 15, "dare", x_ref=[r], u_ref=[u_s], solver="daqp")
    of = L.OffsetFreeMPC(L.LinearMPC((A, B), np.eye(1), 0.1 * np.eye(1), 15, "dare", solver="daqp"),
                         setpoint=r, disturbance="output")
    for ctrl, offset in ((plain, True), (of, False)):
        x = np.zeros(1)
        for _ in range(200):
            x = plant(x, ctrl.act(sensor(x)))
        err = abs(sensor(x)[0] - r)
        assert (err > 1e-2) if offset else (err < 1e-6), (ctrl, err)
    # the true plant's equilibrium at y = r: x = r - 0.2, u = (1 - 0.9) x / 0.15
    assert of.mpc.last_plan[0, 0] == pytest.approx((1 - 0.9) * (r - 0.2) / 0.15, abs=1e-6)


def test_kalman_gain_is_python_controls_dlqe_and_the_steady_state_filter():
    of = L.OffsetFreeMPC(L.LinearMPC((A2, B2), G2, E2, 10, "dare"), tracked=POSITION,
                         process_noise=(1e-3, 1e-1), measurement_noise=1e-2)
    Aa, Ca = of._Aa, of._Ca
    Q, R = np.diag([1e-3, 1e-3, 1e-1]), 1e-2 * np.eye(2)
    P = scipy.linalg.solve_discrete_are(Aa.T, Ca.T, Q, R)  # a-priori covariance, a second Riccati solver
    np.testing.assert_allclose(of.M, P @ Ca.T @ np.linalg.inv(Ca @ P @ Ca.T + R), atol=1e-8)
    np.testing.assert_allclose(of.L, Aa @ of.M, atol=1e-8)  # dlqe's predictor gain = A times the filter gain
    assert np.abs(np.linalg.eigvals(Aa - of.L @ Ca)).max() < 1


def test_targets_closed_form():
    of = L.OffsetFreeMPC(L.LinearMPC((A2, B2), G2, E2, 10, "dare"), setpoint=[0.7], tracked=POSITION)
    x_s, u_s = of.targets([0.25])
    np.testing.assert_allclose(x_s, [0.7, 0.0], atol=1e-12)
    np.testing.assert_allclose(u_s, [-0.25], atol=1e-12)
    x_s, _ = of.targets([0.0], setpoint=[-1.0])
    np.testing.assert_allclose(x_s, [-1.0, 0.0], atol=1e-12)


def test_protocol_determinism_and_errors():
    mpc = L.LinearMPC((A2, B2), G2, E2, 10, "dare", u_min=-1, u_max=1, solver="daqp")
    of = L.OffsetFreeMPC(mpc, setpoint=1.0, tracked=POSITION)
    assert isinstance(of, mpc_bridge.Controller)

    def plant(x, u):
        return A2 @ x + B2 @ (u + 0.1)

    first = run(of, plant, [0.0, 0.0], 20)[1]
    of.reset(seed=3)
    assert of.x_hat is None and of.mpc.last_plan is None
    np.testing.assert_array_equal(run(of, plant, [0.0, 0.0], 20)[1], first)
    with pytest.raises(ValueError, match="not detectable"):
        L.OffsetFreeMPC(mpc, tracked=POSITION, disturbance="output")  # integrator: x and an output bias alias
    with pytest.raises(ValueError, match="tracked is required"):
        L.OffsetFreeMPC(mpc)
    with pytest.raises(ValueError, match="at most min"):
        L.OffsetFreeMPC(mpc, tracked=np.eye(2))
    with pytest.raises(ValueError, match="disturbance must be one of"):
        L.OffsetFreeMPC(mpc, tracked=POSITION, disturbance="state")
    with pytest.raises(ValueError, match="setpoint"):
        of.setpoint = [1.0, 2.0]
    with pytest.raises(ValueError, match="obs"):
        of.act([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="measurement_noise"):
        L.OffsetFreeMPC(mpc, tracked=POSITION, measurement_noise=0.0)
    with pytest.raises(TypeError):
        L.OffsetFreeMPC(mpc, tracked=POSITION, observer_gain=1.0)
    with pytest.raises(TypeError):
        L.OffsetFreeMPC((A2, B2), tracked=POSITION)
    invariant = L.LinearMPC((A2, B2), G2, E2, 10, "dare", u_min=-1, u_max=1, x_min=[-5, -5], x_max=[5, 5],
                            terminal_set="invariant")
    with pytest.raises(ValueError, match="terminal_set='invariant'"):
        L.OffsetFreeMPC(invariant, tracked=POSITION)


def test_equality_terminal_constraint_follows_the_target():
    def plant(x, u):
        return A2 @ x + 0.7 * B2 @ (u + 0.3)

    mpc = L.LinearMPC((A2, B2), G2, E2, 20, "dare", u_min=-2, u_max=2, solver="daqp", terminal_set="equality")
    of = L.OffsetFreeMPC(mpc, setpoint=[1.0], tracked=POSITION)
    x, _ = run(of, plant, [0.0, 0.0], 300)
    assert abs(x[0] - 1.0) < 1e-6
    np.testing.assert_allclose(mpc.solve(of.x_hat, x_ref=of.target[0], u_ref=of.target[1],
                                         dynamics=(A2, B2, B2 @ of.d_hat)).x[-1], of.target[0], atol=1e-9)
