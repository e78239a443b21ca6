"""ReplayBuffer: termination vs truncation, ring overwrite, held-out split, seeded sampling, state round trip."""

import numpy as np
import pytest

from learned_mpc.buffer import ReplayBuffer


def _fill(buf, n, start=0):
    for i in range(start, start + n):
        buf.add([i, -i], [0.5 * i], float(i), [i + 1, -i - 1], terminated=(i % 7 == 0), truncated=(i % 5 == 0))


def test_termination_and_truncation_are_kept_apart():
    buf = ReplayBuffer(100, 2, 1, False, validation_fraction=0.0)
    _fill(buf, 40)
    b = buf.gather(np.arange(40))
    ids = b["rewards"].numpy().astype(int)
    np.testing.assert_array_equal(b["terminated"].numpy(), ids % 7 == 0)
    np.testing.assert_array_equal(b["truncated"].numpy(), ids % 5 == 0)
    np.testing.assert_allclose(b["next_obs"].numpy()[:, 0], ids + 1)


def test_ring_overwrites_the_oldest():
    buf = ReplayBuffer(20, 2, 1, False, validation_fraction=0.0)
    _fill(buf, 35)
    assert len(buf) == 20
    assert sorted(buf.rewards.astype(int).tolist()) == list(range(15, 35))


def test_validation_split_is_held_out_and_disjoint():
    buf = ReplayBuffer(1000, 2, 1, False, validation_fraction=0.1)
    _fill(buf, 555)
    n_train, n_val = buf.split_sizes()
    assert (n_train, n_val) == (555 - 55, 55)
    train = set(buf.sample_indices(20000, "train").tolist())
    val = set(buf.sample_indices(5000, "validation").tolist())
    assert not train & val
    assert train | val == set(range(555))
    assert all(i % 10 == 9 for i in val)


def test_same_seed_same_samples_and_state_round_trip():
    a = ReplayBuffer(50, 2, 1, False, seed=3)
    b = ReplayBuffer(50, 2, 1, False, seed=3)
    _fill(a, 30)
    _fill(b, 30)
    np.testing.assert_array_equal(a.sample_indices(10), b.sample_indices(10))
    c = ReplayBuffer(50, 2, 1, False, seed=99)
    c.load_state_dict(a.state_dict())
    _fill(a, 30, start=30)
    _fill(c, 30, start=30)
    np.testing.assert_array_equal(a.sample_indices(64, "train"), c.sample_indices(64, "train"))
    np.testing.assert_array_equal(a.obs, c.obs)


def test_discrete_actions_are_integers():
    buf = ReplayBuffer(10, 4, 0, True, validation_fraction=0.0)
    buf.add(np.zeros(4), 1, 1.0, np.ones(4), False, False)
    assert buf.gather([0])["actions"].dtype.is_floating_point is False


def test_bad_arguments():
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, 2, 1, False)
    with pytest.raises(ValueError, match="validation_fraction"):
        ReplayBuffer(100, 2, 1, False, validation_fraction=0.7)
    buf = ReplayBuffer(100, 2, 1, False)
    with pytest.raises(ValueError, match="split"):
        buf.sample_indices(4, "bogus")
    with pytest.raises(ValueError, match="cannot sample"):
        buf.sample_indices(4)
