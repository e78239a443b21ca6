"""The paper's deep studies (paper-cartpole, paper-pendulum, paper-uav, paper-humanoid): grids, shared runs,
the gate flag and the report files of the ``--quick`` presets run end to end."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import studies.paper_deep as pd
from learned_mpc.presets import build_settings
from studies.jobs import canonical_options
from studies.runner import get_study, run_study
from studies.store import RunStore

PAPER = ("paper-cartpole", "paper-pendulum", "paper-uav", "paper-humanoid")


def _identities(specs, tmp_path):
    store = RunStore(tmp_path / "runs")
    return [store.entry(s).identity for s in specs]


def _resolved_buffer(row):
    """The buffer the preset itself resolves for a row's algo with no buffer given (independent of the grid)."""
    cfg, _ = build_settings(row.algo, row.env, preset=row.preset, horizon=row.horizon)
    return cfg.buffer_size


@pytest.mark.parametrize("name", PAPER)
def test_full_grid_has_no_duplicate_runs_and_reporting_seeds(name, tmp_path):
    specs = get_study(name).build(False, None, None)
    ids = _identities(specs, tmp_path)
    assert len(ids) == len(set(ids)), "two rows of one study are the same run: share it, do not list it twice"
    seeds = {s.options.get("seed", s.options.get("train", {}).get("seed")) for s in specs} - {None}
    assert seeds == set(range(100, 105))


@pytest.mark.parametrize("name,rows,base,mpc,ratio,horizons", [
    ("paper-cartpole", pd._cartpole_rows, "dqn", "dqn-mpc", 0.5, (2, 3)),
    ("paper-pendulum", pd._pendulum_rows, "ddpg", "ddpg-mpc", 0.5, (2, 3)),
    ("paper-humanoid", pd._humanoid_rows, "ddpg", "ddpg-mpc", 0.1, (3,)),
])
def test_grid_crosses_model_horizon_buffer_and_preset(name, rows, base, mpc, ratio, horizons):
    grid = [r for r in rows(False) if r.preset == "paper"]
    b = [r for r in grid if r.algo == base]
    assert len(b) == 1 and b[0].buffer_size == _resolved_buffer(b[0])
    full = b[0].buffer_size
    m = [r for r in grid if r.algo == mpc and r.claim != "as-coded"]
    # the paper's ratio is what the paper preset resolves for the MPC variant (build_settings), and equal is full
    assert {r.buffer_size for r in m} == {int(full * ratio), full} == {_resolved_buffer(m[0]), full}
    assert {(r.model, r.horizon, r.buffer_size) for r in m} == {
        (model, n, buf) for model in ("separate", "joint") for n in horizons for buf in (int(full * ratio), full)}
    coded = [r for r in grid if r.claim == "as-coded"]
    assert len(coded) == 1 and coded[0].overrides["target_mode"] == "as-coded"
    assert coded[0].overrides["rollout_start"] == "predicted"
    if name != "paper-humanoid":
        assert any(r.preset == "tuned" for r in rows(False))


def test_humanoid_2core_cut_is_the_full_grid_at_a_smaller_budget(tmp_path):
    """The 2-core cut keeps the paper preset, the labels and the paper's tenth buffer of the full grid; only the
    budget, the seeds (100-102) and the dropped rows differ, and none of its runs is a full-grid run."""
    full = {r.label: r for r in pd._humanoid_rows(False)}
    cut = pd._humanoid_2core_rows(False)
    assert [r.label for r in cut] == ["DDPG (paper)", "DDPG-MPC N=3 P/R (paper)", "DDPG-MPC N=3 P/R eps_m=0.5"]
    assert dict(cut[2].overrides) == {"eps_m": 0.5} and cut[2].claim.startswith("ratio")  # the gate fix, a row
    for r in cut[:2]:
        f = full[r.label]
        assert (r.algo, r.preset, r.horizon, r.model, r.buffer_size, dict(r.overrides)) == (
            f.algo, f.preset, f.horizon, f.model, f.buffer_size, dict(f.overrides))
        assert r.budget["steps"] == pd.HUMANOID_2CORE["steps"] < f.budget["steps"]
    specs = get_study("paper-humanoid-2core").build(False, None, None)
    assert {s.options["seed"] for s in specs} == {100, 101, 102} and len(specs) == 9
    big = get_study("paper-humanoid").build(False, None, None)
    assert not set(_identities(specs, tmp_path)) & set(_identities(big, tmp_path))
    assert get_study("paper-humanoid-2core").baselines == {"DDPG-MPC N=3 P/R (paper)": "DDPG (paper)",
                                                           "DDPG-MPC N=3 P/R eps_m=0.5": "DDPG (paper)",
                                                           "DDPG-MPC N=3 PR (paper)": "DDPG (paper)"}  # quick: PR
    texts = [c.text for c in pd.claims_of(cut)]
    assert any(t.startswith("DDPG-MPC N=3 P/R eps_m=0.5 beats DDPG-MPC N=3 P/R (paper)") for t in texts)


