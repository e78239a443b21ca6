"""The ``safety-filter`` study (issue 28 part 4): its grid, and its report on two tiny real runs.

One cheap test: two 150-step runs on the from_control mass (with and without the filter) through the run store's
job kind, then the study's report over them. What is asserted is what a report must never get wrong: the counts
in ``safety.csv`` are the runs' own CSV totals, the seeds are from 100, and the figures exist.
"""

from __future__ import annotations

import numpy as np

from mpc_bridge.io import read_csv
from studies import safety_filter as sfs
from studies.jobs import job_kind
from studies.spec import STUDIES
from studies.store import RunStore


def test_grid_and_report_on_two_tiny_runs(tmp_path):
    assert "safety-filter" in STUDIES
    quick = sfs.build(True, None)
    assert len(quick) == 3 * 2 * 4 and {s.options["train"]["seed"] for s in quick} == {100}
    full = sfs.build(False, None)
    assert len(full) == (5 + 4 + 4) * 4 * 5 and min(s.options["train"]["seed"] for s in full) == 100
    store = RunStore(tmp_path / "runs")
    runs = []
    for filtered in (False, True):
        spec = next(s for s in quick if s.options["base_env"] == sfs.MASS and s.options["mismatch"] == "nominal"
                    and s.options["train"]["algo"] == "ddpg" and s.options["filtered"] == filtered)
        train = {**spec.options["train"], "steps": 150, "eval_every": 150, "eval_episodes": 1}
        spec = type(spec)(spec.kind, {**spec.options, "train": train})
        entry = store.entry(spec)
        entry.folder.mkdir(parents=True)
        job_kind(spec.kind).run(entry.options, entry.folder)
        runs.append({**entry.tags, "status": "done", "folder": str(entry.folder)})
    text = sfs.report([], runs, tmp_path)
    rows = read_csv(tmp_path / "safety.csv")
    assert [r["arm"] for r in rows] == ["DDPG", "DDPG + filter"]
    for r, run in zip(rows, runs, strict=True):
        eps = read_csv(run["folder"] + "/episodes.csv")
        assert int(r["train_violations"]) == sum(int(e["violations"]) for e in eps)
        assert int(r["train_interventions"]) == sum(int(e["interventions"]) for e in eps)
    assert int(rows[0]["train_interventions"]) == 0 and float(rows[0]["filter_ms_per_step"]) == 0.0
    assert int(rows[1]["train_violations"]) == 0 and int(rows[1]["train_interventions"]) > 0
    assert np.isfinite(float(rows[1]["final_return"]))
    assert "| safety/BoundedMass-v0 | nominal | DDPG + filter | 1 |" in text
    for png in ("violations_vs_steps.png", "return_vs_violations.png"):
        assert (tmp_path / png).stat().st_size > 10_000
    # three seeds a side (copies of the two runs, each its own folder) and two planned seeds still to come: the
    # 'drop >= 10x' verdict is read as of now and marked interim; with nothing to come it stands unmarked
    import shutil

    copies, planned = [], []
    for run in runs:
        for seed in (100, 101, 102):
            folder = tmp_path / "copies" / f"{run['arm']}-{seed}".replace(" ", "_")
            shutil.copytree(run["folder"], folder)
            copies.append({**run, "seed": seed, "folder": str(folder)})
        planned += [{**run, "seed": seed, "status": "not finished"} for seed in (103, 104)]
    tv = [int(r["train_violations"]) for r in rows]
    text = sfs.report([], copies + planned, tmp_path / "interim")
    line = next(ln for ln in text.splitlines() if ln.startswith("| safety/BoundedMass-v0 | nominal | DDPG + filter"))
    assert tv[0] > 0  # the unfiltered run violated (the reward pushes against the bound): a verdict is read
    assert "(interim: 3/3 of 5/5 seeds) |" in line and "1 'drop >= 10x' verdicts are interim." in text
    done = sfs.report([], copies, tmp_path / "final")
    assert "interim" not in done
