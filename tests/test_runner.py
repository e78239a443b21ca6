"""The study runner on real runs: tidy results, skipping done runs, shared runs, failures named and excluded, Ray."""

import json
import os
import shutil
import sys

import pytest

from mpc_bridge.io import read_csv
from studies.jobs import EVAL_COLUMNS
from studies.report import RESULT_COLUMNS
from studies.runner import RunsFailed, execute_runs, get_study, run_study
from studies.spec import RunSpec, Study, register_study
from studies.store import RunStore

ENV = "CliffWalking-v1"


def _train(algo, seed, episodes, horizon=None):
    return {"env_id": ENV, "algo": algo, "horizon": horizon, "episodes": episodes, "seed": seed, "preset": "paper"}


def _study(name="test-cliff", episodes=25, seeds=2, methods=(("q-learning", None), ("dyna-mpc", 2)),
           quick_episodes=None):
    def build(quick, n, first):
        eps = quick_episodes if quick and quick_episodes else episodes
        return [RunSpec("train", _train(algo, seed, eps, horizon))
                for algo, horizon in methods for seed in range(first or 100, (first or 100) + (n or seeds))]

    return register_study(Study(name, "two tabular methods", build, x_axis="episode",
                                baselines={"dyna-mpc": "q-learning"}))


def test_study_writes_tidy_results_and_skips_done_runs(tmp_path, capsys):
    _study()
    folder = run_study("test-cliff", out=tmp_path, workers=2)
    rows = read_csv(folder / "results.csv")
    assert list(rows[0]) == list(RESULT_COLUMNS)
    assert len(rows) == 4 * 25  # greedy evaluation after every episode, 4 runs
    assert {r["method"] for r in rows} == {"q-learning", "dyna-mpc"}
    assert {r["seed"] for r in rows} == {"100", "101"}
    # tags come from the options: the horizon column is the options' horizon
    assert {r["horizon"] for r in rows if r["method"] == "dyna-mpc"} == {"2"}
    summary = (folder / "summary.md").read_text()
    assert "first hold (episodes)" in summary and "P(AUC > baseline)" in summary and "dyna-mpc" in summary
    assert "DEVELOPMENT" not in summary
    assert (folder / "CliffWalking-v1.png").stat().st_size > 1000
    runs = read_csv(folder / "runs.csv")
    assert [r["status"] for r in runs] == ["done"] * 4
    first = (folder / "results.csv").read_bytes()

    # A rerun skips every done run and gathers the same bytes.
    capsys.readouterr()
    run_study("test-cliff", out=tmp_path, workers=2)
    assert "4 of 4 runs already done" in capsys.readouterr().out
    assert (folder / "results.csv").read_bytes() == first

    # A lost run is redone, deterministically.
    store = RunStore(tmp_path / "runs")
    lost = store.entry(RunSpec("train", _train("dyna-mpc", 101, 25, 2))).folder
    shutil.rmtree(lost)
    run_study("test-cliff", out=tmp_path, workers=1)
    assert (folder / "results.csv").read_bytes() == first


def test_quick_then_full_reports_the_full_runs(tmp_path, capsys):
    # The reported bug: a quick study, then the full one into the same --out, reported the quick runs.
    _study("test-presets", episodes=30, quick_episodes=10, seeds=1)
    run_study("test-presets", out=tmp_path, quick=True, workers=1)
    quick = tmp_path / "test-presets-quick"  # a quick report has its own folder, and says so in its first line
    assert {r["episode"] for r in read_csv(quick / "results.csv")} == {str(e) for e in range(1, 11)}
    assert "QUICK PRESET" in (quick / "summary.md").read_text().splitlines()[0]
    capsys.readouterr()
    folder = run_study("test-presets", out=tmp_path, workers=1)
    assert "0 of 2 runs already done; 2 to run" in capsys.readouterr().out
    rows = read_csv(folder / "results.csv")
    assert len(rows) == 2 * 30 and max(int(r["episode"]) for r in rows) == 30
    assert len(list((tmp_path / "runs").iterdir())) == 4  # the quick runs are kept as runs of their own


