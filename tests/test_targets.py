"""learned_mpc.targets against hand-computed cases and an independent loop implementation of equ11/equ12."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from learned_mpc.targets import multistep_loss, multistep_targets


def t(x, dtype=torch.float64):
    return torch.tensor(x, dtype=dtype)


def test_n1_is_the_one_step_td_target():
    r, v = t([[1.0], [-2.0], [0.5]]), t([10.0, 3.0, -4.0])
    d = torch.tensor([[False], [True], [False]])
    y, valid = multistep_targets(r, v, 0.9, d)
    np.testing.assert_allclose(y[:, 0].numpy(), [1 + 0.9 * 10, -2.0, 0.5 + 0.9 * -4.0])
    assert valid.all()


def test_three_steps_by_hand():
    # y0 = 1 + .5*2 + .25*3 + .125*10 = 4, y1 = 2 + .5*3 + .25*10 = 6, y2 = 3 + .5*10 = 8
    y, valid = multistep_targets(t([[1.0, 2.0, 3.0]]), t([10.0]), 0.5)
    np.testing.assert_allclose(y.numpy(), [[4.0, 6.0, 8.0]])
    assert valid.all()


def test_termination_in_the_middle_stops_sums_and_masks_later_steps():
    # s_{k+2} terminal (j = 1): y1 = r1, y0 = r0 + g r1, step 2 invalid
    d = torch.tensor([[False, True, False]])
    y, valid = multistep_targets(t([[1.0, 2.0, 3.0]]), t([10.0]), 0.5, d)
    np.testing.assert_allclose(y[0, :2].numpy(), [2.0, 2.0])
    assert valid.tolist() == [[True, True, False]]


def test_real_termination_at_step0_stops_everything():
    d = torch.tensor([[True, False, False]])
    y, valid = multistep_targets(t([[1.0, 2.0, 3.0]]), t([10.0]), 0.5, d)
    assert float(y[0, 0]) == 1.0
    assert valid.tolist() == [[True, False, False]]


def test_truncation_bootstraps():
    # A time-limit truncation is passed as not terminated: the target keeps gamma * V.
    y, _ = multistep_targets(t([[1.0]]), t([10.0]), 0.9, torch.tensor([[False]]))
    assert float(y[0, 0]) == pytest.approx(10.0)


def test_no_gradient_through_targets():
    r = t([[1.0, 2.0]]).requires_grad_(True)
    v = t([3.0]).requires_grad_(True)
    y, _ = multistep_targets(r, v, 0.9)
    assert not y.requires_grad
    q = t([[0.0, 0.0]]).requires_grad_(True)
    loss = multistep_loss(q, y, torch.ones(1, 2, dtype=torch.bool), 0.9)
    loss.backward()
    assert r.grad is None and v.grad is None and q.grad is not None


def test_loss_by_hand_and_invalid_nan_ignored():
    q = t([[5.0, 6.0, 0.0], [1.0, 1.0, 1.0]])
    y = t([[4.0, 4.0, float("nan")], [1.0, 3.0, 0.0]])
    valid = torch.tensor([[True, True, False], [True, True, True]])
    # row 0: 1 + .5*4 = 3; row 1: 0 + .5*4 + .25*1 = 2.25; mean 2.625
    assert float(multistep_loss(q, y, valid, 0.5)) == pytest.approx(2.625)
    w = t([1.0, 0.0, 0.0])
    assert float(multistep_loss(q, y, valid, 0.5, weights=w)) == pytest.approx(0.5)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="rewards"):
        multistep_targets(t([1.0, 2.0]), t([1.0]), 0.9)
    with pytest.raises(ValueError, match="bootstrap"):
        multistep_targets(t([[1.0, 2.0]]), t([1.0, 2.0]), 0.9)
    with pytest.raises(ValueError, match="terminated"):
        multistep_targets(t([[1.0, 2.0]]), t([1.0]), 0.9, torch.zeros(1, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="gamma"):
        multistep_targets(t([[1.0]]), t([1.0]), 1.5)
    with pytest.raises(ValueError, match="same"):
        multistep_loss(t([[1.0, 2.0]]), t([[1.0]]), torch.ones(1, 1, dtype=torch.bool), 0.9)


def _naive(rewards, v, gamma, term):
    """equ12 written out literally: sums from n, stopped at the first termination at or after n."""
    B, N = rewards.shape
    y = np.zeros((B, N))
    valid = np.ones((B, N), bool)
    for b in range(B):
        for n in range(N):
            valid[b, n] = not term[b, :n].any()
            total, stopped = 0.0, False
            for i in range(n, N):
                total += gamma ** (i - n) * rewards[b, i]
                if term[b, i]:
                    stopped = True
                    break
            if not stopped:
                total += gamma ** (N - n) * v[b]
            y[b, n] = total
    return y, valid


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(1, 5), st.floats(0.0, 0.999), st.integers(0, 2**31 - 1))
def test_matches_a_literal_loop_of_equ12(B, N, gamma, seed):
    rng = np.random.default_rng(seed)
    r, v = rng.normal(size=(B, N)), rng.normal(size=B)
    d = rng.random((B, N)) < 0.3
    y, valid = multistep_targets(t(r), t(v), gamma, torch.from_numpy(d))
    y_ref, valid_ref = _naive(r, v, gamma, d)
    np.testing.assert_array_equal(valid.numpy(), valid_ref)
    np.testing.assert_allclose(y.numpy()[valid_ref], y_ref[valid_ref], rtol=1e-12, atol=1e-12)
    q = rng.normal(size=(B, N))
    ref = np.mean([sum(gamma**n * (q[b, n] - y_ref[b, n]) ** 2 for n in range(N) if valid_ref[b, n])
                   for b in range(B)])
    assert float(multistep_loss(t(q), y, valid, gamma)) == pytest.approx(ref, rel=1e-10, abs=1e-12)
