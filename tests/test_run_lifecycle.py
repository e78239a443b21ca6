"""The one run lifecycle (mpc_bridge.runs) under the deep and the tabular loops: records, resume, kill, errors."""

import json
import os

import numpy as np
import pytest

import mpc_bridge.runs as runs
from learned_mpc.options import TrainOptions
from learned_mpc.run import train
from learned_mpc.tabular import train_tabular
from learned_mpc.training import load_agent
from mpc_bridge.io import read_csv, read_json
from mpc_bridge.runs import NPZ, TORCH, RunFolder, RunKilled, Serializer, first_difference, is_done, read_summary
from studies.cli import main


def tab(out, **kw):
    base = {"env_id": "CliffWalking-v1", "algo": "dyna-mpc", "out": out, "horizon": 2, "episodes": 30, "seed": 101,
            "progress": False, "overrides": {"checkpoint_every": 10, "n_planning": 5}}
    base.update(kw)
    return TrainOptions(**base)


TINY = {"hidden": [16], "model_hidden": [16], "batch_size": 16, "learning_starts": 100, "train_freq": 1,
        "gradient_steps": 1, "checkpoint_every": 150}


def deep(out, **kw):
    base = {"env_id": "CartPole-v1", "algo": "dqn-mpc", "out": out, "steps": 500, "eval_every": 250,
            "eval_episodes": 1, "quick": True, "progress": False, "seed": 100, "overrides": dict(TINY)}
    base.update(kw)
    return TrainOptions(**base)


def outputs(folder):
    return (folder / "eval.csv").read_bytes(), (folder / "episodes.csv").read_bytes()


# --- RunFolder on its own -----------------------------------------------------------------------------------------
class Clock:
    def __init__(self, t):
        self.t = t

    def __call__(self):
        return self.t


def test_states_wall_time_across_sessions_and_the_done_marker(tmp_path, monkeypatch):
    clock = Clock(100.0)
    monkeypatch.setattr(runs.time, "perf_counter", clock)
    record = {"options": {"steps": 10}, "agent": {"lr": 0.1}}
    folder = RunFolder(tmp_path / "a" / "b", record)
    assert folder.state() == "new" and not (tmp_path / "a").exists()  # nothing is made before the first write
    clock.t = 103.0
    folder.save_checkpoint({"k": 1})
    assert folder.state() == "partial" and (tmp_path / "a" / "b" / "checkpoint.npz").is_file()
    assert read_json(tmp_path / "a" / "b" / "config.json") == record
    clock.t = 104.5  # killed here: the 1.5 s after the last checkpoint are lost, as with a real kill
    clock.t = 200.0
    again = RunFolder(str(tmp_path / "a" / "b"), record)
    assert again.state() == "partial" and again.load_checkpoint() == {"k": 1}
    clock.t = 205.0
    summary = again.finish({"final": 1.0, "never": float("nan")})
    assert summary["wall_time_s"] == 8.0  # 3 s of the first session + 5 s of the second
    assert summary["never"] is None  # strict JSON: NaN is written as null
    assert not (tmp_path / "a" / "b" / "checkpoint.npz").exists() and is_done(tmp_path / "a" / "b")
    assert read_summary(tmp_path / "a" / "b") == summary
    assert RunFolder(tmp_path / "a" / "b", record).state() == "done"
    fresh = RunFolder(tmp_path / "a" / "b", {"other": 1}, resume=False)
    assert fresh.state() == "new" and is_done(tmp_path / "a" / "b")  # nothing removed before the first write
    fresh.save_checkpoint(0)
    assert not is_done(tmp_path / "a" / "b") and read_json(tmp_path / "a" / "b" / "config.json") == {"other": 1}


