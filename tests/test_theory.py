"""The horizon bound of SPEC section 7: hand-checked values, monotonicity of equ15, interior minimum of C'."""

import numpy as np
import pytest

from mpc_bridge import theory


def test_hand_values():
    # g = 0.5, e_pi = 1, e_m = 0, r_max = 1, N = 1: 2 [0.25/0.25 + (0.5 + 2 + 2)/0.5] = 2 (1 + 9) = 20
    assert theory.mbpo_bound(1, 0.5, 1.0, 0.0) == pytest.approx(20.0)
    # with e_m = 1, r_max = 2, N = 2: 4 [0.125/0.25 + ((0.25 + 2) + 2 (1 + 2))/0.5] = 4 (0.5 + 16.5) = 68
    assert theory.mbpo_bound(2, 0.5, 1.0, 1.0, r_max=2.0) == pytest.approx(68.0)
    # C'(N=2), g = 0.5, e_pi = 1, e_m' = 0.1: 2 [0.5 + 0.25/0.5 + 0.2/0.5] = 2 (0.5 + 0.5 + 0.4) = 2.8
    assert theory.mbpo_bound_prime(2, 0.5, 1.0, 0.1) == pytest.approx(2.8)
    # equ16, g = 0.5, e_pi = 1, N = 1: 0.25/0.25 + (0.5 + 4)/0.5 = 10 (= C(1)/2 with e_m = 0)
    assert theory.equ16_objective(1, 0.5, 1.0) == pytest.approx(10.0)
    assert theory.eps_m_prime(0.1, 0.2, 3.0) == pytest.approx(0.7)


@pytest.mark.parametrize("gamma", [0.01, 0.3, 0.6, 0.9, 0.99, 0.999])
@pytest.mark.parametrize("ratio", [0.0, 0.01, 1.0, 10.0])
def test_equ15_increases_for_every_N_at_least_1(gamma, ratio):
    N = np.arange(1, 200)
    c = theory.mbpo_bound(N, gamma, 1.0, ratio)
    assert np.all(np.diff(c) > 0)
    d = theory.mbpo_bound_derivative(N.astype(float), gamma, 1.0, ratio)
    assert np.all(d > 0)
    # the derivative argument: d / (2 r_max e_pi / (1-g)^2) = g^N ln g + (1-g)(2 + e_m/e_pi)
    np.testing.assert_allclose(d * (1 - gamma) ** 2 / 2, gamma**N * np.log(gamma) + (1 - gamma) * (2 + ratio))
    assert theory.argmin_horizon("C", gamma, 1.0, ratio) == 1
    assert theory.argmin_horizon("equ16", gamma, 1.0, ratio) == 1


def test_derivatives_match_finite_differences():
    n = np.linspace(0.5, 10, 20)
    h = 1e-6
    fd = (theory.mbpo_bound(n + h, 0.9, 0.3, 0.05) - theory.mbpo_bound(n - h, 0.9, 0.3, 0.05)) / (2 * h)
    np.testing.assert_allclose(theory.mbpo_bound_derivative(n, 0.9, 0.3, 0.05), fd, rtol=1e-6)
    fd = (theory.mbpo_bound_prime(n + h, 0.9, 0.3, 0.05) - theory.mbpo_bound_prime(n - h, 0.9, 0.3, 0.05)) / (2 * h)
    np.testing.assert_allclose(theory.mbpo_bound_prime_derivative(n, 0.9, 0.3, 0.05), fd, rtol=1e-6)


@pytest.mark.parametrize(("gamma", "eps_pi", "eps_mp"), [(0.9, 1.0, 0.8), (0.99, 0.5, 0.004), (0.95, 0.2, 0.05)])
def test_c_prime_has_interior_minimum(gamma, eps_pi, eps_mp):
    nc = theory.interior_minimum(gamma, eps_pi, eps_mp)
    assert nc > 1
    # stationary: g^Nc = e_m' (1 - g) / (e_pi (-ln g)) and dC'/dN = 0 there
    assert gamma**nc == pytest.approx(eps_mp * (1 - gamma) / (eps_pi * -np.log(gamma)))
    assert theory.mbpo_bound_prime_derivative(nc, gamma, eps_pi, eps_mp) == pytest.approx(0.0, abs=1e-9)
    best = theory.argmin_horizon("C_prime", gamma, eps_pi, eps_mp, n_max=500)
    assert best in (int(np.floor(nc)), int(np.ceil(nc)))
    assert best > 1
    ns = np.arange(1, 500)
    c = theory.mbpo_bound_prime(ns, gamma, eps_pi, eps_mp)
    assert c[best - 1] < c[0] and c[best - 1] < c[-1]


def test_paper_like_numbers_give_n_star_2_or_3_under_c_prime_only():
    # g = 0.9 and e_m' / e_pi ~ 0.8 put the minimum of C' at N = 2 or 3, while equ15 still says N = 1
    assert theory.argmin_horizon("C_prime", 0.9, 1.0, 0.8) in (2, 3)
    assert theory.argmin_horizon("C", 0.9, 1.0, 0.8) == 1


def test_proxies():
    pred = np.array([[1.0, 2.0], [0.0, 0.0]])
    true = np.array([[1.0, 0.0], [0.0, 1.0]])
    # normalised errors: |(0, 2)/(1, 2)| = 1 and |(0, -1)/(1, 2)| = 0.5 -> mean 0.75
    assert theory.model_error_proxy(pred, true, [1.0, 2.0]) == pytest.approx(0.75)
    assert theory.policy_shift_proxy([[1.0], [-1.0]], [[0.0], [0.0]], 4.0) == pytest.approx(0.25)
    slope, intercept = theory.fit_model_error_slope([0.0, 0.1, 0.2], [0.05, 0.25, 0.45])
    assert slope == pytest.approx(2.0) and intercept == pytest.approx(0.05)


def test_bad_input():
    with pytest.raises(ValueError, match="gamma must be in"):
        theory.mbpo_bound(1, 1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="eps_pi"):
        theory.mbpo_bound(1, 0.9, -1.0, 0.0)
    with pytest.raises(ValueError, match="N must be non-negative"):
        theory.mbpo_bound(-1, 0.9, 1.0, 0.0)
    with pytest.raises(ValueError, match="bound must be one of"):
        theory.argmin_horizon("D", 0.9, 1.0, 0.0)
    with pytest.raises(ValueError, match="state_scale"):
        theory.model_error_proxy(np.zeros((2, 2)), np.zeros((2, 2)), 0.0)
    with pytest.raises(ValueError, match="not all be equal"):
        theory.fit_model_error_slope([1.0, 1.0], [0.0, 1.0])
