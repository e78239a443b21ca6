"""The study runner on real (tabular) runs: tidy results, skipping finished runs, Ray."""

import shutil

import pytest

from learned_mpc.run import TrainOptions
from mpc_bridge.io import read_csv
from studies.report import RESULT_COLUMNS
from studies.runner import RunSpec, Study, execute_runs, register_study, run_study


def _study(name="test-cliff", episodes=25, seeds=2):
    def build(quick, n):
        specs = []
        for algo, horizon in (("q-learning", None), ("dyna-mpc", 2)):
            for seed in range(n or seeds):
                opts = TrainOptions(env_id="CliffWalking-v1", algo=algo, out=".", horizon=horizon,
                                    episodes=episodes, seed=seed, preset="paper", progress=False)
                specs.append(RunSpec(f"{algo}-s{seed}", opts, {"env": "CliffWalking-v1", "method": algo,
                                                               "horizon": horizon or 1, "seed": seed}))
        return specs

    return register_study(Study(name, "two tabular methods", build, {"CliffWalking-v1": -13.0}, x_axis="episode"))


def test_study_writes_tidy_results_and_skips_done_runs(tmp_path, capsys):
    _study()
    folder = run_study("test-cliff", out=tmp_path, workers=2)
    rows = read_csv(folder / "results.csv")
    assert list(rows[0]) == list(RESULT_COLUMNS)
    assert len(rows) == 4 * 25  # greedy evaluation after every episode, 4 runs
    assert {r["method"] for r in rows} == {"q-learning", "dyna-mpc"}
    summary = (folder / "summary.md").read_text()
    assert "median_episodes_to_reach" in summary and "dyna-mpc" in summary
    assert (folder / "CliffWalking-v1.png").stat().st_size > 1000
    first = (folder / "results.csv").read_bytes()

    # A rerun skips every finished run and gathers the same bytes.
    capsys.readouterr()
    run_study("test-cliff", out=tmp_path, workers=2)
    assert "4 of 4 runs already done" in capsys.readouterr().out
    assert (folder / "results.csv").read_bytes() == first

    # A lost run is redone, deterministically.
    shutil.rmtree(folder / "runs" / "dyna-mpc-s1")
    run_study("test-cliff", out=tmp_path, workers=1)
    assert (folder / "results.csv").read_bytes() == first


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="name must be one of"):
        run_study("no-such-study", out=tmp_path)
    with pytest.raises(ValueError, match="backend must be one of"):
        execute_runs([], tmp_path, backend="slurm")
    with pytest.raises(ValueError, match="run_id"):
        RunSpec("a/b", TrainOptions(env_id="CliffWalking-v1", algo="q-learning", out="."))


def test_failed_run_is_reported_and_others_finish(tmp_path):
    good = TrainOptions(env_id="CliffWalking-v1", algo="q-learning", out=".", episodes=3, progress=False)
    bad = TrainOptions(env_id="NoSuchEnv-v9", algo="q-learning", out=".", episodes=3, progress=False)
    failures = execute_runs([RunSpec("good", good), RunSpec("bad", bad)], tmp_path, log=lambda s: None)
    assert list(failures) == ["bad"]
    assert (tmp_path / "good" / "done.json").exists()
    assert not (tmp_path / "bad" / "done.json").exists()


@pytest.mark.ray
def test_ray_backend_matches_local(tmp_path):
    ray = pytest.importorskip("ray")
    _study("test-cliff-ray", episodes=10, seeds=1)
    try:
        ray_folder = run_study("test-cliff-ray", out=tmp_path / "ray", workers=2, backend="ray")
    finally:
        ray.shutdown()
    local_folder = run_study("test-cliff-ray", out=tmp_path / "local", workers=1)
    assert (ray_folder / "results.csv").read_bytes() == (local_folder / "results.csv").read_bytes()


def test_paper_cliffwalking_quick_study_via_cli(tmp_path):
    from studies.cli import main

    args = ["study", "paper-cliffwalking", "--quick", "--seeds", "1", "--workers", "2", "--out", str(tmp_path)]
    assert main(args) == 0
    folder = tmp_path / "paper-cliffwalking"
    rows = read_csv(folder / "results.csv")
    methods = {r["method"] for r in rows}
    assert {"n-step-td n=1", "n-step-td n=6", "dyna-q", "dyna-q 40 planning", "dyna-mpc N=2", "dyna-mpc N=6"} <= methods
    assert len(rows) == 11 * 60  # 11 methods x 1 seed x a greedy evaluation after each of 60 episodes
    # Dyna-MPC N=6 holds the optimum within the quick budget (10-seed median: episode 8)
    final = {r["method"]: float(r["eval_return"]) for r in rows if r["episode"] == "60"}
    assert final["dyna-mpc N=6"] == -13.0
    assert (folder / "summary.md").exists() and (folder / "CliffWalking-v1.png").exists()