def test_first_difference_walks_the_asked_record_in_order():
    asked = {"options": {"env_id": "CartPole-v1", "steps": 8000}, "agent": {"hidden": [64, 64], "lr": 1e-3}}
    assert first_difference(asked, json.loads(json.dumps(asked))) is None
    assert first_difference(asked, {"options": {"env_id": "CartPole-v1", "steps": 4000},
                                    "agent": {"hidden": [64, 32], "lr": 1e-3}}) == ("options.steps", 8000, 4000)
    assert first_difference(asked, {**asked, "agent": {"hidden": [64, 32], "lr": 1e-3}}) == ("agent.hidden[1]", 64, 32)
    assert first_difference(asked, {**asked, "agent": {"hidden": [64, 64]}}) == ("agent.lr", 1e-3, "(absent)")
    assert first_difference({"a": 1}, {"a": 1.0}) is None and first_difference({"a": True}, {"a": 1}) is not None


def test_a_finished_run_asked_for_more_steps_names_the_field(tmp_path):
    RunFolder(tmp_path, {"options": {"steps": 4000}}).finish({})
    with pytest.raises(ValueError, match=r"^finished run in .* asked for steps=8000 but it ran steps=4000: use "
                                         r"another folder or --no-resume"):
        RunFolder(tmp_path, {"options": {"steps": 8000}})
    RunFolder(tmp_path / "p", {"run": {"eval_every": 5}}).save_checkpoint(0)
    with pytest.raises(ValueError, match=r"holds a run with eval_every=5, asked for eval_every=7"):
        RunFolder(tmp_path / "p", {"run": {"eval_every": 7}})


# bytes that once made pickle's message span two lines (a persistent-id opcode): the error must stay one line
GARBAGE = b"P" + bytes(range(7, 70))


@pytest.mark.parametrize("serializer", [NPZ, TORCH], ids=["npz", "torch"])
@pytest.mark.parametrize("damage", ["empty", "truncated", "garbage", "not-a-checkpoint"])
def test_a_damaged_checkpoint_is_named_with_the_way_out(tmp_path, serializer, damage):
    folder = RunFolder(tmp_path, {"x": 1}, serializer=serializer)
    path = folder.save_checkpoint({"weights": list(range(1000))})
    data = path.read_bytes()
    path.write_bytes({"empty": b"", "truncated": data[: len(data) // 2], "garbage": GARBAGE,
                      "not-a-checkpoint": b"PK\x03\x04"}[damage])
    again = RunFolder(tmp_path, {"x": 1}, serializer=serializer)
    with pytest.raises(ValueError, match=rf"checkpoint {path}.*--no-resume") as err:
        again.load_checkpoint()
    assert "\n" not in str(err.value)


def test_an_unreadable_record_or_summary_is_named(tmp_path):
    RunFolder(tmp_path, {"x": 1}).finish({})
    (tmp_path / "summary.json").write_text("{trunc")
    with pytest.raises(ValueError, match=r"summary .*summary.json cannot be read.*--no-resume"):
        read_summary(tmp_path)
    (tmp_path / "config.json").write_text("")
    with pytest.raises(ValueError, match=r"run record .*config.json cannot be read.*--no-resume"):
        RunFolder(tmp_path, {"x": 1})
    assert RunFolder(tmp_path, {"x": 1}, resume=False).state() == "new"


def _failing(exc):
    def dump(obj, fh):
        fh.write(b"half")
        raise exc

    return Serializer("npz", dump, NPZ.load)


def test_a_failed_first_checkpoint_leaves_no_folder(tmp_path):
    made = tmp_path / "new" / "run"
    folder = RunFolder(made, {"x": 1}, serializer=_failing(OSError(28, "No space left on device")))
    with pytest.raises(ValueError, match=r"cannot write .*checkpoint.npz \(No space left on device\)"):
        with folder:
            folder.output("eval.csv").write_text("step\n")
            folder.save_checkpoint({})
    assert not (tmp_path / "new").exists()  # every level it made is gone
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    folder = RunFolder(mine, {"x": 1}, serializer=_failing(RuntimeError("boom")))
    with pytest.raises(RuntimeError, match="boom"):
        with folder:
            folder.save_checkpoint({})
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]  # a folder that existed stays, without our files


