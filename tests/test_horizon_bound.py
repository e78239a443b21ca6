"""Study horizon-bound: the grid, the tabular proxy job (resumable), and the --quick study end to end."""

import functools

import numpy as np
import pytest

import learned_mpc.tabular.training as tabular_training
from mpc_bridge.io import read_csv
from mpc_bridge.runs import RunKilled
from mpc_bridge.theory import mbpo_bound, mbpo_bound_prime
from studies.cli import main
from studies.horizon_bound import BOUND_COLUMNS, HORIZONS, TABULAR_KIND, _run_tabular, build
from studies.jobs import canonical_options


def test_full_grid_n_1_to_6_auto_seeds_from_100_equal_buffers():
    specs = build(False, None)
    deep = [s for s in specs if s.kind == "train"]
    tab = [s for s in specs if s.kind == TABULAR_KIND]
    assert len(deep) == 3 * 7 * 5 and len(tab) == 6 * 10
    deep_envs = (("Pendulum-v1", "ddpg-mpc"), ("CartPole-v1", "dqn-mpc"), ("mpc_bridge/UAVObstacle-v0", "ddpg-mpc"))
    for env, algo in deep_envs:
        runs = [s.options for s in deep if s.options["env_id"] == env]
        assert {o["algo"] for o in runs} == {algo}
        assert sorted({str(o["horizon"]) for o in runs}) == [*map(str, HORIZONS), "auto"]
        assert sorted({o["seed"] for o in runs}) == list(range(100, 105))
        assert len({o.get("buffer_size") for o in runs}) == 1  # one buffer for every N of an env
    uav = [s.options for s in deep if s.options["env_id"] == "mpc_bridge/UAVObstacle-v0"]
    # the UAV's gate opens only at paper-uav's eps_m = 0.2 (at 0.05 every N trained the baseline's target)
    assert {o["overrides"]["eps_m"] for o in uav} == {0.2} and {o["episodes"] for o in uav} == {60}
    assert sorted({s.options["horizon"] for s in tab}) == list(HORIZONS)
    assert sorted({s.options["seed"] for s in tab}) == list(range(100, 110))
    with pytest.raises(ValueError, match="runs dyna-mpc"):
        canonical_options(TABULAR_KIND, {"env_id": "CliffWalking-v1", "algo": "dyna-q"})


def _tab_options(n=2):
    return canonical_options(TABULAR_KIND, {"env_id": "CliffWalking-v1", "algo": "dyna-mpc", "horizon": n,
                                            "episodes": 30, "seed": 100, "preset": "paper"})


def test_tabular_proxy_job_resumes_to_the_same_rows(tmp_path, monkeypatch):
    full = tmp_path / "a"
    full.mkdir()
    _run_tabular(_tab_options(), full)
    rows = read_csv(full / "proxies.csv")
    assert [int(r["episode"]) for r in rows] == list(range(1, 31))  # every evaluation point (every episode)
    assert all(r["slope"] == "0.0" for r in rows) and all(0 <= float(r["eps_m"]) <= 1 for r in rows)
    killed = tmp_path / "b"
    killed.mkdir()
    real = tabular_training.train_tabular
    monkeypatch.setattr(tabular_training, "train_tabular", functools.partial(real, stop_after_checkpoints=1))
    with pytest.raises(RunKilled):  # killed at its checkpoint of episode 25, before that episode's row
        _run_tabular(_tab_options(), killed)
    assert int(read_csv(killed / "proxies.csv")[-1]["episode"]) == 24
    monkeypatch.setattr(tabular_training, "train_tabular", real)
    _run_tabular(_tab_options(), killed)
    assert (killed / "proxies.csv").read_bytes() == (full / "proxies.csv").read_bytes()
    assert (killed / "eval.csv").read_bytes() == (full / "eval.csv").read_bytes()


def test_quick_study_writes_bound_csv_summary_and_figures(tmp_path, capsys):
    assert main(["study", "horizon-bound", "--quick", "--workers", "1", "--out", str(tmp_path)]) == 0
    folder = tmp_path / "horizon-bound-quick"
    rows = read_csv(folder / "bound.csv")
    assert tuple(rows[0]) == BOUND_COLUMNS
    text = (folder / "summary.md").read_text()
    for env in ("Pendulum-v1", "CliffWalking-v1"):
        assert (folder / f"bound_{env}.png").stat().st_size > 10_000
        env_rows = [r for r in rows if r["env"] == env and r["N"] != "auto"]
        assert [int(r["N"]) for r in env_rows] == list(HORIZONS)
        c = np.array([float(r["C_printed"]) for r in env_rows])
        assert np.all(np.diff(c) > 0)  # SPEC 7: the printed bound increases in N for any proxies
        r1 = env_rows[0]
        g, ep, em, emp = (float(r1[k]) for k in ("gamma", "eps_pi", "eps_m", "eps_m_prime"))
        assert c == pytest.approx(mbpo_bound(np.array(HORIZONS, float), g, ep, em))
        assert [float(r["C_thm43"]) for r in env_rows] == pytest.approx(
            mbpo_bound_prime(np.array(HORIZONS, float), g, ep, emp))
        assert env_rows[0]["auc_median"] and env_rows[1]["auc_median"]  # the quick grid's N = 1, 2 were measured
        assert f"### {env}" in text
    assert text.count("argmin of equ15 as printed: **N = 1**") == 2
    assert text.count("argmin of the Thm 4.3 form") == 2 and text.count("measured best N by AUC") == 2
    assert "horizon='auto'" in text and any(r["N"] == "auto" for r in rows)
    proxies = read_csv(folder / "proxies.csv")
    assert {r["env"] for r in proxies} == {"Pendulum-v1", "CliffWalking-v1"}
    # auto's compute in a machine-free unit: the mean N it trained with over its proxy points, from proxies.csv
    used = [float(r["horizon_used"]) for r in proxies
            if r["env"] == "Pendulum-v1" and r["horizon"] == "auto" and r["argmin_C_prime"] != ""]
    assert used and f"(mean N {np.mean(used):.1f}: " in text


