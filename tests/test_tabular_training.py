"""Tabular run folders: the CLI's outputs, rerun on a finished folder, resume after a kill."""

import numpy as np
import pytest

from learned_mpc.run import TrainOptions, train
from learned_mpc.tabular import config_from_options, run_tabular, train_tabular
from learned_mpc.tabular.training import EPISODE_COLUMNS, EVAL_COLUMNS
from mpc_bridge.io import read_csv, read_json
from studies.cli import main


def test_cli_train_writes_eval_episodes_and_config(tmp_path):
    out = tmp_path / "run"
    rc = main(["train", "--env", "CliffWalking-v1", "--algo", "dyna-mpc", "--horizon", "2", "--episodes", "30",
               "--seed", "0", "--no-progress", "--set", "n_planning=5", "--out", str(out)])
    assert rc == 0
    evals, episodes, config = read_csv(out / "eval.csv"), read_csv(out / "episodes.csv"), read_json(out / "config.json")
    assert list(evals[0]) == list(EVAL_COLUMNS) and list(EVAL_COLUMNS[:4]) == [
        "step", "episode", "eval_return_mean", "eval_return_std"]
    assert list(episodes[0]) == list(EPISODE_COLUMNS)
    assert list(EPISODE_COLUMNS[:4]) == ["episode", "step", "return", "length"]
    assert [int(r["episode"]) for r in evals] == list(range(1, 31))  # greedy evaluation after every episode
    assert config["config"]["horizon"] == 2 and config["config"]["n_planning"] == 5
    assert config["options"]["algo"] == "dyna-mpc" and config["options"]["seed"] == 0 and config["episodes"] == 30
    assert "out" not in config["options"]  # the folder's spelling is never part of the run's identity
    # the same run in memory gives the same numbers
    config = config_from_options(TrainOptions("CliffWalking-v1", "dyna-mpc", out, horizon=2,
                                              overrides={"n_planning": 5}))
    mem = run_tabular(config, episodes=30, seed=0)
    assert [float(r["eval_return_mean"]) for r in evals] == mem.eval_returns()
    assert [int(r["step"]) for r in episodes] == [r["step"] for r in mem.episode_rows]
    assert int(episodes[-1]["cumulative_model_lookups"]) == mem.agent.model_lookups


def test_cli_reports_bad_settings(tmp_path, capsys):
    rc = main(["train", "--env", "CliffWalking-v1", "--algo", "q-learning", "--set", "alpha=2", "--no-progress",
               "--out", str(tmp_path / "bad")])
    assert rc == 2
    assert "alpha must be in (0, 1]" in capsys.readouterr().err
    with pytest.raises(ValueError, match="buffer_size does not apply"):
        train(TrainOptions("CliffWalking-v1", "dyna-q", tmp_path / "b", buffer_size=10, progress=False))


def options(out, **kw):
    base = {"env_id": "CliffWalking-v1", "algo": "dyna-mpc", "out": out, "horizon": 3, "episodes": 40, "seed": 2,
            "progress": False, "overrides": {"checkpoint_every": 10}}
    base.update(kw)
    return TrainOptions(**base)


class Kill(Exception):
    pass


def test_killed_run_resumes_with_identical_results(tmp_path):
    full = train(options(tmp_path / "full"))
    assert full["episodes"] == 40

    def kill_at_37(run, row):
        if row["episode"] == 37:
            raise Kill

    with pytest.raises(Kill):
        train_tabular(options(tmp_path / "killed"), callback=kill_at_37)
    killed = tmp_path / "killed"
    assert (killed / "checkpoint.npz").exists() and not (killed / "summary.json").exists()
    assert len(read_csv(killed / "episodes.csv")) == 30  # the last checkpoint, episode 30
    seen = []
    resumed = train_tabular(options(killed), callback=lambda run, row: seen.append(row["episode"]))
    assert seen == list(range(31, 41))  # only the missing episodes were run
    for name in ("eval.csv", "episodes.csv"):
        assert (killed / name).read_bytes() == (tmp_path / "full" / name).read_bytes()
    assert resumed["final_eval_return"] == full["final_eval_return"]
    assert not (killed / "checkpoint.npz").exists()


def test_finished_folder_is_not_rerun_and_other_config_is_refused(tmp_path):
    first = train(options(tmp_path / "r", episodes=10))
    stamp = (tmp_path / "r" / "eval.csv").stat().st_mtime_ns
    calls = []
    again = train_tabular(options(tmp_path / "r", episodes=10), callback=lambda run, row: calls.append(1))
    assert calls == [] and again == first
    assert (tmp_path / "r" / "eval.csv").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="asked for seed=3 but it ran seed=2: use another folder or --no-resume"):
        train(options(tmp_path / "r", episodes=10, seed=3))
    fresh = train(options(tmp_path / "r", episodes=5, seed=3, resume=False))
    assert fresh["episodes"] == 5 and len(read_csv(tmp_path / "r" / "eval.csv")) == 5


def test_summary_reports_threshold_and_compute(tmp_path):
    summary = train(options(tmp_path / "s", algo="dyna-q", horizon=None, episodes=120,
                            overrides={"n_planning": 10}))
    rows = read_csv(tmp_path / "s" / "episodes.csv")
    assert summary["value_updates"] == 11 * summary["steps"] == int(rows[-1]["cumulative_value_updates"])
    assert summary["model_lookups"] == 10 * summary["steps"]
    assert summary["final_eval_return"] == -13.0
    assert 1 <= summary["episodes_to_threshold"] <= 120
    assert np.isclose(summary["value_updates_per_step"], 11.0)
