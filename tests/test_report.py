"""The study report (``studies.report``) on a synthetic run store, every number against a hand computation.

Fake evaluation curves are written straight into a temporary run store (no training): 2 methods x 2 buffer
sizes x 3 seeds on CartPole-v1 (threshold 475), one run of an env without a threshold, a failed and an
unfinished run whose curves would change every number if they counted. The expected first hold, first reach,
AUC and final return of each curve are worked out by hand below; the across-seed numbers come from numpy /
scipy and from closed forms of the bootstrap on three runs (see :func:`test_summary_table_matches_hand_computation`).
"""

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from mpc_bridge.io import read_csv, write_csv
from studies.jobs import EVAL_COLUMNS, JOBS, register_job
from studies.report import RESULT_COLUMNS, write_report
from studies.spec import RunSpec, Study
from studies.store import RunStore

ENV, NO_THRESHOLD = "CartPole-v1", "mpc_bridge/UAVObstacle-v0"
STEPS = [0, 1000, 2000, 3000, 4000]
EPISODES = [0, 40, 70, 90, 100]

# (method, buffer, seed) -> (returns at STEPS, first reach, first hold, auc, final), by hand (threshold 475; five
# evaluations, so a hold spans at least the last 3 of them, SPEC 8)
CURVES = {
    ("base", "", 100): ([10, 200, 480, 300, 490], 2000, None, 1480 / 5, 490),  # above at the last one only: at the end
    ("base", "", 101): ([10, 100, 200, 300, 400], None, None, 1010 / 5, 400),  # never
    ("base", "", 102): ([20, 480, 490, 500, 500], 1000, 1000, 1990 / 5, 500),
    ("mpc", "", 100): ([500, 500, 500, 500, 500], 0, 0, 500, 500),  # holds from the first evaluation
    ("mpc", "", 101): ([100, 475, 475, 476, 500], 1000, 1000, 2026 / 5, 500),  # ties at the threshold hold
    ("mpc", "", 102): ([100, 480, 470, 480, 480], 1000, None, 2010 / 5, 480),  # a dip, then 2 above: at the end
    ("base", 5000, 100): ([400] * 5, None, None, 400, 400),
    ("base", 5000, 101): ([300] * 5, None, None, 300, 300),
    ("base", 5000, 102): ([450] * 5, None, None, 450, 450),
    ("mpc", 5000, 100): ([350] * 5, None, None, 350, 350),
    ("mpc", 5000, 101): ([420] * 5, None, None, 420, 420),
    ("mpc", 5000, 102): ([480] * 5, 0, 0, 480, 480),
}
AT_END = {("base", "", 100), ("mpc", "", 102)}
"""The runs above the threshold at their end for fewer than 3 evaluations: reached at the end, not held."""


def _tags(options):
    return {"env": options["env_id"], "method": options["algo"], "horizon": options.get("horizon", ""),
            "model": "", "buffer_size": options.get("buffer_size", ""), "seed": options["seed"]}


def _never_run(options, folder):  # the runs are written by hand; nothing executes them
    raise AssertionError("not executed")


@pytest.fixture(scope="module", autouse=True)
def fake_kind():
    """A job kind for hand-written run folders, registered for this module only."""
    register_job("fake-curve", _never_run, tags=_tags)
    yield
    JOBS.pop("fake-curve", None)


def _spec(method, buffer, seed, env=ENV):
    options = {"env_id": env, "algo": method, "seed": seed}
    if buffer != "":
        options["buffer_size"] = buffer
    if method == "mpc":
        options["horizon"] = 2
    return RunSpec("fake-curve", options)


def _write(store, spec, returns, *, state="done"):
    run = store.entry(spec)
    store.claim(run)
    write_csv(run.folder / "eval.csv",
              [{"step": s, "episode": e, "eval_return_mean": r, "eval_return_std": 1.0}
               for s, e, r in zip(STEPS, EPISODES, returns)], EVAL_COLUMNS)
    if state == "done":
        store.finish(run, {})
    elif state == "failed":
        store.record_failure(run, "RuntimeError: boom")
    return run