@pytest.mark.parametrize("env,algos", [("Pendulum-v1", ("ddpg", "ddpg-mpc")), ("CartPole-v1", ("dqn", "dqn-mpc"))])
def test_tuned_rows_are_the_sample_efficiency_runs(env, algos, tmp_path):
    """Shared runs come from the run store: the tuned rows have the identities of sample-efficiency's runs."""
    specs = get_study("paper-pendulum" if env.startswith("P") else "paper-cartpole").build(False, 1, 100)
    mine = {i for s, i in zip(specs, _identities(specs, tmp_path))
            if s.options["env_id"] == env and s.options["algo"] in algos}
    theirs = get_study("sample-efficiency").build(False, 1, 100)
    theirs = {i for s, i in zip(theirs, _identities(theirs, tmp_path)) if s.kind == "train"
              and s.options["env_id"] == env}
    assert theirs and theirs <= mine


def test_uav_grid_references_snapshots_and_ablations(tmp_path):
    specs = get_study("paper-uav").build(False, None, None)
    kinds = [s.kind for s in specs]
    assert kinds[:2] == ["uav-reference", "uav-reference"]  # cheap reference rows first
    labels = {s.tags.get("method") for s in specs}
    for need in ("DDPG (paper)", "DDPG-MPC N=2 PR (paper)", "DDPG-MPC N=2 PR equal buffer (paper)",
                 "DDPG-MPC N=2 as-coded (paper)", "DDPG-MPC N=2 PR heading_in_obs eps_m=0.2",
                 "DDPG-MPC N=2 PR collision_terminates", "DDPG-MPC N=2 PR noise 0.1"):
        assert need in labels
    flights = [s for s in specs if s.kind == "uav-flights"]
    assert all(s.options["snapshots"] == [7, 23] and s.options["scenarios"] == 20 for s in flights)
    base = [s for s in flights if s.tags["method"] == "DDPG (paper)"][0].options["train"]
    mpc = [s for s in flights if s.tags["method"] == "DDPG-MPC N=2 PR (paper)"][0].options["train"]
    assert base["buffer_size"] == 10 * mpc["buffer_size"]  # a tenth (SPEC 8)
    assert base["buffer_size"] == _resolved_buffer(pd._uav_rows(False)[0])
    # the headline block (DDPG, DDPG-MPC, the gate fix) seed by seed, then the other rows one row at a time
    order = [(s.tags["method"], s.options["train"]["seed"]) for s in flights]
    head = ["DDPG (paper)", "DDPG-MPC N=2 PR (paper)", "DDPG-MPC N=2 PR eps_m=0.2"]
    assert order[:15] == [(m, seed) for seed in range(100, 105) for m in head]
    assert order[15:20] == [("DDPG-MPC N=2 P/R (paper)", seed) for seed in range(100, 105)]


def test_flights_options_are_checked():
    train = {"env_id": pd.UAV, "algo": "ddpg", "episodes": 10, "preset": "paper"}
    with pytest.raises(ValueError, match="snapshots"):
        canonical_options("uav-flights", {"train": train, "snapshots": [10]})
    with pytest.raises(ValueError, match="unknown field"):
        canonical_options("uav-flights", {"train": train, "nope": 1})
    with pytest.raises(ValueError, match="env_id"):
        canonical_options("uav-flights", {"train": {**train, "env_id": "Pendulum-v1"}})
    with pytest.raises(ValueError, match="controller"):
        canonical_options("uav-reference", {"controller": "pid"})


def test_gate_fraction_and_flag():
    rows = [{"gate": "0", "updates": "50"}, {"gate": "1", "updates": "150"}, {"gate": "1", "updates": "0"}]
    assert pd.gate_fraction(rows) == pytest.approx(150 / 200)
    assert not pd.gate_never_opened(rows)
    shut = [{"gate": "0", "updates": "50"}, {"gate": "0", "updates": "50"}]
    assert pd.gate_fraction(shut) == 0.0 and pd.gate_never_opened(shut)
    assert math.isnan(pd.gate_fraction([{"gate": "0", "updates": "0"}]))
    assert not pd.gate_never_opened([{"gate": "", "updates": "3"}])  # a baseline logs no gate: not flagged


