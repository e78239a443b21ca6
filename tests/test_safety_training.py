"""Learning under the safety filter (issue 28 part 3): ``train_deep(..., safety=)`` and ``--safety-filter``.

Cheap by design (a few hundred steps of the quick DDPG on a double integrator): what is asserted is the plumbing
against independent truths (the env's own violation count, the filter's own answer for the recorded proposal, a
hand-computed discrete choice), not what the agent learns.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

import mpc_bridge  # noqa: F401  (registers the envs)
from learned_mpc.options import TrainOptions
from learned_mpc.training import EPISODE_COLUMNS, EVAL_COLUMNS, SAFETY_EPISODE_COLUMNS, SAFETY_EVAL_COLUMNS
from linear_mpc import SafetyFilter
from linear_mpc.safety import select_discrete
from mpc_bridge.action_filter import SafetyMonitor
from mpc_bridge.envs import from_control
from mpc_bridge.io import read_csv
from mpc_bridge.runs import TORCH, RunKilled, read_checkpoint
from studies.cli import main
from studies.safety import safety_monitor, train_with_safety_filter

DI = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), 0)
V_MAX = 0.3


def _env() -> str:
    # uniform inputs in [-1, 1] random-walk the speed past 0.3 within an episode of 50 steps
    return from_control(DI, id="test/SafeDoubleIntegrator-v0", G=np.eye(2), E=[[0.1]], u_min=-1, u_max=1,
                        x0_low=[-0.5, -0.1], x0_high=[0.5, 0.1], max_steps=50, dt=0.1, x_min=[-1, -V_MAX],
                        x_max=[1, V_MAX], horizon=10, replace=True)


def _options(out, env_id: str, **kw) -> TrainOptions:
    return TrainOptions(env_id=env_id, algo="ddpg", out=out, quick=True, steps=200, eval_every=100, eval_episodes=1,
                        seed=1, progress=False, overrides={"learning_starts": 100, **kw.pop("overrides", {})}, **kw)


class _Recording:
    """An action filter that records what it was proposed and what it returned."""

    def __init__(self, inner):
        self.inner, self.proposed, self.applied = inner, [], []

    def reset(self, seed=None):
        self.inner.reset(seed)

    def filter_action(self, obs, action):
        out = self.inner.filter_action(obs, action)
        self.proposed.append(np.array(action, dtype=float))
        self.applied.append(np.array(out.action, dtype=float))
        return out


def test_filtered_training_has_no_violations_where_the_unfiltered_one_has_them(tmp_path):
    env_id = _env()
    free = train_with_safety_filter(_options(tmp_path / "free", env_id), filtered=False)
    safe = train_with_safety_filter(_options(tmp_path / "safe", env_id))
    ep_free, ep_safe = read_csv(tmp_path / "free" / "episodes.csv"), read_csv(tmp_path / "safe" / "episodes.csv")
    assert tuple(ep_safe[0]) == EPISODE_COLUMNS + SAFETY_EPISODE_COLUMNS
    # the count is the env's own (info["violation"] of from_control): the unfiltered agent breaks the speed bound
    assert free["train_violations"] == sum(int(r["violations"]) for r in ep_free) > 0
    assert free["train_interventions"] == 0
    assert safe["train_violations"] == 0 and safe["train_interventions"] > 0 and safe["train_uncertified"] == 0
    ev = read_csv(tmp_path / "safe" / "eval.csv")
    assert tuple(ev[0]) == EVAL_COLUMNS + SAFETY_EVAL_COLUMNS
    assert all(int(r["eval_violations"]) == 0 for r in ev) and sum(int(r["eval_steps"]) for r in ev) == 3 * 50


def test_the_buffer_holds_the_applied_actions(tmp_path):
    env_id = _env()
    inner = safety_monitor(env_id)
    made = []

    def make():
        made.append(_Recording(inner.new_filter()))
        return made[-1]

    monitor = SafetyMonitor(make_filter=make, violation_fn=inner.violation_fn, identity=inner.identity)
    with pytest.raises(RunKilled):  # the first checkpoint (after two episodes, 100 steps) holds the buffer
        from learned_mpc.training import train_deep

        train_deep(_options(tmp_path / "r", env_id, overrides={"checkpoint_every": 100}), safety=monitor,
                   stop_after_checkpoints=1)
    rec = made[0]  # the training filter (the second one is the evaluation's)
    buf = read_checkpoint(tmp_path / "r" / "checkpoint.pt", TORCH)["state"]["buffer"]
    n = int(buf["size"])
    assert n == 100
    applied, proposed = np.array(rec.applied[:n]), np.array(rec.proposed[:n])
    assert np.array_equal(buf["actions"][:n].reshape(n, -1).astype(float), applied.astype(np.float32).astype(float))
    changed = np.any(applied != proposed, axis=1)
    assert 0 < changed.sum() < n  # some proposals were unsafe: the buffer has the filter's action, not the proposal


def test_discrete_selection_takes_the_nearest_safe_input_hand_computed():
    # x+ = x + u, |x| <= 1, |u| <= 1, N = 1, no terminal set: u is safe at x iff |x + u| <= 1 (less the margin)
    sf = SafetyFilter((np.array([[1.0]]), np.array([[1.0]])), 1, x_min=-1, x_max=1, u_min=-1, u_max=1,
                      terminal_set=None, solver="daqp")
    inputs = [[-1.0], [0.0], [1.0]]
    ok = select_discrete(sf, [-0.5], inputs, 2)  # x1 = 0.5: the proposal is safe, kept, not an intervention
    assert ok.index == 2 and ok.safe and not ok.intervened and ok.tried == (2,)
    c = select_discrete(sf, [0.5], inputs, 2)  # x1 = 1.5 unsafe; 0 (distance 1) is nearer than -1 (distance 4)
    assert c.index == 1 and c.safe and c.intervened and c.tried == (2, 1)
    assert c.filtered_u[0] == pytest.approx(0.5, abs=1e-5)  # the continuous filter's input: x1 = 1
    none = select_discrete(sf, [0.5], [[0.8], [1.0]], 1)  # x1 = 1.3, 1.5: none safe; 0.8 is nearest 0.5
    assert none.index == 0 and not none.safe and none.intervened
    assert (sf.steps, sf.interventions) == (3, 2)
    with pytest.raises(ValueError, match="proposal must be an action in 0 .. 2"):
        select_discrete(sf, [0.0], inputs, 3)


def test_safety_filter_refuses_an_env_without_a_plant_in_one_line(tmp_path, capsys):
    rc = main(["train", "--env", "Humanoid-v5", "--algo", "ddpg", "--quick", "--safety-filter", "--out",
               str(tmp_path / "h")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "Humanoid-v5" in err and "plant declaration" in err and "without --safety-filter" in err