def test_a_corrupt_checkpoint_is_named_set_aside_and_its_run_recomputed(tmp_path):
    _study("test-corrupt", episodes=20, seeds=1)
    folder = run_study("test-corrupt", out=tmp_path, workers=1, log=lambda s: None)
    first = (folder / "results.csv").read_bytes()
    store = RunStore(tmp_path / "runs")
    bad = store.entry(RunSpec("train", _train("dyna-mpc", 100, 20, 2))).folder
    # an unfinished run with a garbage checkpoint; its eval.csv (all 20 rows) is still there
    (bad / "summary.json").unlink()
    (bad / "checkpoint.npz").write_bytes(b"not a checkpoint")
    lines = []
    run_study("test-corrupt", out=tmp_path, workers=1, log=lines.append)  # no RunsFailed: recomputed
    named = [line for line in lines if "checkpoint.npz" in line]
    assert len(named) == 1 and named[0].startswith("damaged checkpoint of run") and bad.name in named[0]
    assert "the run starts afresh" in named[0]
    assert list((tmp_path / "runs" / ".damaged" / bad.name).glob("*/checkpoint.npz"))  # kept, not deleted
    assert (folder / "results.csv").read_bytes() == first
    assert [r["status"] for r in read_csv(folder / "runs.csv")] == ["done", "done"]
    assert lines[-1] == f"report written to {folder / 'summary.md'}"


def test_runs_shared_between_studies_are_computed_once(tmp_path, capsys):
    _study("test-share-a", episodes=15, seeds=1, methods=(("q-learning", None), ("dyna-q", None)))
    _study("test-share-b", episodes=15, seeds=1, methods=(("q-learning", None), ("n-step-td", 2)))
    a = run_study("test-share-a", out=tmp_path, workers=1)
    capsys.readouterr()
    b = run_study("test-share-b", out=tmp_path, workers=1)
    assert "1 of 2 runs already done; 1 to run" in capsys.readouterr().out
    assert len(list((tmp_path / "runs").iterdir())) == 3
    def q_rows(folder):
        return [{k: v for k, v in r.items() if k != "study"} for r in read_csv(folder / "results.csv")
                if r["method"] == "q-learning"]

    assert q_rows(a) == q_rows(b) and len(q_rows(a)) == 15
    # the same run twice in one study (two labels) is one job
    spec = RunSpec("train", _train("q-learning", 100, 15))
    failures = execute_runs([spec, RunSpec("train", _train("q-learning", 100, 15), {"method": "again"})],
                            tmp_path / "runs2", log=lambda s: None)
    assert failures == {} and len(list((tmp_path / "runs2").iterdir())) == 1


def test_folder_with_another_identity_is_never_reused(tmp_path):
    _study("test-foreign", episodes=10, seeds=1)
    folder = run_study("test-foreign", out=tmp_path, workers=1)
    store = RunStore(tmp_path / "runs")
    q, d = (store.entry(RunSpec("train", o)) for o in (_train("q-learning", 100, 10), _train("dyna-mpc", 100, 10, 2)))
    # the dyna-mpc folder now records the q-learning run (and holds its eval.csv): it must not count as dyna-mpc
    (d.folder / "job.json").write_text((q.folder / "job.json").read_text())
    shutil.copy(q.folder / "eval.csv", d.folder / "eval.csv")
    with pytest.raises(RunsFailed):
        run_study("test-foreign", out=tmp_path, workers=1)
    summary = (folder / "summary.md").read_text()
    assert "never reused as this run" in summary.split("## Failed runs")[1]
    assert {r["method"] for r in read_csv(folder / "results.csv")} == {"q-learning"}
    assert json.loads((d.folder / "job.json").read_text())["identity"] == q.identity  # left as it was


