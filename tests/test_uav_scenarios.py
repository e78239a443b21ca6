"""The UAV scenario family, the fixed evaluation list and the obstacle-path predictor."""

import math

import numpy as np
import pytest

from mpc_bridge.envs.uav import UAVConfig, evaluation_scenarios, obstacle_state, paper_test_scenario
from mpc_bridge.envs.uav_scenarios import draw_scenario


def test_evaluation_list_is_seeded_and_prefix_stable():
    full = evaluation_scenarios(20, 0)
    assert evaluation_scenarios(5, 0) == full[:5]
    assert [s.label for s in full] == list(range(20))
    for k in (0, 7, 19):
        assert draw_scenario(np.random.default_rng([0, k]), UAVConfig(), label=k) == full[k]
    assert evaluation_scenarios(3, 1) != full[:3]
    assert len({s.kind for s in full}) == 3
    with pytest.raises(ValueError, match="n"):
        evaluation_scenarios(-1)
    with pytest.raises(ValueError, match="seed"):
        evaluation_scenarios(3, seed=1.5)


def _segment_param(p, a, b):
    """Fraction along the horizontal segment a->b of p's projection, and the distance from the line."""
    ab = np.asarray(b[:2]) - np.asarray(a[:2])
    ap = np.asarray(p[:2]) - np.asarray(a[:2])
    f = ap @ ab / (ab @ ab)
    return f, abs(ab[0] * ap[1] - ab[1] * ap[0]) / np.linalg.norm(ab)


@pytest.mark.parametrize("preset", ["3m", "10m"])
def test_training_family(preset):
    c = UAVConfig(preset=preset)
    s = c.length_scale
    rng = np.random.default_rng(11)
    scns = [draw_scenario(rng, c) for _ in range(600)]
    kinds = [x.kind for x in scns]
    for kind in ("circle", "crossing", "static"):
        assert 0.27 < kinds.count(kind) / len(kinds) < 0.39, kind
    keep_out = c.obstacle_radius + c.uav_radius + c.threat_distance
    for x in scns:
        start = np.asarray(x.start)
        assert np.all(np.abs(start - c.start) <= 0.1 * s + 1e-12)
        pos0, _ = obstacle_state(x, 0.0)
        assert np.linalg.norm(pos0[:2] - start[:2]) >= keep_out
        ts = np.linspace(0, 60, 301)
        _, vel = obstacle_state(x, ts)
        assert np.all(np.linalg.norm(vel, axis=1) <= c.max_obstacle_speed + 1e-12)
        if x.kind == "circle":
            assert 0.3 * s <= x.radius <= 0.8 * s and 0.25 <= abs(x.omega) <= 0.6
            mid = 0.5 * (start[:2] + np.asarray(c.goal[:2]))
            assert np.all(np.abs(np.asarray(x.centre) - mid) <= 0.3 * s + 1e-12)
        elif x.kind == "crossing":
            # it really crosses the corridor: at t0 it is on the middle half of the start-goal segment
            p, _ = obstacle_state(x, x.t0)
            f, off = _segment_param(p, start, c.goal)
            assert 0.25 <= f <= 0.75 and off < 1e-9
            speed = math.hypot(*x.velocity)
            assert 0.08 * s <= speed <= 0.3 * s + 1e-12
            ab = np.asarray(c.goal[:2]) - start[:2]
            ang = math.degrees(math.acos(np.asarray(x.velocity) @ ab / (speed * np.linalg.norm(ab))))
            assert 45 - 1e-9 <= ang <= 135 + 1e-9
            assert abs(x.t0 - f * np.linalg.norm(ab) / c.v0) <= 3 + 1e-9
        else:
            f, off = _segment_param(x.centre, start, c.goal)
            assert 0.25 <= f <= 0.75 and off <= 0.25 * s + 1e-12


def test_obstacle_state_matches_the_paper_test_obstacle():
    scn = paper_test_scenario()
    t = np.array([0.0, 1.3, 7.9])
    pos, vel = obstacle_state(scn, t)
    np.testing.assert_allclose(pos, np.stack([0.6 * np.cos(0.5 * t), 0.6 * np.sin(0.5 * t), 0.8 + 0 * t], 1))
    np.testing.assert_allclose(vel, np.stack([-0.3 * np.sin(0.5 * t), 0.3 * np.cos(0.5 * t), 0 * t], 1))
    # the velocity is the derivative of the position
    for x in evaluation_scenarios(6):
        p1, v1 = obstacle_state(x, 2.0)
        p2, _ = obstacle_state(x, 2.0 + 1e-6)
        np.testing.assert_allclose((p2 - p1) / 1e-6, v1, atol=1e-6)
