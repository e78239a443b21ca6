"""The run store: identity is kind + canonical options (never the path), folder states, any registered job."""

import hashlib
import json
from pathlib import Path

import pytest

from mpc_bridge.io import read_csv, write_csv
from studies.jobs import JOBS, canonical_options, register_job
from studies.runner import execute_runs
from studies.spec import RunSpec
from studies.store import RunStore, identity

BASE = {"env_id": "CliffWalking-v1", "algo": "dyna-mpc", "horizon": 2, "episodes": 10, "seed": 100}


def test_identity_is_the_hash_of_kind_and_canonical_options():
    canon = canonical_options("train", BASE)
    # defaults filled in (a spec that leaves a default out is the same run), presentation fields dropped
    assert canon["model"] == "separate" and canon["preset"] == "tuned" and canon["overrides"] == {}
    assert not {"out", "progress", "resume"} & set(canon)
    text = json.dumps({"kind": "train", "options": canon}, sort_keys=True, separators=(",", ":"))
    assert identity("train", BASE) == hashlib.sha256(text.encode()).hexdigest()


@pytest.mark.parametrize("same", [
    {**BASE, "out": "runs/a"},
    {**BASE, "out": str(Path("runs/a").resolve()), "progress": False, "resume": False},
    {**BASE, "model": "separate", "preset": "tuned", "overrides": {}},
    dict(reversed(list(BASE.items()))),
])
def test_path_presentation_defaults_and_order_do_not_change_identity(same):
    assert identity("train", same) == identity("train", BASE)


@pytest.mark.parametrize("other", [
    {**BASE, "episodes": 11}, {**BASE, "seed": 101}, {**BASE, "horizon": 3}, {**BASE, "overrides": {"n_planning": 5}},
])
def test_anything_that_sets_the_result_changes_identity(other):
    assert identity("train", other) != identity("train", BASE)


def test_tags_come_from_the_options(tmp_path):
    store = RunStore(tmp_path)
    run = store.entry(RunSpec("train", BASE, {"method": "dyna-mpc N=2"}))
    assert run.tags == {"env": "CliffWalking-v1", "method": "dyna-mpc N=2", "horizon": 2, "model": "tabular",
                        "buffer_size": "", "seed": 100}
    assert run.folder == tmp_path / f"train-{run.identity[:16]}"
    with pytest.raises(ValueError, match="tag 'seed'=3 contradicts the options"):
        store.entry(RunSpec("train", BASE, {"seed": 3}))


@pytest.mark.parametrize("options,message", [
    ({**BASE, "bogus": 1}, "unknown field.*bogus.*valid"),
    ({"algo": "dyna-mpc"}, "miss required field.*env_id"),
    ({**BASE, "algo": "sac"}, "algo must be one of"),
    ({**BASE, "episodes": 0}, "episodes must be > 0"),
])
def test_bad_options_are_refused_in_one_line(tmp_path, options, message):
    with pytest.raises(ValueError, match=message):
        RunStore(tmp_path).entry(RunSpec("train", options))


def test_runspec_options_must_be_json(tmp_path):
    with pytest.raises(ValueError, match="JSON"):
        RunSpec("train", {"env_id": object()})
    with pytest.raises(ValueError, match="JSON round trip"):
        RunSpec("train", {"overrides": {"hidden": (16, 16)}})
    with pytest.raises(ValueError, match="root .* is a file"):
        RunStore(Path(__file__))