def _store(tmp_path, seeds=(100, 101, 102), extra=True):
    store = RunStore(tmp_path / "runs")
    specs = []
    for (method, buffer, seed), (returns, *_) in CURVES.items():
        spec = _spec(method, buffer, seed - 100 + seeds[0])
        _write(store, spec, returns)
        specs.append(spec)
    if extra:
        specs.append(_spec("ref", "", seeds[0], env=NO_THRESHOLD))
        _write(store, specs[-1], [-30, -20, -10, -10, -10])
        # a failed and an unfinished run of "mpc": curves at 0 that would drag every mpc number down
        specs.append(_spec("mpc", "", 103))
        _write(store, specs[-1], [0] * 5, state="failed")
        specs.append(_spec("mpc", "", 104))
        _write(store, specs[-1], [0] * 5, state="partial")
    return store, specs


def _table(text):
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    return [dict(zip(head, (c.strip() for c in ln.strip("|").split("|")))) for ln in lines[1:]
            if not ln.startswith("|---")]


def _row(table, env, method, buffer):
    (row,) = [r for r in table if r["env"] == env and r["method"] == method and r["buffer"] == buffer]
    return row


def _g(v):
    return "never" if v is None else f"{float(v):.4g}"


def _median_never_last(values):
    ranked = sorted(math.inf if v is None else v for v in values)
    m = float(np.median(ranked))
    return None if math.isinf(m) else m


@pytest.fixture(scope="module")
def step_report(fake_kind, tmp_path_factory):
    """The step-axis report of the full synthetic store, written once for the tests that read it."""
    return _report(tmp_path_factory.mktemp("report"))


def _report(tmp_path, x_axis="step", **kwargs):
    store, specs = _store(tmp_path, **kwargs)
    study = Study("synthetic", "two methods, two buffers, three seeds", lambda q, n, f: specs, x_axis=x_axis,
                  baselines={"mpc": "base"})
    entries = [store.entry(s) for s in specs]
    folder = tmp_path / "study"
    failed = write_report(study, entries, store, folder)
    return folder, failed, entries


def test_results_csv_is_tidy_and_holds_only_done_runs(step_report):
    folder, failed, entries = step_report
    rows = read_csv(folder / "results.csv")
    assert list(rows[0]) == list(RESULT_COLUMNS)
    assert len(rows) == (len(CURVES) + 1) * len(STEPS)  # one row per done run x evaluation point
    keys = [(r["env"], r["method"], r["buffer_size"], r["seed"], r["step"]) for r in rows]
    assert len(set(keys)) == len(keys)
    for (method, buffer, seed), (returns, *_) in CURVES.items():
        got = [(int(r["step"]), int(r["episode"]), float(r["eval_return"])) for r in rows
               if r["method"] == method and r["buffer_size"] == str(buffer) and r["seed"] == str(seed)]
        assert got == list(zip(STEPS, EPISODES, map(float, returns)))
    assert {r["seed"] for r in rows} == {"100", "101", "102"}  # the failed (103) and unfinished (104) runs: out
    status = {r["seed"]: r["status"] for r in read_csv(folder / "runs.csv") if r["method"] == "mpc"}
    assert status == {"100": "done", "101": "done", "102": "done", "103": "failed", "104": "not finished"}
    assert list(failed) == [entries[-2].name] and "boom" in failed[entries[-2].name]
    summary = (folder / "summary.md").read_text()
    assert "## Failed runs" in summary and "## Unfinished runs" in summary
    assert "Runs: 13 of 15 done" in summary and "DEVELOPMENT" not in summary


def test_runs_csv_metrics_match_hand_computation(step_report):
    folder, _, _ = step_report
    runs = {(r["method"], r["buffer_size"], int(r["seed"])): r for r in read_csv(folder / "runs.csv")
            if r["status"] == "done" and r["env"] == ENV}
    assert len(runs) == len(CURVES)
    for (method, buffer, seed), (returns, reach, hold, auc, final) in CURVES.items():
        r = runs[(method, str(buffer), seed)]
        for col, want in (("first_reach", reach), ("first_hold", hold)):
            assert (math.isnan(float(r[col])) if want is None else float(r[col]) == want), (method, buffer, seed, col)
        assert float(r["reached_end"]) == float((method, buffer, seed) in AT_END)
        assert float(r["auc"]) == pytest.approx(auc) == pytest.approx(np.mean(returns))
        assert float(r["final"]) == final and float(r["threshold"]) == 475.0


