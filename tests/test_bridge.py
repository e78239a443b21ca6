"""The cost <-> reward bridge against hand-computed values."""

import numpy as np
import pytest
import torch

from mpc_bridge.bridge import (
    cost_from_reward,
    quadratic_form,
    reward_from_cost,
    stage_cost,
    terminal_cost_from_value,
    terminal_value_from_P,
)

G = np.array([[2.0, 0.5], [0.5, 1.0]])
E = np.array([[0.1]])


def test_reward_from_cost_hand_values():
    r = reward_from_cost(G, E)
    s = np.array([1.0, 2.0])
    a = np.array([3.0])
    # s'Gs = 2 + 2*0.5*2 + 4 = 8 ; a'Ea = 0.9
    assert r(s, a) == pytest.approx(-8.9)
    assert stage_cost(G, E)(s, a) == pytest.approx(8.9)
    batch = r(np.array([[1.0, 2.0], [0.0, 1.0]]), np.array([[3.0], [0.0]]))
    np.testing.assert_allclose(batch, [-8.9, -1.0])


def test_terminal_value_and_round_trip():
    P = np.array([[3.0, 0.0], [0.0, 0.5]])
    v = terminal_value_from_P(P)
    assert v(np.array([1.0, 2.0])) == pytest.approx(-5.0)
    assert terminal_cost_from_value(v)(np.array([1.0, 2.0])) == pytest.approx(5.0)
    c = cost_from_reward(reward_from_cost(G, E))
    assert c(np.array([1.0, 2.0]), np.array([3.0])) == pytest.approx(8.9)


def test_torch_inputs():
    r = reward_from_cost(G, E)
    s = torch.tensor([[1.0, 2.0], [0.0, 1.0]], dtype=torch.float32)
    a = torch.tensor([[3.0], [0.0]], dtype=torch.float32)
    out = r(s, a)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32
    np.testing.assert_allclose(out.numpy(), [-8.9, -1.0], rtol=1e-6)
    assert quadratic_form(G, torch.ones(3, 2, dtype=torch.float64)).shape == (3,)


def test_bad_input():
    with pytest.raises(ValueError, match="E must be positive definite"):
        reward_from_cost(G, np.zeros((1, 1)))
    with pytest.raises(ValueError, match="G must be symmetric"):
        reward_from_cost(np.array([[1.0, 1.0], [0.0, 1.0]]), E)
    with pytest.raises(ValueError, match="P must be positive semidefinite"):
        terminal_value_from_P(-np.eye(2))
    with pytest.raises(ValueError, match="last dimension 2"):
        quadratic_form(G, np.ones(3))
    with pytest.raises(ValueError, match="callable"):
        cost_from_reward(3.0)