def test_failed_run_is_reported_and_others_finish(tmp_path):
    good = RunSpec("train", {"env_id": ENV, "algo": "q-learning", "episodes": 3})
    bad = RunSpec("train", {"env_id": "NoSuchEnv-v9", "algo": "q-learning", "episodes": 3})
    store = RunStore(tmp_path)
    failures = execute_runs([good, bad], store, workers=2, log=lambda s: None)
    assert list(failures) == [store.entry(bad).identity]
    assert "NoSuchEnv-v9" in failures[store.entry(bad).identity]
    assert store.state(store.entry(good)) == "done" and store.state(store.entry(bad)) == "failed"
    assert "NoSuchEnv-v9" in store.failure(store.entry(bad))


def test_evaluate_controller_is_a_job_like_any_other(tmp_path):
    # A second job kind on the same runner: the CartPole linear MPC through the evaluation harness.
    import gymnasium as gym

    spec = RunSpec("evaluate-controller", {"controller": "linear-mpc", "env_id": "CartPole-v1", "episodes": 2})
    store = RunStore(tmp_path)
    assert execute_runs([spec], store, log=lambda s: None) == {}
    run = store.entry(spec)
    assert store.state(run) == "done" and run.tags["method"] == "linear-mpc" and run.tags["model"] == "true model"
    episodes = read_csv(run.folder / "episodes.csv")
    limit = gym.spec("CartPole-v1").max_episode_steps  # the env's own time limit: a balanced episode's return
    assert [float(e["return"]) for e in episodes] == [float(limit)] * 2
    (point,) = read_csv(run.folder / "eval.csv")
    assert list(point) == list(EVAL_COLUMNS) and float(point["eval_return_mean"]) == float(limit)
    assert store.summary(run)["success_rate"] == 1.0


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="registered study.*paper-cliffwalking"):
        run_study("no-such-study", out=tmp_path)
    with pytest.raises(ValueError, match="backend must be one of"):
        execute_runs([], tmp_path, backend="slurm")
    with pytest.raises(ValueError, match="address is only used with backend 'ray'"):
        execute_runs([], tmp_path, address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="workers must be > 0"):
        execute_runs([], tmp_path, workers=0)
    with pytest.raises(ValueError, match="registered job kind.*train"):
        RunStore(tmp_path).entry(RunSpec("no-such-kind", {}))
    with pytest.raises(ValueError, match="seeds must be > 0"):
        run_study("paper-cliffwalking", out=tmp_path, seeds=0)
    assert not (tmp_path / "paper-cliffwalking").exists()  # nothing written before the arguments are checked


def test_paper_cliffwalking_quick_study(tmp_path):
    folder = run_study("paper-cliffwalking", out=tmp_path, quick=True, seeds=1, workers=2, log=lambda s: None)
    rows = read_csv(folder / "results.csv")
    methods = {r["method"] for r in rows}
    assert {"n-step-td n=1", "n-step-td n=6", "dyna-q", "dyna-q 40 planning", "dyna-mpc N=2", "dyna-mpc N=6"} <= methods
    assert len(rows) == 17 * 60  # 17 methods (6 are update-form ablations) x 1 seed x an evaluation per episode
    assert {r["seed"] for r in rows} == {"100"}  # reporting seeds start at 100
    final = {r["method"]: float(r["eval_return"]) for r in rows if r["episode"] == "60"}
    assert final["dyna-mpc N=6"] == -13.0  # the optimal return of CliffWalking (13 steps of -1)
    assert len(get_study("paper-cliffwalking").build(False, None, None)) == 17 * 10
    # tabular-cliffwalking's paper rows are the very runs of paper-cliffwalking (shared in the store)
    store = RunStore(tmp_path / "runs")
    paper = {store.entry(s).identity for s in get_study("paper-cliffwalking").build(False, 1, None)
             if "dyna_mpc_update" not in s.options["overrides"]}  # the update-form ablations are its own
    fair = {store.entry(s).identity for s in get_study("tabular-cliffwalking").build(False, 1, None)}
    assert len(paper) == 11 and len(fair) == 26 and paper <= fair