def test_summary_table_matches_hand_computation(step_report):
    folder, _, _ = step_report
    table = _table((folder / "summary.md").read_text())
    assert len(table) == 5  # 4 CartPole configurations and the reference row
    for method, buffer in itertools.product(("base", "mpc"), ("", 5000)):
        runs = [v for k, v in CURVES.items() if k[:2] == (method, buffer)]
        row = _row(table, ENV, method, str(buffer) if buffer else "preset")
        assert row["seeds"] == "3"
        holds = [c[2] for c in runs]
        got = [c for c in holds if c is not None]
        rng = f" [{_g(min(got))}, {_g(max(got))}]" if got else ""
        assert row["first hold (steps): median [min, max]"] == _g(_median_never_last(holds)) + rng
        assert row["never held"] == f"{holds.count(None)}/3"
        assert row["reached at the end"] == f"{sum(k[:2] == (method, buffer) for k in AT_END)}/3"
        assert row["first reach: median"] == _g(_median_never_last([c[1] for c in runs]))
        # IQM of three runs is their mean (scipy's 25% trimmed mean cuts none of three); its percentile
        # bootstrap interval on three runs is [min, max]: the all-lowest resample has probability 1/27 > 2.5%
        aucs = np.array([c[3] for c in runs])
        assert stats.trim_mean(aucs, 0.25) == pytest.approx(aucs.mean())
        assert row["AUC: IQM [95% CI]"] == f"{aucs.mean():.4g} [{aucs.min():.4g}, {aucs.max():.4g}]"
        assert row["final: median"] == _g(np.median([c[4] for c in runs]))

    # mpc at the preset buffer against base at the preset buffer: every mpc AUC above every base one
    row = _row(table, ENV, "mpc", "preset")
    assert row["baseline"] == "base"
    assert row["first hold / baseline's"] == "—"  # medians 1000 (0, 1000, never) / never (never, never, 1000)
    # the failed (103) and unfinished (104) mpc runs are planned seeds: the verdict is interim until they are done
    assert row["P(AUC > baseline) [95% CI]"] == "1.00 [1.00, 1.00]"
    assert row["AUC better?"] == "agrees (interim: 3/3 of 5/3 seeds)"
    # mpc at 5000 against base at 5000 (same buffer first), not base at the preset buffer (which gives 8/9)
    row = _row(table, ENV, "mpc", "5000")
    assert row["baseline"] == "base buffer 5000"
    assert row["first hold / baseline's"] == "—"  # both medians never
    x, y = np.array([350.0, 420.0, 480.0]), np.array([400.0, 300.0, 450.0])
    wins = np.mean([(a > b) + 0.5 * (a == b) for a, b in itertools.product(x, y)])  # P(X > Y), X the method
    assert wins == pytest.approx(6 / 9)
    p, lo, hi = (float(v) for v in row["P(AUC > baseline) [95% CI]"].replace("[", "").replace("]", "")
                 .replace(",", "").split())
    assert p == pytest.approx(wins, abs=0.005) and 0.0 <= lo <= 0.23 and hi == 1.0  # see the exact law below
    assert row["AUC better?"] == "inconclusive"
    from mpc_bridge.metrics import false_positive_rate, seeds_needed

    assert row["seeds to settle"] == f"{seeds_needed(x, y):.0f} a side"  # 80% power at P 0.67: tens of seeds
    assert _row(table, ENV, "mpc", "preset")["seeds to settle"] == "—"  # settled
    summary = (folder / "summary.md").read_text()
    rate = false_positive_rate(x, y)  # 3 against 3 without ties: every 3/3 comparison's rate
    assert f"{100 * rate:.1f}% at 3/3 seeds (2 comparisons with a baseline)" in summary
    assert f"predicts {2 * rate:.1f} chance verdicts; 1 read a difference" in summary
    # the exact bootstrap law of P over the 27 x 27 resamples: below 0.5 with probability 0.22, 1 with 0.14
    law = [np.mean([(a > b) + 0.5 * (a == b) for a, b in itertools.product(x[list(i)], y[list(j)])])
           for i in itertools.product(range(3), repeat=3) for j in itertools.product(range(3), repeat=3)]
    assert np.mean(np.array(law) < 0.5) > 0.025 and np.mean(np.array(law) == 1.0) > 0.025
    assert _row(table, ENV, "base", "preset")["baseline"] == "—"  # a baseline has no baseline


