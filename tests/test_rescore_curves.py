"""The re-scoring front-end of legacy curve logs: hand-known first holds, development seeds refused."""

import importlib.util
from pathlib import Path

import pytest

import mpc_bridge  # noqa: F401  (registers the envs the registry reads thresholds of)

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "rescore_curves.py"
_spec = importlib.util.spec_from_file_location("rescore_curves", _PATH)
rescore_curves = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rescore_curves)


def _line(label, seed, returns):
    return {"label": label, "env": "CartPole-v1", "seed": seed, "curve": [[1000 * i, r] for i, r in enumerate(returns)]}


def test_first_hold_and_reach_as_hand_computed():
    lines = [_line("a", 100 + k, [10, 500, 100, 480, 490, 495]) for k in range(3)]  # reach 1000, hold 3000 (3 evals)
    lines += [_line("b", 100 + k, [10, 20, 30, 40, 50, 60]) for k in range(3)]  # never
    text = rescore_curves.rescore(lines, {"CartPole-v1": "a"})
    row_a = next(r for r in text.splitlines() if r.startswith("| a |"))
    row_b = next(r for r in text.splitlines() if r.startswith("| b |"))
    assert "| 3000 [3000, 3000] | 1000 [1000, 1000] |" in row_a
    assert "never (3/3 never)" in row_b and "0.00 [0.00, 0.00] disagrees" in row_b


def test_development_seeds_are_refused_unless_asked():
    lines = [_line("a", 7, [500, 500])]
    with pytest.raises(ValueError, match="development seeds"):
        rescore_curves.rescore(lines, {})
    assert "DEVELOPMENT SEEDS" in rescore_curves.rescore(lines, {}, development=True)