@pytest.fixture(scope="class")
def ray_session():
    """One in-process local Ray (2 CPUs) for the tests of :class:`TestRayInProcess`: a Ray start costs 20-40 s on
    two cores. The runner finds Ray started and leaves it running; the tests' own job kinds (``test-probe``) are
    importable by its workers through PYTHONPATH. Shut down when the class ends, before the cluster test below,
    which must reach its own cluster."""
    ray = pytest.importorskip("ray")
    from pathlib import Path

    here = str(Path(__file__).resolve().parent)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([here, *sys.path])}})
    yield ray
    ray.shutdown()


@pytest.mark.ray
class TestRayInProcess:
    def test_ray_backend_matches_local(self, ray_session, tmp_path):
        _study("test-cliff-ray", episodes=10, seeds=1)
        ray_folder = run_study("test-cliff-ray", out=tmp_path / "ray", workers=2, backend="ray")
        assert ray_session.is_initialized()  # the runner did not end a Ray it did not start
        local_folder = run_study("test-cliff-ray", out=tmp_path / "local", workers=1)
        assert (ray_folder / "results.csv").read_bytes() == (local_folder / "results.csv").read_bytes()

    def test_ray_backend_orders_runs_by_their_needs(self, ray_session, tmp_path):
        # Ray tasks of one CPU each, two at a time; the evaluations come first in the list, yet start after their
        # trainings (in list order they would start at once, before their trainings' out.txt, and fail).
        log = tmp_path / "log.txt"
        t1, t2 = _p(log, "t1", sleep=1.0), _p(log, "t2", sleep=1.0)
        specs = [_p(log, "e1", needs=[dict(t1.options)]), _p(log, "e2", needs=[dict(t2.options)]), t1, t2]
        assert execute_runs(specs, tmp_path / "runs", workers=2, backend="ray", log=lambda s: None) == {}
        order = _order(log)
        assert order.index("end t1") < order.index("start e1") and order.index("end t2") < order.index("start e2")


def test_sb3_peer_is_a_job_kind_with_the_same_evaluation(tmp_path):
    pytest.importorskip("stable_baselines3")
    spec = {"env_id": "CartPole-v1", "algo": "dqn", "steps": 200, "eval_every": 100, "eval_episodes": 2, "seed": 100}
    a, b = RunStore(tmp_path / "a"), RunStore(tmp_path / "b")
    for store in (a, b):
        assert execute_runs([RunSpec("train-sb3", spec)], store, log=lambda s: None) == {}
    run = a.entry(RunSpec("train-sb3", spec))
    assert run.tags["method"] == "SB3 DQN"
    rows = read_csv(run.folder / "eval.csv")
    assert [r["step"] for r in rows] == ["0", "100", "200"]
    assert all(1.0 <= float(r["eval_return_mean"]) <= 500.0 for r in rows)  # CartPole-v1's return range
    # same seed, same result
    other = b.entry(RunSpec("train-sb3", spec)).folder
    assert (run.folder / "eval.csv").read_bytes() == (other / "eval.csv").read_bytes()