def test_a_folder_that_is_a_file_or_read_only_is_refused(tmp_path, monkeypatch, capsys):
    (tmp_path / "f").write_text("")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        RunFolder(tmp_path / "f", {})
    with pytest.raises(ValueError, match="is a file; give another --out"):
        RunFolder(tmp_path / "f" / "run", {})
    # a read-only parent (simulated: the tests may run as root, who may write anywhere)
    monkeypatch.setattr(runs.os, "access", lambda path, mode: os.fspath(path) != os.fspath(tmp_path))
    with pytest.raises(ValueError, match=rf"cannot be written \({tmp_path} is not writable\); give another --out"):
        RunFolder(tmp_path / "new" / "run", {})
    assert main(["train", "--env", "CliffWalking-v1", "--algo", "q-learning", "--no-progress",
                 "--out", str(tmp_path / "new")]) == 2
    assert "is not writable" in capsys.readouterr().err and not (tmp_path / "new").exists()


def test_the_kill_hook_stops_right_after_a_checkpoint(tmp_path):
    folder = RunFolder(tmp_path, {}, stop_after_checkpoints=2)
    folder.save_checkpoint(1)
    with pytest.raises(RunKilled):
        with folder:
            folder.save_checkpoint(2)
    assert RunFolder(tmp_path, {}).load_checkpoint() == 2  # kept: a killed run resumes


# --- the tabular loop ---------------------------------------------------------------------------------------------
def test_tabular_killed_then_resumed_equals_uninterrupted_and_wall_time_accumulates(tmp_path):
    full = train(tab(tmp_path / "full"))
    rerun = train(tab(tmp_path / "rerun"))
    assert outputs(tmp_path / "full") == outputs(tmp_path / "rerun")
    assert rerun["final_eval_return"] == full["final_eval_return"]
    with pytest.raises(RunKilled):
        train(tab(tmp_path / "k"), stop_after_checkpoints=2)
    ckpt = runs.read_checkpoint(tmp_path / "k" / "checkpoint.npz", NPZ)
    assert ckpt["state"]["episode"] == 20 and ckpt["checkpoints"] == 2
    seen = []
    resumed = train_tabular(tab(tmp_path / "k"), callback=lambda run, row: seen.append(row["episode"]))
    assert seen == list(range(21, 31))
    assert outputs(tmp_path / "k") == outputs(tmp_path / "full")
    assert resumed["wall_time_s"] > ckpt["wall_time_s"] > 0  # the first session's time is carried over
    timings = ("wall_time_s", "reference_ms", "out", "files")
    assert {k: v for k, v in resumed.items() if k not in timings} == {k: v for k, v in full.items() if k not in timings}


def test_a_relative_and_an_absolute_spelling_resume_the_same_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(RunKilled):
        train(tab("runs/./r"), stop_after_checkpoints=1)
    seen = []
    train_tabular(tab(tmp_path / "runs" / "r"), callback=lambda run, row: seen.append(row["episode"]))
    assert seen == list(range(11, 31))  # resumed, not refused and not restarted
    assert read_summary("runs/r") == train(tab(os.path.join("runs", "..", "runs", "r")))
    assert tab("runs/r").out == tab(tmp_path / "runs" / "r").out == (tmp_path / "runs" / "r").resolve()
    assert "out" not in read_json(tmp_path / "runs" / "r" / "config.json")["options"]


def test_tabular_summary_uses_the_registry_threshold_and_the_metrics_module(tmp_path):
    s = train(tab(tmp_path / "s", algo="dyna-q", horizon=None, episodes=120, overrides={"n_planning": 10}))
    evals = read_csv(tmp_path / "s" / "eval.csv")
    assert s["threshold"] == -13.0 and s["final_eval_return"] == -13.0
    hold = s["episodes_to_threshold"]
    # independent truth: the episode from which every later greedy return is -13, over at least the last 12
    # evaluations (SPEC 8: a hold spans the last 3 evaluations or 10% of them, whichever is more)
    later = [e for e in range(1, 121) if all(float(r["eval_return_mean"]) >= -13 for r in evals[e - 1:])
             and 121 - e >= 12]
    assert hold == later[0]
    assert s["first_hold"] == float(evals[hold - 1]["step"])
    assert s["first_reach"] == float(next(r["step"] for r in evals if float(r["eval_return_mean"]) >= -13))