def test_env_without_threshold_reports_no_hold_and_no_reach(step_report):
    # The reported bug: "no threshold" in the first-hold cell, yet "never held 1/1" and "first reach: never" next
    # to it (paper-uav's summary, every row): without a threshold no run can hold or reach, so those say "—".
    folder, _, _ = step_report
    row = _row(_table((folder / "summary.md").read_text()), NO_THRESHOLD, "ref", "preset")
    assert row["first hold (steps): median [min, max]"] == "no threshold"
    assert row["never held"] == "—" and row["first reach: median"] == "—"
    assert row["AUC: IQM [95% CI]"] == "-16 [-16, -16]" and row["final: median"] == "-10"


def test_episode_axis_counts_episodes(tmp_path):
    folder, _, _ = _report(tmp_path, x_axis="episode", extra=False)
    table = _table((folder / "summary.md").read_text())
    ep = dict(zip(STEPS, EPISODES))
    row = _row(table, ENV, "mpc", "preset")  # holds at steps 0, 1000, never -> episodes 0, 40, never
    assert row["first hold (episodes): median [min, max]"] == f"{ep[1000]} [{ep[0]}, {ep[1000]}]"
    row = _row(table, ENV, "mpc", "5000")  # holds at step 0 on one seed of three, its baseline's never
    assert row["first hold (episodes): median [min, max]"] == f"never [{ep[0]}, {ep[0]}]"


def test_development_seeds_are_marked_whatever_the_caller_says(tmp_path):
    # write_report(development=False) on seeds below 100 used to print a plain results table
    folder, _, _ = _report(tmp_path, seeds=(0, 1, 2), extra=False)
    summary = (folder / "summary.md").read_text()
    assert "**DEVELOPMENT: seeds below 100 (0..)" in summary


def test_figure_panels_group_each_method_with_its_baseline():
    from studies.report import MAX_CURVES, panels

    env = "Pendulum-v1"
    k = {name: (env, m, h, "", b) for name, m, h, b in (
        ("ddpg", "DDPG", "", ""), ("n2", "DDPG-MPC N=2", 2, ""), ("n3", "DDPG-MPC N=3", 3, ""),
        ("ddpg5k", "DDPG", "", 5000), ("n25k", "DDPG-MPC N=2", 2, 5000), ("n35k", "DDPG-MPC N=3", 3, 5000),
        ("sb3", "SB3 DDPG", "", ""), ("td3", "SB3 TD3", "", ""))}
    base = {"DDPG-MPC N=2": "DDPG", "DDPG-MPC N=3": "DDPG"}
    got = panels(list(k.values()), base)
    assert got == [[k["ddpg"], k["n2"], k["n3"]], [k["ddpg5k"], k["n25k"], k["n35k"]],
                   [k["ddpg"], k["sb3"], k["td3"]]]
    # past MAX_CURVES members the baseline opens another panel; without baselines: grid order in fives
    many = [(env, "B", "", "", "")] + [(env, f"M{i}", "", "", "") for i in range(6)]
    got = panels(many, {f"M{i}": "B" for i in range(6)})
    assert [len(p) for p in got] == [MAX_CURVES, 3] and all(p[0] == many[0] for p in got)
    assert panels(many) == [many[:5], many[5:]]
    assert all(len(p) <= MAX_CURVES for p in got)


