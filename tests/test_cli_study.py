"""``mpc-bridge study``: the list, one clear line for every bad argument, Ctrl-C / SIGTERM, resume, presets."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from mpc_bridge.io import read_csv
from studies.cli import main
from studies.runner import get_study, study_names
from studies.spec import RunSpec, Study, register_study

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ("paper-cliffwalking", "sample-efficiency", "tabular-cliffwalking")


def test_list_and_help_name_every_study(capsys):
    assert main(["study", "--list"]) == 0
    out = capsys.readouterr().out
    for name in STUDIES:
        line = next(line for line in out.splitlines() if line.split()[:1] == [name])
        assert get_study(name).description in line
    with pytest.raises(SystemExit) as exc:
        main(["study", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in STUDIES) and "--first-seed" in text
    assert set(STUDIES) <= set(study_names())


def _one_line_error(capsys, argv, message):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert message in err, err
    return err


def test_bad_arguments_get_one_clear_line(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    base = ["study", "paper-cliffwalking", "--quick"]
    _one_line_error(capsys, [*base, "--out", str(a_file)], "is a file")
    _one_line_error(capsys, [*base, "--workers", "0", "--out", str(tmp_path)], "workers must be > 0")
    _one_line_error(capsys, [*base, "--seeds", "0", "--out", str(tmp_path)], "seeds must be > 0")
    _one_line_error(capsys, [*base, "--first-seed", "-1", "--out", str(tmp_path)], "first_seed must be >= 0")
    _one_line_error(capsys, [*base, "--address", "127.0.0.1:6379", "--out", str(tmp_path)],
                    "address is only used with backend 'ray'")
    err = _one_line_error(capsys, ["study", "no-such-study", "--out", str(tmp_path)], "no-such-study")
    assert all(name in err for name in STUDIES)
    _one_line_error(capsys, ["study", "paper-cliffwalking"], "--out is required")
    _one_line_error(capsys, ["study", "--out", str(tmp_path)], "name the study")
    assert [p.name for p in tmp_path.iterdir()] == ["file.txt"]  # nothing written before the checks


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_unwritable_out_gets_one_clear_line(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        _one_line_error(capsys, ["study", "paper-cliffwalking", "--quick", "--out", str(locked / "x")],
                        "not writable")
    finally:
        locked.chmod(0o700)


def test_unwritable_out_as_root_too(tmp_path, capsys, monkeypatch):
    # Root can write anywhere, so make the write itself fail the way a read-only folder does.
    def refuse(self, data):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "write_bytes", refuse)
    _one_line_error(capsys, ["study", "paper-cliffwalking", "--quick", "--out", str(tmp_path / "x")], "not writable")


def test_library_errors_print_one_line_with_exit_code_2(tmp_path, capsys):
    def build(quick, seeds, first):
        return [RunSpec("train", {"env_id": "CliffWalking-v1", "algo": "q-learning", "bogus_field": 1})]

    register_study(Study("test-bad-options", "a study whose options are wrong", build))
    err = _one_line_error(capsys, ["study", "test-bad-options", "--out", str(tmp_path)], "bogus_field")
    assert "valid" in err


def test_development_seeds_are_marked(tmp_path, capsys):
    def build(quick, seeds, first):
        first = 100 if first is None else first
        return [RunSpec("train", {"env_id": "CliffWalking-v1", "algo": "q-learning", "episodes": 5, "seed": s,
                                  "preset": "paper"}) for s in range(first, first + (seeds or 1))]

    register_study(Study("test-dev", "five episodes of Q-learning", build, x_axis="episode"))
    assert main(["study", "test-dev", "--first-seed", "3", "--workers", "1", "--out", str(tmp_path)]) == 0
    summary = (tmp_path / "test-dev" / "summary.md").read_text()
    assert "DEVELOPMENT" in summary and "no results table" in summary
    assert main(["study", "test-dev", "--workers", "1", "--out", str(tmp_path)]) == 0
    assert "DEVELOPMENT" not in (tmp_path / "test-dev" / "summary.md").read_text()


SLOW_STUDY = textwrap.dedent('''
    import os
    import time
    from pathlib import Path

    from mpc_bridge.io import write_csv
    from studies.jobs import register_job
    from studies.spec import RunSpec, Study, register_study


    def slow(options, folder):
        (Path(folder) / "started").write_text(str(os.getpid()))
        if not os.environ.get("SLOW_STUDY_FAST"):
            time.sleep(options["seconds"])
        write_csv(Path(folder) / "eval.csv", [{"step": 0, "episode": 0, "eval_return_mean": float(options["i"]),
                                               "eval_return_std": 0.0}])
        return {"i": options["i"]}


    register_job("test-slow", slow)
    register_study(Study("test-slow", "two quick jobs, then two that sleep", lambda q, n, f: [
        RunSpec("test-slow", {"i": i, "seconds": 0.1 if i < 2 else 300, "seed": 100}, {"method": f"job {i}"})
        for i in range(4)]))
''')


def _study_process(tmp_path, out, fast=False):
    (tmp_path / "slowstudy.py").write_text(SLOW_STUDY)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    env.pop("SLOW_STUDY_FAST", None)
    if fast:
        env["SLOW_STUDY_FAST"] = "1"
    code = "import sys, slowstudy; from studies.cli import main; sys.exit(main(sys.argv[1:]))"
    # As from a terminal: SIGINT not ignored. (A shell without job control starts background commands, CI's
    # included, with SIGINT ignored, and the ignoring is inherited; Python then never raises KeyboardInterrupt.)
    return subprocess.Popen([sys.executable, "-c", code, "study", "test-slow", "--workers", "2", "--out", str(out)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _alive(pid):
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.parametrize("how", ["SIGTERM", "SIGINT to the process group (Ctrl-C)"])
def test_killed_study_leaves_no_worker_and_resumes(tmp_path, how):
    out = tmp_path / "out"
    proc = _study_process(tmp_path, out)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # both sleeping jobs started: the quick ones are done
            if len(list(out.glob("runs/*/started"))) == 4 and len(list(out.glob("runs/*/summary.json"))) == 2:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        else:
            pytest.fail("the sleeping jobs never started")
        workers = {int(p.read_text()) for p in out.glob("runs/*/started")}
        family = {c.pid for c in psutil.Process(proc.pid).children(recursive=True)}
        assert workers <= family and len(family) >= 2
        if how == "SIGTERM":
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    # Python's multiprocessing resource tracker (in the same process group) can add its own warning about a
    # semaphore of the pool's queues on a Ctrl-C to the whole group (seen 1 in ~4 runs on a loaded 2-core machine;
    # never on SIGTERM to the study alone): those lines are Python's, not the study's; every other line counts
    tracker = [line for line in err.splitlines() if "resource_tracker" in line or line.startswith("  warnings.warn(")]
    assert not tracker or how != "SIGTERM", err
    ours = [line for line in err.strip().splitlines() if line not in tracker and line.strip()]
    assert "Traceback" not in err and len(ours) == 1 and "interrupted" in ours[0], err
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in family) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [pid for pid in family if _alive(pid)], "a worker outlived the killed study"

    # Rerunning the same command picks up where it stopped: the two done runs are not run again.
    again = _study_process(tmp_path, out, fast=True)
    stdout, err = again.communicate(timeout=120)
    assert again.returncode == 0, err
    assert "2 of 4 runs already done; 2 to run" in stdout
    rows = read_csv(out / "test-slow" / "results.csv")
    assert sorted(float(r["eval_return"]) for r in rows) == [0.0, 1.0, 2.0, 3.0]


@pytest.mark.slow
def test_quick_then_full_reports_the_full_runs(tmp_path, capsys):
    # The reported bug, as a user typed it (`paper-cliffwalking --quick`, then the full preset into the same
    # --out): the full study reported the quick runs. The same two commands on a two-run study with both presets
    # (the full paper-cliffwalking is 17 runs of 500 episodes: over the test timeout on a loaded 2-core machine).
    def build(quick, n, first):
        return [RunSpec("train", {"env_id": "CliffWalking-v1", "algo": algo, "horizon": horizon, "seed": seed,
                                  "episodes": 10 if quick else 40, "preset": "paper"})
                for algo, horizon in (("q-learning", None), ("dyna-mpc", 2))
                for seed in range(first or 100, (first or 100) + (n or 1))]

    register_study(Study("test-cli-presets", "quick then full", build, x_axis="episode"))
    assert main(["study", "test-cli-presets", "--quick", "--out", str(tmp_path)]) == 0
    quick = read_csv(tmp_path / "test-cli-presets-quick" / "results.csv")
    assert {r["episode"] for r in quick} == {str(e) for e in range(1, 11)}
    capsys.readouterr()
    assert main(["study", "test-cli-presets", "--seeds", "1", "--out", str(tmp_path)]) == 0
    assert "0 of 2 runs already done; 2 to run" in capsys.readouterr().out
    rows = read_csv(tmp_path / "test-cli-presets" / "results.csv")
    assert len(rows) == 2 * 40 and {r["episode"] for r in rows} == {str(e) for e in range(1, 41)}
    # the real study's presets are different runs: its full preset never finds a quick run done
    from studies.store import RunStore

    store = RunStore(tmp_path / "runs")
    study = get_study("paper-cliffwalking")
    full = [store.entry(s).identity for s in study.build(False, 1, None)]
    assert {s.options["episodes"] for s in study.build(False, 1, None)} == {500} and len(full) == 17
    assert not set(full) & {store.entry(s).identity for s in study.build(True, 1, None)}


def test_sample_efficiency_quick(tmp_path, capsys):
    assert main(["study", "sample-efficiency", "--quick", "--workers", "2", "--out", str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "sample-efficiency-quick" / "results.csv")
    assert {(r["env"], r["method"]) for r in rows} == {("Pendulum-v1", "DDPG"), ("Pendulum-v1", "DDPG-MPC N=2"),
                                                       ("CartPole-v1", "DQN"), ("CartPole-v1", "DQN-MPC N=2")}
    assert {r["step"] for r in rows} == {"0", "200", "400", "600"} and {r["seed"] for r in rows} == {"100"}
    summary = (tmp_path / "sample-efficiency-quick" / "summary.md").read_text()
    assert "first hold (steps)" in summary and "P(AUC > baseline)" in summary
    # in 600 steps the quick MPC variants' model gate never opens: the report says so (and of no baseline)
    gate = summary.split("## Model gate never opened")[1]
    assert "DDPG-MPC N=2" in gate and "DQN-MPC N=2" in gate and "| DDPG |" not in gate
    full = get_study("sample-efficiency").build(False, None, None)
    assert len(full) == 5 * 15 and {s.options["seed"] for s in full} == set(range(100, 105))
    assert {s.options["eval_episodes"] for s in full} == {10}

    # The benchmark script is a front-end of the same study: it finds the runs done and reports them, and a
    # quick run never becomes a results table.
    import importlib.util

    results = ROOT / "benchmarks" / "RESULTS.md"
    before = results.read_bytes()
    spec = importlib.util.spec_from_file_location("bench_se", ROOT / "benchmarks" / "sample_efficiency.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    capsys.readouterr()
    assert bench.main(["--quick", "--workers", "1", "--out", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert "4 of 4 runs already done" in out and "| Pendulum-v1 | DDPG |" in out and "development run" in err
    assert results.read_bytes() == before


def test_status_into_a_closed_pipe_is_quiet(tmp_path):
    """``mpc-bridge study NAME --status | head -1``: the reader leaves first; no traceback (the child starts after
    the read end is closed, so its first write meets a broken pipe)."""
    proc = subprocess.Popen([sys.executable, "-m", "studies.cli", "study", "paper-cliffwalking", "--status",
                             "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    proc.stdout.close()
    err = proc.communicate(timeout=120)[1].decode()
    assert proc.returncode == 141 and "Traceback" not in err, err
