"""``mpc-bridge train`` for the deep agents: outputs and clear errors for bad configurations."""

import csv
import json

import pytest

from studies.cli import main

FAST = ["--set", "hidden=[16]", "--set", "model_hidden=[16]", "--set", "batch_size=16",
        "--set", "learning_starts=100", "--set", "train_freq=1", "--set", "gradient_steps=1"]


def test_train_writes_eval_episodes_and_config(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["train", "--env", "CartPole-v1", "--algo", "dqn-mpc", "--horizon", "3", "--model", "joint",
               "--buffer-size", "5000", "--steps", "400", "--seed", "3", "--eval-every", "200",
               "--eval-episodes", "2", "--no-progress", "--out", str(out), *FAST])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 400
    with open(out / "eval.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["step", "episode", "eval_return_mean", "eval_return_std"]
    assert [r["step"] for r in rows] == ["0", "200", "400"]
    with open(out / "episodes.csv") as fh:
        header = next(csv.reader(fh))
    assert header[:4] == ["episode", "step", "return", "length"]
    assert {"q_loss", "model_loss", "model_val_error", "gate"} <= set(header)
    config = json.loads((out / "config.json").read_text())
    assert config["agent"]["horizon"] == 3 and config["agent"]["model"] == "joint"
    assert config["agent"]["buffer_size"] == 5000 and config["options"]["seed"] == 3


@pytest.mark.parametrize("args,message", [
    (["--env", "CartPole-v1", "--algo", "dqn-mpc", "--horizon", "0"], "horizon"),
    (["--env", "Pendulum-v1", "--algo", "dqn"], "discrete action space"),
    (["--env", "CartPole-v1", "--algo", "ddpg-mpc"], "continuous"),
    (["--env", "NoSuchEnv-v9", "--algo", "ddpg"], "NoSuchEnv-v9"),
    (["--env", "CartPole-v1", "--algo", "dqn", "--horizon", "3"], "dqn-mpc"),
    (["--env", "CartPole-v1", "--algo", "dqn", "--set", "bogus=1"], "bogus"),
    (["--env", "CartPole-v1", "--algo", "dqn", "--set", "gamma=1.5"], "gamma"),
    (["--env", "CartPole-v1", "--algo", "dqn", "--horizon", "auto"], "auto"),
])
def test_bad_configurations_get_clear_errors(tmp_path, capsys, args, message):
    rc = main(["train", *args, "--steps", "100", "--no-progress", "--out", str(tmp_path / "x")])
    assert rc == 2
    assert message in capsys.readouterr().err


def test_horizon_auto_reaches_the_config_and_garbage_is_one_line(tmp_path, capsys):
    out = tmp_path / "auto"
    assert main(["train", "--env", "CartPole-v1", "--algo", "dqn-mpc", "--horizon", "auto", "--quick", "--steps", "300",
                 "--eval-every", "300", "--no-progress", "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["options"]["horizon"] == "auto"
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "CartPole-v1", "--algo", "dqn-mpc", "--horizon", "two", "--out", str(tmp_path / "y")])
    assert exc.value.code == 2 and "positive integer or 'auto'" in capsys.readouterr().err


def test_unknown_algorithm_is_rejected(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "CartPole-v1", "--algo", "sac", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