def test_panel_colours_black_the_baseline_only_where_it_is_one_and_never_repeat_within_a_panel():
    """Cliff Walking's shape: dyna-mpc N=2 is compared against dyna-q and is itself the baseline of its ablations
    (every curve of the 'against dyna-q' panel was black when black followed a key into every panel)."""
    from studies.report import panel_colors, panels

    env = "CliffWalking-v1"
    k = {m: (env, m, "", "", "") for m in ("dyna-q", "N2", "N3", "N2 one-step", "N3 one-step", "n-step")}
    base = {"N2": "dyna-q", "N3": "dyna-q", "N2 one-step": "N2", "N3 one-step": "N3"}
    keys = list(k.values())
    grid = panels(keys, base)
    assert grid[:3] == [[k["dyna-q"], k["N2"], k["N3"]], [k["N2"], k["N2 one-step"]], [k["N3"], k["N3 one-step"]]]
    colours = panel_colors(grid, keys, base)
    assert colours[0][k["dyna-q"]] is None and colours[1][k["N2"]] is None and colours[2][k["N3"]] is None
    for panel, colour in zip(grid, colours):
        assert len(set(colour.values())) == len(panel), (panel, colour)  # distinct within the panel
    assert colours[0][k["N2"]] is not None and colours[0][k["N3"]] is not None
    # the reference panel ('the others') draws its reference, dyna-q, black too; without baselines nothing is black
    assert grid[3] == [k["dyna-q"], k["n-step"]] and colours[3][k["dyna-q"]] is None
    plain = panels(keys)
    assert all(c is not None for colour in panel_colors(plain, keys, None) for c in colour.values())


def test_baseline_of_pairs_a_lone_baseline_whatever_its_buffer_else_the_same_buffer_else_the_preset():
    from studies.report import baseline_of

    base = ("E", "DDPG (paper)", "", "", 10000)
    half = ("E", "MPC half", 2, "joint", 5000)
    # the paper's pairing: DDPG at 1e4 against DDPG-MPC at half the buffer, one DDPG configuration on the env
    assert baseline_of(half, [base, half], {"MPC half": "DDPG (paper)"}) == base
    assert baseline_of(half, [base, half], {}) is None
    preset, small = ("E", "DDPG", "", "", ""), ("E", "DDPG", "", "", 5000)
    mpc_small, mpc_other = ("E", "MPC", 2, "separate", 5000), ("E", "MPC", 2, "separate", 7000)
    keys = [preset, small, mpc_small, mpc_other]
    assert baseline_of(mpc_small, keys, {"MPC": "DDPG"}) == small  # several: the same buffer
    assert baseline_of(mpc_other, keys, {"MPC": "DDPG"}) == preset  # no same buffer: the preset's
    assert baseline_of(("F", "MPC", 2, "separate", 5000), keys, {"MPC": "DDPG"}) is None  # another env


def _capture_figures(monkeypatch):
    """The figures the report closes, in order (it closes each one after saving it)."""
    import matplotlib.pyplot as plt

    figs = []
    close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: (figs.append(fig), close(fig)))
    return figs


def test_a_controller_evaluated_once_is_a_reference_line_not_an_empty_legend_entry(tmp_path, monkeypatch):
    """A reference (one evaluation, e.g. the UAV's constant action) is drawn as a horizontal line at its median
    over the seeds; every legend entry of the figure has a line that is drawn."""
    store = RunStore(tmp_path / "runs")
    specs = [_spec("base", "", s) for s in (100, 101)]
    for spec in specs:
        _write(store, spec, [10, 20, 30, 40, 50])
    for seed, value in ((100, 300.0), (101, 320.0)):
        specs.append(_spec("ref", "", seed))
        run = store.entry(specs[-1])
        store.claim(run)
        write_csv(run.folder / "eval.csv", [{"step": 0, "episode": 0, "eval_return_mean": value,
                                             "eval_return_std": 0.0}], EVAL_COLUMNS)
        store.finish(run, {})
    figs = _capture_figures(monkeypatch)
    write_report(Study("refs", "a learner and a reference", lambda q, n, f: specs), [store.entry(s) for s in specs],
                 store, tmp_path / "study")
    (ax,) = [a for a in figs[0].axes if a.get_visible()]
    handles, labels = ax.get_legend_handles_labels()
    assert len(labels) == 2
    ref = [h for h, lab in zip(handles, labels) if lab.startswith("ref")]
    assert len(ref) == 1 and list(ref[0].get_ydata()) == [310.0, 310.0]  # axhline at the median of 300 and 320
    assert "reference" in labels[labels.index(ref[0].get_label())]
    learner = [h for h in handles if h is not ref[0]][0]
    assert list(learner.get_ydata()) == [10, 20, 30, 40, 50]