@pytest.mark.ray
def test_ray_backend_on_a_cluster_at_an_address(tmp_path):
    # A real local Ray cluster started apart from the study (ray start --head), reached with --address; it is
    # ended by its own process id, never with `ray stop` (which would end every Ray on the machine).
    import socket
    import subprocess
    import sys
    import tempfile
    import time
    from pathlib import Path

    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()  # else the runner would use that Ray, not the cluster at the address
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    ray_bin = Path(sys.executable).with_name("ray")
    short = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # Ray's unix sockets need a short path
    head = subprocess.Popen([str(ray_bin), "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--node-ip-address=127.0.0.1",
                             "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={short}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # wait for the head's GCS port
            with socket.socket() as sock:
                if sock.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.5)
        else:
            pytest.fail("the Ray head did not come up")
        _study("test-cliff-ray-address", episodes=10, seeds=1)
        folder = run_study("test-cliff-ray-address", out=tmp_path / "ray", workers=2, backend="ray",
                           address=f"127.0.0.1:{port}", log=lambda s: None)
    finally:
        head.terminate()
        try:
            head.wait(30)
        except subprocess.TimeoutExpired:
            head.kill()
        shutil.rmtree(short, ignore_errors=True)
    local = run_study("test-cliff-ray-address", out=tmp_path / "local", workers=1, log=lambda s: None)
    assert (folder / "results.csv").read_bytes() == (local / "results.csv").read_bytes()


def test_status_reports_each_run_and_writes_nothing(tmp_path, capsys):
    import fcntl

    from studies.cli import main
    from studies.runner import format_status, study_status

    _study("test-status", episodes=5, seeds=2)
    rows = study_status("test-status", out=tmp_path)
    assert [r["state"] for r in rows] == ["new"] * 4 and not tmp_path.joinpath("runs").exists()
    store = RunStore(tmp_path / "runs")
    done, held, bad = (RunSpec("train", _train(a, s, 5, h)) for a, s, h in
                       (("q-learning", 100, None), ("dyna-mpc", 100, 2), ("dyna-mpc", 101, 2)))
    execute_runs([done], store, log=lambda s: None)
    store.claim(store.entry(held))
    store.claim(store.entry(bad))
    store.record_failure(store.entry(bad), "ValueError: boom\ntraceback")
    with open(store.entry(held).folder / ".lock", "a") as lock:  # a process computing this run holds its lock
        fcntl.flock(lock, fcntl.LOCK_EX)
        states = {(r["method"], r["seed"]): (r["state"], r["error"]) for r in study_status("test-status",
                                                                                            out=tmp_path)}
        assert states == {("q-learning", 100): ("done", ""), ("q-learning", 101): ("new", ""),
                          ("dyna-mpc", 100): ("running", ""), ("dyna-mpc", 101): ("failed", "ValueError: boom")}
    assert study_status("test-status", out=tmp_path)[2]["state"] == "new"  # the lock released: not running
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["study", "test-status", "--status", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "# test-status: 1 of 4 runs done (2 new, 1 done, 1 failed)"
    assert "| CliffWalking-v1 | dyna-mpc | 2 | tabular | 101 |" in out and "failed: ValueError: boom" in out
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing written
    assert format_status("x", []).startswith("# x: 0 of 0 runs done")


def test_envs_runs_one_env_of_a_study_and_reports_the_whole_grid(tmp_path, capsys):
    from studies.cli import main

    cartpole = RunSpec("evaluate-controller", {"controller": "linear-mpc", "env_id": "CartPole-v1", "episodes": 1})
    register_study(Study("test-envs", "a study over two envs",
                         lambda quick, n, first: [RunSpec("train", _train("q-learning", 100, 5)), cartpole],
                         x_axis="episode"))
    known = r"\['CartPole-v1', 'CliffWalking-v1'\]; got \['Pendulum-v1'\]"
    with pytest.raises(ValueError, match="envs must name.*" + known):
        run_study("test-envs", out=tmp_path, workers=1, envs=["Pendulum-v1"])
    assert not (tmp_path / "runs").exists()  # checked before anything runs
    assert main(["study", "test-envs", "--envs", "CliffWalking-v1", "--workers", "1", "--out", str(tmp_path)]) == 0
    assert "0 of 1 runs already done; 1 to run" in capsys.readouterr().out
    store = RunStore(tmp_path / "runs")
    assert store.state(store.entry(RunSpec("train", _train("q-learning", 100, 5)))) == "done"
    assert store.state(store.entry(cartpole)) == "new"  # the other env's run is not started
    study_json = tmp_path / "test-envs" / "study.json"
    study = json.loads(study_json.read_text())
    assert len(study["runs"]) == 2  # the report's grid is whole
    assert study["seeds"] == sorted({r["seed"] for r in study["runs"]})  # the grid's seeds, resolved
    written = study_json.read_bytes()
    assert main(["study", "test-envs", "--report-only", "--out", str(tmp_path)]) == 0
    assert study_json.read_bytes() == written  # the same grid, however it was asked for: no churn
    assert [r["status"] for r in read_csv(tmp_path / "test-envs" / "runs.csv")] == ["done", "not finished"]


def test_report_only_runs_nothing_and_reports_the_done_runs(tmp_path, capsys):
    from studies.cli import main

    cartpole = RunSpec("evaluate-controller", {"controller": "linear-mpc", "env_id": "CartPole-v1", "episodes": 1})
    register_study(Study("test-report-only", "a study over two envs",
                         lambda quick, n, first: [RunSpec("train", _train("q-learning", 100, 5)), cartpole],
                         x_axis="episode"))
    assert main(["study", "test-report-only", "--report-only", "--out", str(tmp_path)]) == 0
    assert "report only: 0 of 2 runs done; nothing run" in capsys.readouterr().out
    assert [r["status"] for r in read_csv(tmp_path / "test-report-only" / "runs.csv")] == ["not finished"] * 2
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())  # nothing started
    assert main(["study", "test-report-only", "--envs", "CliffWalking-v1", "--workers", "1",
                 "--out", str(tmp_path)]) == 0
    before = sorted(p.name for p in (tmp_path / "runs").iterdir())
    capsys.readouterr()
    assert main(["study", "test-report-only", "--report-only", "--out", str(tmp_path)]) == 0
    assert "report only: 1 of 2 runs done; nothing run" in capsys.readouterr().out
    assert [r["status"] for r in read_csv(tmp_path / "test-report-only" / "runs.csv")] == ["done", "not finished"]
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == before  # the CartPole run never started
    assert len(read_csv(tmp_path / "test-report-only" / "results.csv")) == 5  # the done run's 5 evaluations
    # run-only options make no sense without a run: one line naming them
    rc = main(["study", "test-report-only", "--report-only", "--workers", "2", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "report_only runs nothing: drop envs, workers, backend and replace_unreproducible" in err


# ------------------------------------------------------------------ runs that need other runs (JobKind.needs)
def _probe(options, folder):
    """Job ``test-probe``: notes its start and end in ``options["log"]``, checks the ``out.txt`` of the runs it
    needs, optionally waits (30 s at most) until the run named ``wait_for`` has started, and writes ``out.txt``."""
    import time
    from pathlib import Path

    from studies.store import RunStore

    log = Path(options["log"])

    def note(what):
        with open(log, "a") as f:
            f.write(f"{what} {options['name']}\n")

    note("start")
    (log.parent / f"started-{options['name']}").touch()
    store = RunStore(Path(folder).parent)
    for need in options.get("needs", []):
        if not (store.entry(RunSpec("test-probe", need)).folder / "out.txt").is_file():
            raise RuntimeError(f"{need['name']} has no out.txt")
    if options.get("wait_for"):
        deadline = time.monotonic() + 30.0
        while not (log.parent / f"started-{options['wait_for']}").exists():
            if time.monotonic() > deadline:
                raise RuntimeError(f"{options['wait_for']} never started beside {options['name']}")
            time.sleep(0.02)
    time.sleep(options.get("sleep", 0.0))
    if options.get("fail"):
        raise RuntimeError(f"{options['name']} was asked to fail")
    (Path(folder) / "out.txt").write_text(options["name"])
    (Path(folder) / "eval.csv").write_text(f"step,episode,eval_return_mean,eval_return_std\n0,0,{options['name']},0\n")
    (Path(folder) / "episodes.csv").write_text("episode,return\n1,0\n")
    note("end")
    return {"name": options["name"]}


def _probe_needs(options):
    return [(RunSpec("test-probe", need), ("out.txt",)) for need in options.get("needs", [])]


from studies.jobs import register_job  # noqa: E402  (a test kind, registered on import: pool workers too)

register_job("test-probe", _probe, needs=_probe_needs, tags=lambda o: {"method": o["name"], "seed": 100})


def _p(log, name, **kw):
    return RunSpec("test-probe", {"log": str(log), "name": name, **kw})


def _order(log):
    return log.read_text().split("\n")[:-1]


def test_a_run_waits_for_the_run_it_needs_on_a_pool(tmp_path):
    # Two workers, the needed run slow: spec order alone would start its user beside it, before its output.
    log = tmp_path / "log.txt"
    train = _p(log, "train", sleep=1.0)
    evaluation = _p(log, "eval", needs=[dict(train.options)])
    assert execute_runs([train, evaluation], tmp_path / "runs", workers=2, log=lambda s: None) == {}
    order = _order(log)
    assert order.index("end train") < order.index("start eval")


def test_a_training_is_followed_by_its_evaluations_before_the_next_training(tmp_path):
    # Depth first: what a training's weights are for runs while they are on disk, and a stop leaves it done.
    log = tmp_path / "log.txt"
    t1, t2 = _p(log, "t1"), _p(log, "t2")
    specs = [t1, t2, _p(log, "e1", needs=[dict(t1.options)]), _p(log, "e2", needs=[dict(t2.options)]),
             _p(log, "other")]
    assert execute_runs(specs, tmp_path / "runs", workers=1, log=lambda s: None) == {}
    assert [line.split()[1] for line in _order(log) if line.startswith("start")] == ["t1", "e1", "t2", "e2", "other"]


def test_missing_outputs_of_done_runs_are_recomputed_first_and_side_by_side(tmp_path):
    # Two done runs lost their out.txt (never committed); three runs need them, two the same one. Each is
    # recomputed once, as a task of its own, the two side by side (each waits for the other to have started:
    # one worker blocked behind the other's lock would fail it), each before the runs that need it.
    log = tmp_path / "log.txt"
    t1, t2 = _p(log, "t1", wait_for="t2"), _p(log, "t2", wait_for="t1")
    store = RunStore(tmp_path / "runs")
    assert execute_runs([t1, t2], store, workers=2, log=lambda s: None) == {}
    for t in (t1, t2):
        (store.entry(t).folder / "out.txt").unlink()
    for marker in tmp_path.glob("started-*"):
        marker.unlink()
    log.write_text("")
    specs = [_p(log, "e1a", needs=[dict(t1.options)]), _p(log, "e1b", needs=[dict(t1.options)]),
             _p(log, "e2", needs=[dict(t2.options)])]
    lines = []
    assert execute_runs(specs, store, workers=2, log=lines.append) == {}
    assert sum(line.startswith("recomputed out.txt of") and "its CSVs checked" in line for line in lines) == 2
    order = _order(log)
    assert sorted(line for line in order if line.startswith("start t")) == ["start t1", "start t2"]  # once each
    assert order.index("end t1") < min(order.index("start e1a"), order.index("start e1b"))
    assert order.index("end t2") < order.index("start e2")
    assert all((store.entry(t).folder / "out.txt").read_text() == t.options["name"] for t in (t1, t2))
    assert not list((tmp_path / "runs").glob(".restore-*"))


def test_a_needed_run_not_asked_for_runs_first_and_a_failed_one_stops_its_users(tmp_path):
    log = tmp_path / "log.txt"
    bad, absent = _p(log, "bad", fail=True), _p(log, "absent")
    specs = [bad, _p(log, "uses-bad", needs=[dict(bad.options)]), _p(log, "uses-absent", needs=[dict(absent.options)]),
             _p(log, "fine")]
    store = RunStore(tmp_path / "runs")
    lines = []
    failures = execute_runs(specs, store, workers=2, log=lines.append)
    assert "and 1 run(s) that those need, not done in the store: run first" in lines
    assert sorted(store.entry(s).tags["method"] for s in specs if store.entry(s).identity in failures) == [
        "bad", "uses-bad"]
    why = failures[store.entry(specs[1]).identity]
    assert why.startswith("needs run bad seed=100") and "which failed: RuntimeError: bad was asked to fail" in why
    starts = [line for line in _order(log) if line.startswith("start")]
    assert sorted(starts) == ["start absent", "start bad", "start fine", "start uses-absent"]  # uses-bad never
    order = _order(log)
    assert order.index("end absent") < order.index("start uses-absent")
    assert all(store.state(store.entry(s)) == "done" for s in (absent, *specs[2:]))
