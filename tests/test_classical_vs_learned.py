"""The classical-vs-learned study: its pieces against truths, and the --quick preset end to end."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest

import studies.classical_vs_learned as cvl
from mpc_bridge.dynamics import pendulum
from mpc_bridge.envs import env_spec, make_env
from mpc_bridge.runs import TORCH, RunKilled, read_checkpoint

SPEC11 = ("study", "env", "method", "mismatch", "samples_used", "seed", "return", "success", "violations",
          "compute_ms_median", "compute_ms_p95")


def test_identifier_data_are_the_learners_first_transitions(tmp_path):
    """Up to learning_starts the identifiers see exactly what the training loop put in its replay buffer."""
    from learned_mpc.run import TrainOptions, train

    opts = TrainOptions(env_id="CartPole-v1", algo="dqn", out=tmp_path / "run", steps=2000, seed=123, quick=True,
                        progress=False, overrides={"checkpoint_every": 300})
    with pytest.raises(RunKilled):
        train(opts, stop_after_checkpoints=1)
    buf = read_checkpoint(tmp_path / "run" / "checkpoint.pt", TORCH)["state"]["buffer"]
    n = int(buf["size"])
    assert 300 <= n < 1000  # all of it before learning starts
    X, U, Xn = cvl.learner_transitions("CartPole-v1", n, 123)
    assert np.array_equal(X, buf["obs"][:n].astype(float))
    assert np.array_equal(Xn, buf["next_obs"][:n].astype(float))
    assert np.array_equal(U[:, 0], 20.0 * buf["actions"][:n] - 10.0)  # action 1 = +10 N, 0 = -10 N


def test_process_noise_perturbs_only_velocities_and_is_seeded():
    def one_step(noise):
        env = cvl.make_setting_env("CartPole-v1", noise=noise)
        env.reset(seed=3)
        obs = env.step(1)[0]
        env.close()
        return obs

    clean, noisy, again = one_step(0.0), one_step(0.5), one_step(0.5)
    assert np.array_equal(noisy, again)
    assert np.array_equal(noisy[[0, 2]], clean[[0, 2]])  # positions untouched this step
    assert np.all(np.abs(noisy[[1, 3]] - clean[[1, 3]]) > 1e-6)
    with pytest.raises(ValueError, match="process noise"):
        cvl.ProcessNoise(make_env("mpc_bridge/UAVObstacle-v0"), 0.1)


def test_setting_env_ids_build_the_scaled_env_with_the_base_spec():
    new = cvl.setting_env_id("CartPole-v1")
    env = gym.make(new, base_id="CartPole-v1", factors={"length": 4.0}, noise=0.0)
    assert env.unwrapped.length == pytest.approx(2.0) and env.unwrapped.polemass_length == pytest.approx(0.2)
    assert env_spec(new).family == "cartpole" and env_spec(new).threshold == 475.0
    env.close()
    kind, opts = cvl.train_options("CartPole-v1", "dqn", 1000, 100, cvl.Setting("length x4", {"length": 4.0}))
    assert kind == "train-in-setting" and opts["env_id"] == new
    assert opts["overrides"]["env_kwargs"] == {"base_id": "CartPole-v1", "factors": {"length": 4.0}, "noise": 0.0}
    kind, opts = cvl.train_options("Pendulum-v1", "ddpg-mpc", 20_000, 100, cvl.Setting("nominal"))
    # the sample-efficiency study's Pendulum run: the run store shares it
    from studies.sample_efficiency import build as se_build
    from studies.spec import RunSpec
    from studies.store import RunStore

    store = RunStore(".")
    shared = {store.entry(s).identity for s in se_build(False, 1)}
    assert kind == "train" and store.entry(RunSpec(kind, opts)).identity in shared


def test_sindy_pendulum_model_in_observation_coordinates_is_the_true_step():
    """The swing-up NMPC's model: SINDy on (theta, theta_dot) composed into z = (cos, sin, theta_dot)."""
    import casadi as ca
    import gymnasium as gym

    from linear_mpc.identification import fit_sindy

    X, U, Xn = cvl.learner_transitions("Pendulum-v1", 1000, 100)
    F = fit_sindy(X, U, Xn, angles=pendulum.PLANT.periodic).casadi_function()
    ctrl, _ = cvl.identified_controller("Pendulum-v1", "NMPC (SINDy id.)", (X, U, Xn), gym.make("Pendulum-v1"))
    z, u = ca.SX.sym("z", 3), ca.SX.sym("u", 1)
    fz = ca.Function("fz", [z, u], [ctrl.candidates[0].F(z, u)])
    rng = np.random.default_rng(0)
    for _ in range(20):
        th, w, a = rng.uniform(-np.pi, np.pi), rng.uniform(-6, 6), rng.uniform(-2, 2)
        z0 = np.array([np.cos(th), np.sin(th), w])
        ours = np.asarray(fz(z0, [a])).ravel()
        x1 = np.asarray(F([th, w], [a])).ravel()  # the composition is exact
        assert np.abs(ours - [np.cos(x1[0]), np.sin(x1[0]), x1[1]]).max() < 1e-12
        truth = np.asarray(pendulum.step_obs(z0, np.array([a]), clip=False), dtype=float).ravel()
        assert np.abs(ours - truth).max() < 1e-2  # identified from data with the speed clip: ~1% of a step's change