def test_a_curve_identical_to_one_drawn_before_is_dashed_and_names_its_twin(tmp_path, monkeypatch):
    """Two configurations with the same numbers on every seed (a gate that never opened) would hide one under the
    other: the later one is dashed and its legend says whose curve it repeats; a different one is not marked."""
    store = RunStore(tmp_path / "runs")
    specs = []
    for (method, buffer), returns in ((("base", ""), [1, 2, 3, 4, 5]), (("mpc", ""), [5, 6, 7, 8, 9]),
                                      (("mpc", 5000), [5, 6, 7, 8, 9])):
        for seed in (100, 101):
            specs.append(_spec(method, buffer, seed))
            _write(store, specs[-1], returns)
    figs = _capture_figures(monkeypatch)
    write_report(Study("twins", "two identical", lambda q, n, f: specs, baselines={"mpc": "base"}),
                 [store.entry(s) for s in specs], store, tmp_path / "study")
    (ax,) = [a for a in figs[0].axes if a.get_visible()]
    handles, labels = ax.get_legend_handles_labels()
    marked = [(h, lab) for h, lab in zip(handles, labels) if "identical to" in lab]
    assert len(marked) == 1 and marked[0][0].get_linestyle() == "--"
    assert marked[0][1].startswith("mpc buffer 5000") and marked[0][1].endswith("; identical to mpc)")