def test_folder_states(tmp_path):
    store = RunStore(tmp_path)
    run = store.entry(RunSpec("train", BASE))
    assert store.state(run) == "new"
    store.claim(run)
    assert json.loads((run.folder / "job.json").read_text()) == {"kind": "train", "options": run.options,
                                                                 "identity": run.identity}
    assert store.state(run) == "new"
    (run.folder / "checkpoint.pkl").write_bytes(b"x")
    assert store.state(run) == "partial"
    store.record_failure(run, "ValueError: checkpoint broken")
    assert store.state(run) == "failed" and store.failure(run) == "ValueError: checkpoint broken"
    store.claim(run)  # a new attempt clears the failure
    assert store.state(run) == "partial"
    store.finish(run, {"final": 1.0})
    summary = store.summary(run)
    assert store.state(run) == "done" and summary.pop("reference_ms") > 0 and summary.pop("machine")["cpu"]
    assert summary == {"final": 1.0}

    other = store.entry(RunSpec("train", {**BASE, "seed": 101}))
    other.folder.mkdir()
    (other.folder / "eval.csv").write_text("step\n")
    assert store.state(other) == "foreign"  # files, no job.json: not known to be this run
    (other.folder / "job.json").write_text((run.folder / "job.json").read_text())
    assert store.state(other) == "foreign"
    with pytest.raises(ValueError, match="holds another run .* never reused as this run"):
        store.claim(other)
    # a job.json whose identity field was edited to match is caught by recomputing it from its options
    rec = json.loads((run.folder / "job.json").read_text())
    (other.folder / "job.json").write_text(json.dumps({**rec, "identity": other.identity}))
    assert store.state(other) == "foreign"


def _echo(options, folder):
    """A toy job kind: writes a two-point curve whose returns are the options' numbers."""
    write_csv(Path(folder) / "eval.csv", [{"step": 0, "episode": 0, "eval_return_mean": options["a"],
                                           "eval_return_std": 0.0},
                                          {"step": 1, "episode": 1, "eval_return_mean": options["b"],
                                           "eval_return_std": 0.0}])
    return {"sum": options["a"] + options["b"]}


def _boom(options, folder):
    raise RuntimeError(f"boom {options['n']}")


def _die(options, folder):
    import os

    os._exit(3)  # a worker killed in a run (out of memory, kill -9)


def test_a_worker_that_dies_fails_its_run_only(tmp_path):
    register_job("test-echo", _echo)
    register_job("test-die", _die)
    try:
        store = RunStore(tmp_path)
        specs = [RunSpec("test-die", {"n": 1}), *(RunSpec("test-echo", {"a": float(i), "b": 0.0}) for i in range(3))]
        failures = execute_runs(specs, store, workers=2, log=lambda s: None)
        dead = store.entry(specs[0])
        assert list(failures) == [dead.identity] and "worker died (exit code 3)" in failures[dead.identity]
        assert [store.state(store.entry(s)) for s in specs] == ["failed", "done", "done", "done"]
    finally:
        JOBS.pop("test-echo")
        JOBS.pop("test-die")


def test_any_registered_job_kind_runs(tmp_path):
    register_job("test-echo", _echo)
    register_job("test-boom", _boom)
    try:
        store = RunStore(tmp_path)
        specs = [RunSpec("test-echo", {"a": 1.0, "b": 2.0, "progress": True}), RunSpec("test-boom", {"n": 7}),
                 RunSpec("test-echo", {"a": 3.0, "b": 4.0})]
        failures = execute_runs(specs, store, workers=2, log=lambda s: None)
        echo, boom, echo2 = (store.entry(s) for s in specs)
        assert list(failures) == [boom.identity] and "RuntimeError: boom 7" in failures[boom.identity]
        speed_unit = ("reference_ms", "machine")  # the store adds the machine and its speed unit
        assert {k: v for k, v in store.summary(echo).items() if k not in speed_unit} == {"sum": 3.0}
        assert {k: v for k, v in store.summary(echo2).items() if k not in speed_unit} == {"sum": 7.0}
        assert [r["eval_return_mean"] for r in read_csv(echo.folder / "eval.csv")] == ["1.0", "2.0"]
        assert "progress" not in json.loads((echo.folder / "job.json").read_text())["options"]
        assert store.state(boom) == "failed"
    finally:
        JOBS.pop("test-echo")
        JOBS.pop("test-boom")


def test_a_run_in_progress_elsewhere_is_not_entered(tmp_path):
    import fcntl

    store = RunStore(tmp_path)
    spec = RunSpec("train", BASE)
    run = store.entry(spec)
    store.claim(run)
    with open(run.folder / ".lock", "a") as held:  # another process computing this run holds its lock
        fcntl.flock(held, fcntl.LOCK_EX)
        failures = execute_runs([spec], store, log=lambda s: None)
    assert "being computed by another process" in failures[run.identity]
    assert not (run.folder / "eval.csv").exists()
    assert execute_runs([spec], store, log=lambda s: None) == {} and store.state(run) == "done"