def test_job_options_are_validated():
    from studies.jobs import canonical_options

    base = {"env_id": "CartPole-v1", "controller": "LinearMPC (true lin.)"}
    assert canonical_options("evaluate-controller-mismatch", base)["factors"] == {}
    with pytest.raises(ValueError, match="unknown field"):
        canonical_options("evaluate-controller-mismatch", {**base, "horizon": 3})
    with pytest.raises(ValueError, match="controller of CartPole-v1"):
        canonical_options("evaluate-controller-mismatch", {**base, "controller": "NMPC"})
    with pytest.raises(ValueError, match="method of Pendulum-v1"):
        canonical_options("identify-and-evaluate", {"env_id": "Pendulum-v1", "method": "SINDy", "samples": 10})
    with pytest.raises(ValueError, match="noise"):
        canonical_options("evaluate-controller-mismatch", {**base, "noise": -1.0})


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    from studies.runner import run_study

    out = tmp_path_factory.mktemp("cvl")
    folder = run_study("classical-vs-learned", out=out, quick=True, workers=1, log=lambda line: None)
    with open(folder / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return folder, rows


def test_quick_preset_end_to_end(quick):
    folder, rows = quick
    assert set(SPEC11) <= set(rows[0])
    assert {r["env"] for r in rows} == {"CartPole-v1", "Pendulum-v1"}
    assert {r["kind"] for r in rows} == {"true model", "identified", "learned"}
    for r in rows:
        assert (int(r["samples_used"]) == 0) == (r["kind"] == "true model")
        assert int(r["seed"]) >= 100
    for name in ("return_vs_samples.png", "return_vs_compute.png", "return_vs_mismatch.png", "episodes.csv"):
        assert (folder / name).is_file()
    text = (folder / "summary.md").read_text()
    assert "QUICK PRESET" in text and "### CartPole-v1" in text
    # a quick report bootstraps with fewer replications (it is a smoke test) and its first line says so
    first = text.splitlines()[0]
    assert "QUICK PRESET" in first and "intervals from 200 bootstrap replications" in first
    # every run timed the machine's speed unit after its episodes, and the normalised compute is its quotient
    for r in rows:
        assert float(r["reference_ms"]) > 0
        assert float(r["compute_ref_median"]) == pytest.approx(float(r["compute_ms_median"]) / float(r["reference_ms"]))
    refs = [float(r["reference_ms"]) for r in rows]
    assert f"The reference took {min(refs):.3g}-{max(refs):.3g} ms over {len(rows)} runs" in text
    # each episode row carries its run's speed unit, which the compute figure divides by
    with open(folder / "episodes.csv", newline="") as fh:
        eps = list(csv.DictReader(fh))
    unit = {(r["env"], r["method"], r["mismatch"], r["samples_used"]): r["reference_ms"] for r in rows}
    assert all(e["reference_ms"] == unit[(e["env"], e["method"], e["mismatch"], e["samples_used"])] for e in eps)


def test_compute_in_the_speed_unit_only_when_every_run_timed_it():
    def ep(ms, ref):
        return {"return": 1.0, "success": "True", "compute_ms_median": ms, "reference_ms": ref}

    both = cvl._stats([ep("2.0", "4.0"), ep("3.0", "6.0"), ep("9.0", "6.0")])
    assert both["compute_ref"] == pytest.approx(0.5) and both["compute"] == pytest.approx(3.0)
    assert np.isnan(cvl._stats([ep("2.0", "4.0"), ep("3.0", "")])["compute_ref"])


def test_quick_preset_true_linear_mpc_balances_nominal_cartpole_and_fails_at_length_x4(quick):
    """SPEC 10: bang-bang LinearMPC on the nominal linearisation scores 500 and fails near pole length x4."""
    _, rows = quick
    lin = {r["mismatch"]: r for r in rows if r["env"] == "CartPole-v1" and r["method"] == "LinearMPC (true lin.)"}
    assert float(lin["nominal"]["return"]) == 500.0 and float(lin["nominal"]["success"]) == 1.0
    assert float(lin["length x4"]["return"]) < 200.0 and float(lin["length x4"]["success"]) == 0.0


def test_uav_identified_path_with_the_true_point_mass_flies_like_the_true_model_controller():
    """The keep-out MPC with its model swapped for an AffineModel: given the true (I, dt I, 0) it is the same MPC."""
    from linear_mpc.identification import AffineModel
    from mpc_bridge.envs.uav import PLANT
    from studies.baselines.uav import identified_keepout_controller

    dt = PLANT.params["dt"]
    true = AffineModel(A=np.eye(3), B=dt * np.eye(3), c=np.zeros(3), residual_std=np.zeros(3),
                       stderr=np.zeros((3, 7)), samples=0, rank=7)
    nominal = cvl.Setting("nominal").options()
    ours, _ = cvl.evaluate_in_setting(cvl.UAV, lambda env: identified_keepout_controller(PLANT, env, true), nominal,
                                      1, 100, classical=True, label="identified")
    ref, _ = cvl.evaluate_in_setting(
        cvl.UAV, lambda env: cvl.true_controller(cvl.UAV, "LinearMPC keep-out (true)", env), nominal, 1, 100,
        classical=True, label="true")
    assert ours.episodes[0].success and ref.episodes[0].success
    assert ours.returns[0] == pytest.approx(ref.returns[0], abs=1e-3)