def test_first_hold_figure_puts_never_at_each_configurations_own_budget(tmp_path, monkeypatch):
    """Configurations with different budgets on one env: a run that never held is marked at the end of its own
    budget (not the longest one's), and the labels name each configured budget (from the run's options)."""
    store = RunStore(tmp_path / "runs")
    specs = [RunSpec("fake-curve", {**_spec(m, "", 100).options, "steps": n}) for m, n in (("base", 4000),
                                                                                          ("mpc", 2000))]
    _write(store, specs[0], [10, 20, 30, 40, 50])  # never reaches 475, budget 4000
    run = store.entry(specs[1])
    store.claim(run)
    write_csv(run.folder / "eval.csv", [{"step": s, "episode": s // 100, "eval_return_mean": 10, "eval_return_std": 0}
                                        for s in (0, 1000, 2000)], EVAL_COLUMNS)  # never, budget 2000
    store.finish(run, {})
    figs = _capture_figures(monkeypatch)
    write_report(Study("budgets", "two budgets", lambda q, n, f: specs), [store.entry(s) for s in specs], store,
                 tmp_path / "study")
    assert len(figs) == 1 and not (tmp_path / "study" / f"{ENV}_first_hold.png").exists()  # all never: no figure
    specs.append(RunSpec("fake-curve", {**_spec("ref", "", 100).options, "steps": 4000}))
    _write(store, specs[-1], [500] * 5)  # holds from step 0: now the figure says something
    figs.clear()
    write_report(Study("budgets", "two budgets", lambda q, n, f: specs), [store.entry(s) for s in specs], store,
                 tmp_path / "study")
    ax = figs[1].axes[0]  # the first-hold figure follows the curves
    never = [ln for ln in ax.get_lines() if ln.get_marker() == ">"]
    assert sorted(float(ln.get_xdata()[0]) for ln in never) == [2000.0, 4000.0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["base [4000 steps]", "mpc [2000 steps]", "ref [4000 steps]"]


def test_aligned_curves_hold_each_run_on_the_common_range():
    from studies.report import aligned_curves

    # two episode-budgeted runs that evaluated at different env steps
    a = [{"step": 0, "eval_return": 1.0}, {"step": 100, "eval_return": 2.0}, {"step": 250, "eval_return": 3.0}]
    b = [{"step": 40, "eval_return": 10.0}, {"step": 180, "eval_return": 20.0}, {"step": 300, "eval_return": 30.0}]
    xs, curves = aligned_curves([a, b])
    # common range [40, 250]: run a holds 1 until 100, 2 until 250; run b holds 10 until 180
    assert xs == [40.0, 100.0, 180.0, 250.0]
    np.testing.assert_array_equal(curves, [[1.0, 2.0, 2.0, 3.0], [10.0, 10.0, 20.0, 20.0]])
    # a median over the aligned runs has no gaps (the union with gaps had a single seed at 0, 40, 250 and 300)
    assert not np.isnan(np.median(curves, axis=0)).any()


def test_aligned_curves_keep_shared_grids_and_refuse_empty_runs():
    from studies.report import aligned_curves

    a = [{"step": s, "eval_return": float(s)} for s in (0, 500, 1000)]
    b = [{"step": s, "eval_return": -float(s)} for s in (1000, 0, 500)]
    xs, curves = aligned_curves([a, b])
    assert xs == [0.0, 500.0, 1000.0]
    np.testing.assert_array_equal(curves, [[0, 500, 1000], [0, -500, -1000]])
    # disjoint ranges: the union, each run NaN outside its own range
    xs, curves = aligned_curves([a, [{"step": 2000, "eval_return": 7.0}]])
    assert xs == [0.0, 500.0, 1000.0, 2000.0]
    np.testing.assert_array_equal(curves[1], [np.nan, np.nan, np.nan, 7.0])
    with pytest.raises(ValueError, match="points"):
        aligned_curves([a, []])


def test_a_report_names_the_machines_of_its_runs(tmp_path):
    """SPEC 8 provenance: the summary lists each machine its done runs ran on, with the count."""
    import json
    from types import SimpleNamespace

    from mpc_bridge.machine import machine_info, machine_label
    from studies.report import _machines

    runs = []
    for k, info in enumerate((machine_info(), machine_info(), None)):
        folder = tmp_path / f"run{k}"
        folder.mkdir()
        (folder / "summary.json").write_text(json.dumps({"wall_time_s": 1.0, **({"machine": info} if info else {})}))
        runs.append({"status": "done", "_run": SimpleNamespace(folder=folder)})
    runs.append({"status": "failed", "_run": SimpleNamespace(folder=tmp_path / "missing")})
    text = _machines(runs)
    assert f"{machine_label(machine_info())} (2)" in text and "not recorded" in text and text.endswith("(1).")


def test_no_verdict_from_fewer_than_three_seeds_a_side_and_labels_with_a_pipe_keep_their_cell():
    """One seed against one: P's bootstrap interval is [1, 1] when the one run beats the other (a 100% chance rate),
    so the table gives no verdict and leaves the pair out of its chance count; with 3 a side it reads one."""
    from studies.report import _markdown, summary_rows

    def run(method, seed, auc):
        m = {"first_hold": float("nan"), "reached_end": 0.0, "first_reach": float("nan"), "auc": auc, "final": auc}
        return {"status": "done", "env": "E", "method": method, "horizon": "", "model": "", "buffer_size": "",
                "seed": seed, "threshold": None, "_m": m}

    one = [run("base | nominal", 100, 1.0), run("mpc | nominal", 100, 2.0)]
    table = summary_rows(one, baselines={"mpc | nominal": "base | nominal"})
    row = [r for r in table if r["method"] == "mpc | nominal"][0]
    assert row["p_better"] == (1.0, 1.0, 1.0) and "_pair" not in row
    text = _markdown(table, "step")
    line = [ln for ln in text.splitlines() if ln.startswith("| E | mpc")][0]
    assert "| too few seeds (1/1; a verdict needs 3 a side) |" in line and "Chance:" not in text
    assert line.count(" | ") == text.splitlines()[0].count(" | ")  # "mpc \| nominal" stays one cell
    three = [run(m, s, a + s) for m, a in (("base | nominal", 0.0), ("mpc | nominal", 10.0)) for s in (0, 1, 2)]
    row = [r for r in summary_rows(three, baselines={"mpc | nominal": "base | nominal"})
           if r["method"] == "mpc | nominal"][0]
    assert row["verdict"] == "agrees" and row["p_better"][0] == 1.0


def test_a_verdict_read_before_the_planned_seeds_is_marked_interim_and_the_summary_says_why():
    """4 of 6 planned seeds done against 5 of 5: the verdict (agrees: every mpc run beats every base run) is
    marked 'interim: 4/5 of 6/5 seeds' in its cell and the rule is stated under the table; once the sixth seed is
    done the same verdict stands unmarked. Unfinished runs (status 'not finished') are what the plan counts."""
    from studies.report import INTERIM_RULE, _markdown, summary_rows

    def run(method, seed, auc, status="done"):
        m = {"first_hold": float("nan"), "reached_end": 0.0, "first_reach": float("nan"), "auc": auc, "final": auc}
        return {"status": status, "env": "E", "method": method, "horizon": "", "model": "", "buffer_size": "",
                "seed": seed, "threshold": None, "_m": m if status == "done" else {}}

    base = [run("base", s, float(s)) for s in range(5)]
    mpc = [run("mpc", s, 10.0 + s, "done" if s < 4 else "not finished") for s in range(6)]
    table = summary_rows(base + mpc, baselines={"mpc": "base"})
    row = [r for r in table if r["method"] == "mpc"][0]
    assert row["verdict"] == "agrees" and row["interim"] == "interim: 4/5 of 6/5 seeds" and row["seeds"] == 4
    text = _markdown(table, "step")
    assert "| agrees (interim: 4/5 of 6/5 seeds) |" in text
    assert INTERIM_RULE in text and "1 of 1 comparisons are interim." in text
    done = base + [run("mpc", s, 10.0 + s) for s in range(6)]
    table = summary_rows(done, baselines={"mpc": "base"})
    row = [r for r in table if r["method"] == "mpc"][0]
    assert row["verdict"] == "agrees" and "interim" not in row
    assert "interim" not in _markdown(table, "step")


def test_a_return_axis_turns_symlog_only_when_a_band_reaches_far_below_the_typical_final_return(tmp_path,
                                                                                              monkeypatch):
    """Hand values: finals -30 and -20 (typical 25): a lower quartile of -200000 (8000x) makes the shared axis
    symlog, linear within 25, and says so in its label; a lower quartile of -1000 (40x < 50x) keeps it linear."""
    from studies.report import SYMLOG_SPAN, symlog_threshold

    assert SYMLOG_SPAN == 50.0
    assert symlog_threshold([-30.0, -20.0], [-200000.0, -25.0]) == 25.0
    assert symlog_threshold([-30.0, -20.0], [-1000.0, -25.0]) is None
    assert symlog_threshold([0.2, 0.1], [-60.0]) == 1.0  # the linear range is never below 1
    assert symlog_threshold([], []) is None and symlog_threshold([float("nan")], [-1e9]) is None

    for name, dip in (("wide", -200000.0), ("narrow", -1000.0)):
        store = RunStore(tmp_path / name / "runs")
        specs = [_spec("base", "", s) for s in (100, 101)]
        for spec in specs:
            _write(store, spec, [-50, dip, -40, -30, -30])
        figs = _capture_figures(monkeypatch)
        write_report(Study(f"axis-{name}", "a blow-up", lambda q, n, f, specs=specs: specs),
                     [store.entry(s) for s in specs], store, tmp_path / name / "study")
        (ax,) = [a for a in figs[0].axes if a.get_visible()]
        assert ax.get_yscale() == ("symlog" if name == "wide" else "linear")
        assert ("symlog, linear within ±30" in ax.get_ylabel()) == (name == "wide")