def _quiet(options, folder):
    return {"n": options["n"]}


def test_a_job_without_a_curve_is_done_not_failed(tmp_path):
    from studies.runner import run_study
    from studies.spec import Study, register_study

    register_job("test-quiet", _quiet)
    try:
        register_study(Study("test-quiet", "a job kind that writes no eval.csv",
                             lambda quick, seeds, first: [RunSpec("test-quiet", {"n": 1})]))
        folder = run_study("test-quiet", out=tmp_path, workers=1, log=lambda s: None)  # no RunsFailed
        assert [r["status"] for r in read_csv(folder / "runs.csv")] == ["no curve"]
        assert "Runs: 1 of 1 done" in (folder / "summary.md").read_text()
    finally:
        JOBS.pop("test-quiet")


def test_a_results_version_bump_makes_another_run():
    """Bumping a kind's results version (a code change that changes what the same options produce) gives new
    identities, so a stored run of the old code is never reported as the new code's; version 1 hashes as before."""
    job = JOBS["train"]
    before = identity("train", BASE)
    try:
        register_job("train", job.run, normalise=job.normalise, tags=job.tags, version=2)
        canon = canonical_options("train", BASE)
        text = json.dumps({"kind": "train", "options": canon, "version": 2}, sort_keys=True, separators=(",", ":"))
        assert identity("train", BASE) == hashlib.sha256(text.encode()).hexdigest() != before
    finally:
        JOBS["train"] = job
    assert identity("train", BASE) == before
    with pytest.raises(ValueError, match="version of job kind 'x' must be an integer >= 1"):
        register_job("x", job.run, version=0)


def test_restore_output_recomputes_missing_weights_and_checks_them_against_the_stored_csvs(tmp_path):
    # A committed store has each run's CSVs but no *.pt: the weights come back by recomputation, verified.
    import torch

    from mpc_bridge.runs import load_torch

    spec = RunSpec("train", {"env_id": "CartPole-v1", "algo": "dqn-mpc", "horizon": 2, "steps": 300, "seed": 100,
                             "eval_every": 150, "eval_episodes": 1, "quick": True,
                             "overrides": {"hidden": [16], "model_hidden": [16], "batch_size": 16,
                                           "learning_starts": 100}})
    store = RunStore(tmp_path)
    run = store.entry(spec)
    with pytest.raises(ValueError, match=r"is not done .*state new"):
        store.restore_output(run, "agent.pt")
    assert execute_runs([spec], store, log=lambda s: None) == {}
    weights = load_torch(run.folder / "agent.pt")["agent"]
    (run.folder / "agent.pt").unlink()
    lines = []
    assert store.restore_output(run, "agent.pt", log=lines.append) == run.folder / "agent.pt"
    assert len(lines) == 1 and "recomputing agent.pt" in lines[0]
    again = load_torch(run.folder / "agent.pt")["agent"]
    flat = [(k, v) for k, v in weights.items() if isinstance(v, dict)]
    assert flat and all(torch.equal(a, again[k][n]) for k, d in flat for n, a in d.items() if torch.is_tensor(a))
    assert store.restore_output(run, "agent.pt", log=lines.append) and len(lines) == 1  # there: nothing recomputed
    # a stored run the recomputation does not reproduce keeps no weights of another run
    (run.folder / "agent.pt").unlink()
    (run.folder / "eval.csv").write_text((run.folder / "eval.csv").read_text().replace(",", ";", 1))
    with pytest.raises(ValueError, match=r"did not reproduce its eval.csv .*delete the run folder"):
        store.restore_output(run, "agent.pt", log=lambda s: None)
    assert not (run.folder / "agent.pt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [run.folder.name]  # no scratch folder left
    # asked to, the recomputation becomes the run: weights and CSVs of one agent again
    damaged = (run.folder / "eval.csv").read_text()
    lines = []
    store.restore_output(run, "agent.pt", log=lines.append, replace_unreproducible=True)
    assert "did not reproduce its eval.csv here" in lines[-1] and "replaces the stored run" in lines[-1]
    assert (run.folder / "eval.csv").read_text() == damaged.replace(";", ",", 1)  # the recomputed one
    assert store.state(run) == "done" and (run.folder / "agent.pt").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == [run.folder.name]