def test_claims_compare_each_mpc_row_with_its_own_baseline():
    claims = pd.claims_of(pd._cartpole_rows(False))
    pairs = {(c.x, c.y) for c in claims}
    assert ("DQN-MPC N=2 PR (paper)", "DQN (paper)") in pairs
    assert ("DQN-MPC N=2 P/R buffer 5k (tuned)", "DQN buffer 5k (tuned)") in pairs
    assert ("DQN-MPC N=2 PR (paper)", "DQN-MPC N=2 P/R (paper)") in pairs
    assert all(x != y for x, y in pairs)
    extra = [c for c in claims if not c.greater]
    assert extra and all("N=3" in c.x for c in extra)


def _summary(folder):
    return (folder / "summary.md").read_text()


def test_uav_quick_runs_flags_the_shut_gate_and_flies_the_scenarios(tmp_path):
    folder = run_study("paper-uav", out=tmp_path, quick=True, workers=1, log=lambda s: None)
    for name in ("results.csv", "runs.csv", "summary.md", "mpc_bridge_UAVObstacle-v0.png",
                 "mpc_bridge_UAVObstacle-v0_model_loss.png", "paths_test_obstacle.png", "uav_returns.png"):
        assert (folder / name).is_file(), name
    text = _summary(folder)
    shut = text.split("**Gate never opened")[1].split("\n## ")[0]
    assert "DDPG-MPC N=2 PR (paper) seed=100" in shut  # eps_m = 0.05 is not met in 6 episodes
    assert "eps_m=1e9" not in shut  # a bound every error meets opens the gate
    assert "constant action [1.0, 1.0, 1.0]" in text and "keep-out MPC" in text
    store = tmp_path / "runs"
    flights = [p for p in store.glob("uav-flights-*/flights.csv")]
    assert len(flights) == 3
    rows = pd.read_csv(flights[0])
    assert [(r["stage"], r["scenario"]) for r in rows] == [(st, sc) for st in ("final", "episode 3")
                                                            for sc in ("0", "1", "test")]
    # the train runs live in the store under their own identity (shared with any study that needs them); the
    # snapshot agent (3 episodes) is the run stopped early, which trains exactly like the long run's first episodes
    assert len(list(store.glob("train-*/summary.json"))) == 6
    for path in store.glob("uav-flights-*/summary.json"):
        ids = pd.read_json(path)["train_runs"]
        long = (store / f"train-{ids['final'][:16]}" / "episodes.csv").read_text().splitlines()
        short = (store / f"train-{ids['episode 3'][:16]}" / "episodes.csv").read_text().splitlines()
        assert len(short) == 4 and short == long[:4]


@pytest.mark.parametrize("name", ["paper-cartpole", "paper-pendulum"])
def test_quick_presets_run_and_report(name, tmp_path):
    folder = run_study(name, out=tmp_path, quick=True, workers=1, log=lambda s: None)
    text = _summary(folder)
    assert "## Model gate" in text and "## Verdict per paper claim" in text
    assert list(folder.glob("*_model_loss.png"))
    runs = pd.read_csv(folder / "runs.csv")
    assert len(runs) == 4 and all(r["status"] == "done" for r in runs)
    flagged = text.split("**Gate never opened")[1].split("\n## ")[0] if "**Gate never opened" in text else ""
    for r in runs:  # flagged exactly when the run's own episodes.csv never logged an open gate
        if "-MPC" not in r["method"]:
            continue
        gates = [float(e["gate"]) for e in pd.read_csv(Path(r["folder"]) / "episodes.csv")]
        assert (f"{r['method']} seed={r['seed']} ({Path(r['folder']).name})" in flagged) == (max(gates) == 0)


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="Humanoid-v5 needs mujoco")
def test_humanoid_quick_preset_runs(tmp_path):
    folder = run_study("paper-humanoid", out=tmp_path, quick=True, workers=1, log=lambda s: None)
    runs = pd.read_csv(folder / "runs.csv")
    assert len(runs) == 2 and all(r["status"] == "done" for r in runs)
    assert (folder / "Humanoid-v5.png").is_file()