def test_a_tabular_run_whose_first_checkpoint_fails_leaves_no_folder(tmp_path, monkeypatch):
    import learned_mpc.tabular.training as tabular_training

    monkeypatch.setattr(tabular_training, "NPZ", _failing(OSError(28, "No space left on device")))
    with pytest.raises(ValueError, match=r"cannot write .*checkpoint.npz \(No space left on device\)"):
        train(tab(tmp_path / "x" / "y"))  # eval.csv, episodes.csv and config.json were written before it
    assert not (tmp_path / "x").exists()


def test_a_damaged_tabular_checkpoint_gives_one_clear_line(tmp_path, capsys):
    with pytest.raises(RunKilled):
        train(tab(tmp_path / "c"), stop_after_checkpoints=1)
    (tmp_path / "c" / "checkpoint.npz").write_bytes(b"\x80\x05garbage")
    args = ["train", "--env", "CliffWalking-v1", "--algo", "dyna-mpc", "--horizon", "2", "--episodes", "30",
            "--seed", "101", "--set", "checkpoint_every=10", "--set", "n_planning=5", "--no-progress",
            "--out", str(tmp_path / "c")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "checkpoint.npz" in err and "--no-resume" in err
    assert main([*args, "--no-resume"]) == 0
    train(tab(tmp_path / "ref"))
    assert outputs(tmp_path / "c") == outputs(tmp_path / "ref")


@pytest.mark.parametrize("args,message", [
    (["--seed", "-1"], "seed must be an integer >= 0, got -1"),
    (["--eval-every", "50", "--episodes", "20"], "eval_every=50 is longer than the run (episodes=20)"),
    (["--set", "n_plannig=3"], "unknown dyna-mpc setting(s) n_plannig; valid: horizon, alpha"),
    (["--horizon", "2", "--set", "horizon=5"], "horizon given twice: --horizon 2 and --set horizon=5"),
])
def test_tabular_cli_errors_are_one_line(tmp_path, capsys, args, message):
    rc = main(["train", "--env", "CliffWalking-v1", "--algo", "dyna-mpc", "--no-progress", *args,
               "--out", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()


# --- the deep loop ------------------------------------------------------------------------------------------------
def test_deep_resume_wall_time_and_more_steps(tmp_path):
    full = train(deep(tmp_path / "full"))
    with pytest.raises(RunKilled):
        train(deep(tmp_path / "k"), stop_after_checkpoints=1)
    ckpt = runs.read_checkpoint(tmp_path / "k" / "checkpoint.pt", TORCH)
    assert load_agent(tmp_path / "k").act(np.zeros(4, dtype=np.float32)) in (0, 1)  # from the checkpoint
    resumed = train(deep(tmp_path / "k"))
    assert outputs(tmp_path / "k") == outputs(tmp_path / "full")
    assert resumed["wall_time_s"] > ckpt["wall_time_s"] > 0
    timing = read_csv(tmp_path / "k" / "timing.csv")
    assert float(timing[-1]["wall_time"]) > ckpt["wall_time_s"]  # the timing column runs on across sessions
    assert "wall_time" not in resumed and resumed["steps"] == full["steps"] == 500
    names = ("config.json", "eval.csv", "episodes.csv", "timing.csv", "agent.pt", "proxies.csv", "proxy_buckets.csv")
    assert sorted(p.name for p in (tmp_path / "k").iterdir()) == sorted((*names, "summary.json"))  # no checkpoint
    last = (tmp_path / "k" / "summary.json").stat().st_mtime_ns
    assert all((tmp_path / "k" / n).stat().st_mtime_ns <= last for n in names)  # the done marker is written last
    assert set(resumed["files"]) == set(names)
    with pytest.raises(ValueError, match=r"asked for steps=600 but it ran steps=500: use another folder"):
        train(deep(tmp_path / "full", steps=600))
    with pytest.raises(ValueError, match=r"^finished run in .* asked for steps=4000 but it ran steps=500: use"):
        train(deep(tmp_path / "full", steps=None))  # the quick preset's 4000 steps, named by the resolved value
    with pytest.raises(ValueError, match=r"eval_every=700 is longer than the run \(steps=500\)"):
        train(deep(tmp_path / "long", eval_every=700))
    assert not (tmp_path / "long").exists()


def test_a_damaged_deep_checkpoint_is_named(tmp_path):
    with pytest.raises(RunKilled):
        train(deep(tmp_path / "k"), stop_after_checkpoints=1)
    path = tmp_path / "k" / "checkpoint.pt"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=rf"checkpoint {path} cannot be read.*--no-resume"):
        train(deep(tmp_path / "k"))


def test_deep_cli_conflicts_and_unknown_fields_are_one_line(tmp_path, capsys):
    base = ["train", "--env", "CartPole-v1", "--algo", "dqn-mpc", "--steps", "300", "--no-progress",
            "--out", str(tmp_path / "d")]
    assert main([*base, "--horizon", "2", "--set", "horizon=5"]) == 2
    assert "horizon given twice: --horizon 2 and --set horizon=5" in capsys.readouterr().err
    assert main([*base, "--set", "bogus=1"]) == 2
    err = capsys.readouterr().err
    assert "unknown dqn-mpc setting(s) bogus; valid:" in err and "learning_starts" in err and "eval_every" in err
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("algo,continuous", [("dqn-mpc", False), ("ddpg-mpc", True)])
def test_the_registry_toy_env_trains_end_to_end(tmp_path, algo, continuous):
    # issue 10 item 1: an env added as one module plus one registration trains through train()
    toy_env = pytest.importorskip("toy_env")
    toy_env.register_toy()
    env_id = toy_env.TOY_CONTINUOUS_ID if continuous else toy_env.TOY_ID
    ov = {k: v for k, v in TINY.items() if not (continuous and k == "gradient_steps")}
    s = train(TrainOptions(env_id=env_id, algo=algo, out=tmp_path / "toy", steps=600, eval_every=200,
                           eval_episodes=3, seed=100, quick=True, progress=False, overrides=ov))
    rows = read_csv(tmp_path / "toy" / "eval.csv")
    evals = [float(r["eval_return_mean"]) for r in rows]
    assert [int(r["step"]) for r in rows] == [0, 200, 400, 600] and s["steps"] == 600
    # env truth: -0.1 a step until x >= 1, at worst the 50-step time limit (-5), at best -0.1 (x0 near 1)
    assert all(-5.0 - 1e-9 <= e <= -0.1 + 1e-9 for e in evals)
    assert s["threshold"] == toy_env.THRESHOLD  # the registered SPEC 8 threshold reaches the summary
    reach = next((int(r["step"]) for r, e in zip(rows, evals) if e >= toy_env.THRESHOLD), None)
    assert s["first_reach"] == reach
    episodes = read_csv(tmp_path / "toy" / "episodes.csv")
    assert all(int(e["length"]) <= toy_env.MAX_EPISODE_STEPS for e in episodes) and len(episodes) >= 12


def test_train_options_identity_round_trip_and_validation(tmp_path):
    opts = tab(tmp_path / "o", seed=np.int64(104))
    assert opts.seed == 104 and type(opts.seed) is int
    ident = opts.identity()
    assert not {"out", "progress", "resume"} & set(ident) and ident["seed"] == 104
    assert json.loads(json.dumps(opts.to_dict())) == opts.to_dict()
    assert TrainOptions.from_dict(json.loads(json.dumps(opts.to_dict()))) == opts
    assert tab(tmp_path / "other", seed=104, progress=True, resume=False).identity() == ident
    with pytest.raises(ValueError, match="unknown TrainOptions field"):
        TrainOptions.from_dict({**opts.to_dict(), "sede": 1})
    for bad in (-1, True, 1.5):
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            tab(tmp_path, seed=bad)
    with pytest.raises(ValueError, match="give at most one of steps and episodes"):
        tab(tmp_path, overrides={"steps": 100})
    assert tab(tmp_path, horizon=2, overrides={"horizon": 2}).horizon == 2  # the same value twice is fine


def test_summary_on_disk_names_no_machine_path_and_reads_back_where_the_folder_is(tmp_path):
    import shutil

    summary = train_tabular(tab(tmp_path / "a", episodes=5))
    assert summary["out"] == str(tmp_path / "a") and summary["files"]["eval.csv"] == str(tmp_path / "a" / "eval.csv")
    stored = (tmp_path / "a" / "summary.json").read_text()
    assert str(tmp_path) not in stored  # a committed run folder holds no absolute path
    on_disk = json.loads(stored)
    assert on_disk["out"] == "." and on_disk["files"]["eval.csv"] == "eval.csv"
    assert read_summary(tmp_path / "a") == summary  # the same summary as the run returned
    shutil.move(tmp_path / "a", tmp_path / "moved")
    moved = read_summary(tmp_path / "moved")
    assert moved["out"] == str(tmp_path / "moved")
    assert moved["files"] == {n: str(tmp_path / "moved" / n) for n in summary["files"]}
    # a summary written before paths were relative (absolute, no list of path fields) reads as it was
    old = dict(summary)
    (tmp_path / "moved" / "summary.json").write_text(json.dumps(old))
    assert read_summary(tmp_path / "moved") == old
    assert runs.portable_summary(runs.portable_summary(summary, tmp_path / "a"), tmp_path / "a") == on_disk


def test_finish_records_the_machine_speed_unit(tmp_path):
    from mpc_bridge.runs import reference_workload_ms

    t = reference_workload_ms(repeats=3)
    assert np.isfinite(t) and t > 0
    with pytest.raises(ValueError, match="repeats"):
        reference_workload_ms(repeats=0)
    run = RunFolder(tmp_path / "run", {"job": "speed"})
    summary = run.finish({"x": 1})
    assert summary["reference_ms"] > 0 and summary["x"] == 1
    assert read_summary(tmp_path / "run")["reference_ms"] == summary["reference_ms"]


def test_a_checkpoint_is_also_taken_by_wall_time(tmp_path, monkeypatch):
    folder = RunFolder(tmp_path / "w", {"x": 1}, checkpoint_seconds=0.05)
    assert not folder.checkpoint_due()
    import time

    time.sleep(0.06)
    assert folder.checkpoint_due()
    folder.save_checkpoint({"n": 1})
    assert not folder.checkpoint_due()  # counted from the last checkpoint
    with pytest.raises(ValueError, match="checkpoint_seconds must be > 0"):
        RunFolder(tmp_path / "v", {"x": 1}, checkpoint_seconds=0)
    # the loops ask at each episode end: with a minute gone at every episode, a run whose step count would
    # checkpoint only every 1000 episodes checkpoints after episode 1, and resumes to the same files
    monkeypatch.setattr(RunFolder, "checkpoint_due", lambda self: True)
    slow = {"checkpoint_every": 1000, "n_planning": 5}
    with pytest.raises(RunKilled):
        train(tab(tmp_path / "k", overrides=slow), stop_after_checkpoints=1)
    assert runs.read_checkpoint(tmp_path / "k" / "checkpoint.npz", NPZ)["state"]["episode"] == 1
    train(tab(tmp_path / "k", overrides=slow))
    train(tab(tmp_path / "ref", overrides=slow))
    assert outputs(tmp_path / "k") == outputs(tmp_path / "ref")
    with pytest.raises(RunKilled):
        train(deep(tmp_path / "d", overrides={**TINY, "checkpoint_every": 10**6}), stop_after_checkpoints=1)
    assert runs.read_checkpoint(tmp_path / "d" / "checkpoint.pt", TORCH)["state"]["state"]["episode"] >= 1