def test_a_shared_run_without_proxies_counts_for_auc_not_for_the_bound(tmp_path):
    from mpc_bridge.io import write_csv
    from studies.horizon_bound import _env_text, _proxy_points, bound_table

    runs = []
    for n in (1, 2):
        for seed in (100, 101):
            folder = tmp_path / f"n{n}-s{seed}"
            folder.mkdir()
            if (n, seed) != (2, 101):  # the one run made before proxy logging
                write_csv(folder / "proxies.csv", [
                    {"step": s, "episode": 0, "gamma": 0.9, "eps_m": 0.1 * n, "eps_pi": 0.05, "slope": 0.5,
                     "eps_m_prime": 0.1 * n + 0.025, "gate": True, "horizon": n, "argmin_C": 1, "argmin_C_prime": 2}
                    for s in (500, 1000)])
            runs.append({"env": "E", "horizon": n, "seed": seed, "status": "done", "folder": str(folder),
                         "auc": float(n + seed), "first_hold": float("nan")})
    points = _proxy_points(runs)
    assert len(points) == 6
    rows, digest = bound_table(runs, points)
    d = digest["E"]
    assert (d["unlogged"], d["fixed_runs"], d["points"]) == (1, 4, 6)
    assert [r["runs"] for r in rows if r["N"] in (1, 2)] == [2, 2]  # both N = 2 runs count for the AUC
    assert d["auc"]["2"].tolist() == [102.0, 103.0]
    assert "1 of the 4 fixed-N runs logged no proxies" in _env_text("E", d)


def test_an_env_whose_gate_never_opened_measures_no_best_n(tmp_path):
    # The UAV at the paper preset: the gate stays shut in every run, so every N trains the same baseline target.
    from mpc_bridge.io import write_csv
    from studies.horizon_bound import PAPER_N_STAR, _env_text, bound_table

    env = "mpc_bridge/UAVObstacle-v0"
    runs = []
    for n in (1, 2, 3):
        for seed in (100, 101):
            folder = tmp_path / f"n{n}-s{seed}"
            folder.mkdir()
            gates = [0, 0] if n != 3 or seed != 101 else [0, 1]  # one run of N = 3 opens its gate once
            write_csv(folder / "episodes.csv", [{"episode": i + 1, "gate": g, "updates": 5} for i, g in
                                                enumerate(gates)])
            runs.append({"env": env, "horizon": n, "seed": seed, "status": "done", "folder": str(folder),
                         "auc": -40.0 - seed + (n == 3), "first_hold": float("nan")})
    _, digest = bound_table(runs, [])
    assert (digest[env]["gate_shut"], digest[env]["runs"]) == (5, 6)
    text = _env_text(env, digest[env])
    assert "stayed shut in 5 of the 6 runs" in text and "measured best N by AUC" in text
    shut = [r for r in runs if r["horizon"] != 3]
    _, digest = bound_table(shut, [])
    text = _env_text(env, digest[env])
    assert "stayed shut in all 4 runs" in text and "no best N is measured" in text
    assert "measured best N" not in text and f"'N* = {PAPER_N_STAR[env]} learns best': **untestable here**" in text


def test_a_best_n_read_before_its_planned_seeds_is_marked_interim(tmp_path):
    # N = 1 and 2 with 3 done seeds each (N = 2 better on every seed: 'beats the runner-up' with P = 1), N = 2's
    # fourth and fifth seeds not finished: the comparison is read as of now and marked; without them, unmarked
    from studies.horizon_bound import _env_text, bound_table

    runs = []
    for n in (1, 2):
        for seed in range(100, 103):
            folder = tmp_path / f"n{n}-s{seed}"
            folder.mkdir()
            runs.append({"env": "E", "horizon": n, "seed": seed, "status": "done", "folder": str(folder),
                         "auc": float(10 * n + seed - 100), "first_hold": float("nan")})
    todo = [{"env": "E", "horizon": 2, "seed": s, "status": "not finished", "folder": str(tmp_path / f"t{s}")}
            for s in (103, 104)]
    _, digest = bound_table(runs + todo, [])
    text = _env_text("E", digest["E"])
    assert "P(N=2 > N=1) = 1.00 [1.00, 1.00] (beats the runner-up, interim: 3/3 of 5/3 seeds)" in text
    _, digest = bound_table(runs, [])
    assert "interim" not in _env_text("E", digest["E"])