def test_buffer_check_says_when_the_equal_buffer_row_is_the_same_experiment(tmp_path):
    rows = pd._uav_rows(False)
    runs = []
    ratio, equal = "DDPG-MPC N=2 PR (paper)", "DDPG-MPC N=2 PR equal buffer (paper)"
    for label, seed, text in ((ratio, 100, "a"), (equal, 100, "a"), (ratio, 101, "b"), (equal, 101, "c")):
        folder = tmp_path / f"{seed}-{len(runs)}"
        folder.mkdir()
        for name in ("eval.csv", "episodes.csv"):
            (folder / name).write_text(text)
        runs.append({"method": label, "seed": seed, "status": "done", "folder": str(folder)})
    text = pd._buffer_check(rows, runs)
    assert "identical curves and losses on 1 of 2 seeds" in text and "one experiment" not in text
    text = pd._buffer_check(rows, runs[:2])
    assert "on 1 of 1 seeds (the smaller buffer never filled" in text


def test_verdicts_count_the_claims_tested_and_say_what_chance_gives():
    """Claims with too few runs are listed but not counted; the chance line counts only the tested ones."""
    score = {"a": np.array([5.0, 6.0, 7.0]), "b": np.array([1.0, 2.0, 3.0]), "c": np.array([1.0, 2.0])}
    claims = [pd.Claim("a beats b", "a", "b"), pd.Claim("b beats a", "b", "a"), pd.Claim("a beats c", "a", "c")]
    text = pd._verdicts([], claims, score, "AUC")
    assert "| a beats b | 1.00 [1.00, 1.00] | 3 / 3 | agrees |" in text
    assert "| b beats a | 0.00 [0.00, 0.00] | 3 / 3 | disagrees |" in text
    from mpc_bridge.metrics import false_positive_rate

    rate = false_positive_rate(score["a"], score["b"])  # 3 against 3, no ties: the rule's chance rate there
    assert "too few runs" in text and f"{100 * rate:.1f}% at 3/3 seeds (2 claims)" in text
    assert f"Among these 2 claims that predicts {2 * rate:.1f} chance verdicts; 2 read a difference" in text
    assert "Chance" not in pd._verdicts([], claims[2:], score, "AUC")  # no claim tested: no chance line
    # the grid plans 5 runs of a (2 not finished) and 3 of b: both claims on a are read as of now, marked interim
    grid = [{"method": "a", "status": "done"}] * 3 + [{"method": "a", "status": "not finished"}] * 2 + \
        [{"method": "b", "status": "done"}] * 3
    text = pd._verdicts(grid, claims[:2], score, "AUC")
    assert "| a beats b | 1.00 [1.00, 1.00] | 3 / 3 | agrees (interim: 3/3 of 5/3 seeds) |" in text
    assert "| b beats a | 0.00 [0.00, 0.00] | 3 / 3 | disagrees (interim: 3/3 of 3/5 seeds) |" in text
    assert "2 of 2 claims are interim." in text
    assert "interim" not in pd._verdicts(grid[:3] + grid[5:], claims[:2], score, "AUC")


def test_uav_flights_table_marks_a_verdict_on_fewer_seeds_than_planned_interim(tmp_path):
    """3 of 5 planned DDPG runs flew (returns -10, -11, -12 against a constant action's -30 on every scenario):
    'beats the constant action?' reads agrees as of now, marked interim; with the 2 unfinished runs gone, unmarked."""
    from mpc_bridge.io import write_csv

    def flights(folder, ret):
        folder.mkdir(parents=True)
        rows = [{"stage": "final", "scenario": s, "success": 1, "collisions": 0, "return": ret, "path_length": 10.0,
                 "time_to_goal": 5.0} for s in (*range(20), "test")]
        write_csv(folder / "flights.csv", rows, list(rows[0]))
        return str(folder)

    const = {"method": "constant action [1.0, 1.0, 1.0]", "status": "done", "seed": "",
             "folder": flights(tmp_path / "const", -30.0)}
    done = [{"method": "DDPG (paper)", "status": "done", "seed": 100 + i, "folder": flights(tmp_path / f"d{i}", r)}
            for i, r in enumerate((-10.0, -11.0, -12.0))]
    todo = [{"method": "DDPG (paper)", "status": "not finished", "seed": s, "folder": str(tmp_path / f"t{s}")}
            for s in (103, 104)]
    text = pd._uav_section([], [const, *done, *todo], tmp_path)
    line = next(ln for ln in text.splitlines() if ln.startswith("| DDPG (paper) |"))
    assert "| agrees (interim: 3 of 5 seeds) |" in line and "1 rows are interim." in text
    assert "interim" not in pd._uav_section([], [const, *done], tmp_path)
