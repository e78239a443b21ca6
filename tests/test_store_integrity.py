"""The run store under damage (issue 27, part 1): each done run's files are checksummed; every study call verifies
them; a missing, cut or malformed file makes the run "damaged", named in one line with the file, set aside (never
deleted) and recomputed by the same call; a report never aborts on a bad file nor drops a seed silently."""

import json
import random
import shutil
from pathlib import Path

import pytest

from mpc_bridge.io import check_file, read_csv
from studies.jobs import register_job
from studies.runner import RunsFailed, execute_runs, run_study, study_status
from studies.spec import RunSpec, Study, register_study
from studies.store import MANIFEST_FILE, RunStore

ENV = "CliffWalking-v1"
SEEDS = (100, 101)


def _spec(seed, algo="q-learning"):
    return RunSpec("train", {"env_id": ENV, "algo": algo, "episodes": 12, "seed": seed, "preset": "paper",
                             "overrides": {"checkpoint_every": 5}})


def _build(quick, n, first):
    return [_spec(seed) for seed in SEEDS]


register_study(Study("test-integrity", "two seeds of Q-learning", _build, x_axis="episode"))


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A study run once: its report's bytes and a copy of its store to damage."""
    root = tmp_path_factory.mktemp("made")
    folder = run_study("test-integrity", out=root, workers=1, log=lambda s: None)
    return root, (folder / "results.csv").read_bytes()


def _fresh(made, tmp_path):
    root, results = made
    shutil.copytree(root / "runs", tmp_path / "runs")
    store = RunStore(tmp_path / "runs")
    return store, store.entry(_spec(101)), results


def _rerun(tmp_path, **kw):
    lines = []
    kw.setdefault("workers", None if kw.get("report_only") else 1)
    folder = run_study("test-integrity", out=tmp_path, log=lines.append, **kw)
    return folder, lines


def test_every_done_run_records_a_checksum_of_each_file(made):
    root, _ = made
    store = RunStore(root / "runs")
    for seed in SEEDS:
        run = store.entry(_spec(seed))
        manifest = json.loads((run.folder / MANIFEST_FILE).read_text())
        assert manifest["format"] == 1
        names = set(manifest["files"])
        assert {"eval.csv", "episodes.csv", "config.json", "summary.json", "job.json"} <= names
        assert all(len(v["sha256"]) == 64 and v["bytes"] == (run.folder / n).stat().st_size
                   for n, v in manifest["files"].items())


DAMAGES = {
    "deleted eval.csv": lambda p: (p / "eval.csv").unlink(),
    "short row": lambda p: (p / "eval.csv").write_text(
        (p / "eval.csv").read_text().replace("\n", "\n3,3\n", 2).replace("\n3,3\n", "\n", 1)),
    "empty eval.csv": lambda p: (p / "eval.csv").write_text(""),
    "non-numeric eval.csv": lambda p: (p / "eval.csv").write_text("step,episode,eval_return_mean,eval_return_std\n"
                                                                  "a,b,c,d\n"),
    "summary cut": lambda p: (p / "summary.json").write_bytes((p / "summary.json").read_bytes()[:40]),
    "config changed": lambda p: (p / "config.json").write_text((p / "config.json").read_text() + " "),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_file_is_named_in_one_line_and_the_run_recomputed_by_the_same_call(made, tmp_path, damage):
    store, run, results = _fresh(made, tmp_path)
    DAMAGES[damage](run.folder)
    folder, lines = _rerun(tmp_path)  # exits normally: no RunsFailed
    named = [line for line in lines if line.startswith("damaged run")]
    assert len(named) == 1 and run.folder.name in named[0] and "recomputed now" in named[0]
    bad = "summary.json" if damage == "summary cut" else "config.json" if damage == "config changed" else "eval.csv"
    assert f": {bad} " in named[0] and "\n" not in named[0]
    assert any(line.startswith("[1/1] done") for line in lines)  # recomputed in this call
    assert (folder / "results.csv").read_bytes() == results  # both seeds, the same numbers
    assert {r["seed"] for r in read_csv(folder / "results.csv")} == {"100", "101"}
    aside = list((tmp_path / "runs" / ".damaged" / run.folder.name).glob("*"))
    assert len(aside) == 1 and (aside[0] / "summary.json").is_file()  # set aside, nothing deleted
    # the next call finds everything whole
    _, again = _rerun(tmp_path)
    assert not [line for line in again if line.startswith("damaged")] and "2 of 2 runs already done; 0 to run" in again


@pytest.mark.parametrize("name", ["eval.csv", "episodes.csv", "summary.json", "config.json", "job.json"])
def test_a_torn_write_at_a_random_byte_is_caught(made, tmp_path, name):
    store, run, results = _fresh(made, tmp_path)
    data = (run.folder / name).read_bytes()
    cut = random.Random(name).randrange(1, len(data) - 1)
    (run.folder / name).write_bytes(data[:cut])
    folder, lines = _rerun(tmp_path)
    named = [line for line in lines if line.startswith("damaged run")]
    assert len(named) == 1 and f": {name} " in named[0]
    if name == "job.json":  # the store's own record: rewritten, as the manifest's checksum proves it
        assert "rewritten from the run's identity" in named[0] and (run.folder / name).read_bytes() == data
    assert (folder / "results.csv").read_bytes() == results


def test_report_only_names_a_damaged_run_as_failed_and_never_aborts(made, tmp_path):
    store, run, results = _fresh(made, tmp_path)
    DAMAGES["short row"](run.folder)
    with pytest.raises(RunsFailed) as err:
        _rerun(tmp_path, report_only=True)
    assert len(err.value.failed) == 1 and run.folder.name in next(iter(err.value.failed))
    summary = (tmp_path / "test-integrity" / "summary.md").read_text()
    failed = summary.split("## Failed runs")[1]
    assert run.folder.name in failed and "damaged: eval.csv has " in failed and "manifest records" in failed
    assert [r["status"] for r in read_csv(tmp_path / "test-integrity" / "runs.csv")] == ["done", "failed"]
    assert (run.folder / "summary.json").is_file()  # report-only moves nothing
    before = sorted(p.name for p in run.folder.iterdir())
    rows = study_status("test-integrity", out=tmp_path)  # --status: verified, nothing written
    assert [r["state"] for r in rows] == ["done", "damaged"] and rows[1]["error"].startswith("damaged: eval.csv")
    assert sorted(p.name for p in run.folder.iterdir()) == before
    _, lines = _rerun(tmp_path)  # the same command without --report-only repairs it
    assert (tmp_path / "test-integrity" / "results.csv").read_bytes() == results


def test_a_legacy_run_without_a_manifest_is_checked_by_form_and_gets_one(made, tmp_path):
    store, run, results = _fresh(made, tmp_path)
    for seed in SEEDS:
        (store.entry(_spec(seed)).folder / MANIFEST_FILE).unlink()
    _, lines = _rerun(tmp_path)
    assert not [line for line in lines if line.startswith("damaged")]  # whole: not damaged, only recorded
    assert all((store.entry(_spec(s)).folder / MANIFEST_FILE).is_file() for s in SEEDS)
    # a legacy run whose eval.csv has a short row is damaged by its form
    (run.folder / MANIFEST_FILE).unlink()
    DAMAGES["short row"](run.folder)
    folder, lines = _rerun(tmp_path)
    named = [line for line in lines if line.startswith("damaged run")]
    assert len(named) == 1 and ": eval.csv row " in named[0] and "fields, the header 6" in named[0]
    assert (folder / "results.csv").read_bytes() == results
    (run.folder / MANIFEST_FILE).unlink()
    (run.folder / "eval.csv").unlink()  # a legacy run that lost its curve is damaged too, not "no curve"
    folder, lines = _rerun(tmp_path)
    assert any(line.startswith("damaged run") and ": eval.csv is missing" in line for line in lines)
    assert (folder / "results.csv").read_bytes() == results


def test_check_file_by_form(tmp_path):
    good = tmp_path / "eval.csv"
    good.write_text("step,episode,eval_return_mean,eval_return_std\n0,0,-1.5,0.0\n1,1,nan,0.0\n")
    assert check_file(good) is None
    for text, reason in [("", "is empty"), ("step,episode,eval_return_mean,eval_return_std\n", "has no rows"),
                         ("step,episode,eval_return_mean,eval_return_std\n0,0,1\n", "row 2 has 3 fields"),
                         ("step,episode,eval_return_mean\n0,0,1\n", "has no column 'eval_return_std'"),
                         ("step,episode,eval_return_mean,eval_return_std\n0,x,1,0\n", "'x' in the numeric column")]:
        good.write_text(text)
        assert reason in check_file(good)
    other = tmp_path / "episodes.csv"
    other.write_text("episode,method\n1,dqn\n")  # text is fine outside eval.csv's numeric columns
    assert check_file(other) is None
    (tmp_path / "x.json").write_text('{"a": ')
    assert "cannot be read" in check_file(tmp_path / "x.json")
    assert check_file(tmp_path / "absent.csv") == "is missing"


# --- a damaged run that another run reads -------------------------------------------------------------------------
def _make(options, folder):
    (Path(folder) / "out.txt").write_text(options["name"])
    n = len(options["name"])
    (Path(folder) / "eval.csv").write_text(f"step,episode,eval_return_mean,eval_return_std\n0,0,{n},0\n")
    return {"name": options["name"]}


def _use(options, folder):
    run = RunStore(Path(folder).parent).needed(RunSpec("test-int-make", options["need"]), "out.txt")
    (Path(folder) / "eval.csv").write_text("step,episode,eval_return_mean,eval_return_std\n"
                                           f"0,0,{len((run.folder / 'out.txt').read_text())},0\n")
    return {}


register_job("test-int-make", _make, tags=lambda o: {"method": o["name"], "seed": 100})
register_job("test-int-use", _use, needs=lambda o: [(RunSpec("test-int-make", o["need"]), ("out.txt",))],
             tags=lambda o: {"method": "use", "seed": 100})


def test_a_damaged_run_that_another_reads_is_recomputed_before_it(tmp_path):
    make = RunSpec("test-int-make", {"name": "abc"})
    use = RunSpec("test-int-use", {"need": {"name": "abc"}})
    store = RunStore(tmp_path)
    assert execute_runs([make, use], store, log=lambda s: None) == {}
    (store.entry(make).folder / "eval.csv").write_text("step,episode\n0\n")  # cut, and a short row
    shutil.rmtree(store.entry(use).folder)
    lines = []
    assert execute_runs([use], RunStore(tmp_path), log=lines.append) == {}  # only the user is asked for
    assert any(line.startswith("damaged run abc") and ": eval.csv " in line for line in lines)
    assert "and 1 run(s) that those need, not done in the store: run first" in lines
    assert check_file(store.entry(make).folder / "eval.csv") is None and store.state(store.entry(use)) == "done"


def test_a_pickle_checkpoint_of_an_earlier_version_in_a_store_is_set_aside_unread(made, tmp_path):
    from test_safe_loading import crafted

    store, run, results = _fresh(made, tmp_path)
    (run.folder / "summary.json").unlink()  # an unfinished run of an earlier version, with its pickle checkpoint
    (run.folder / MANIFEST_FILE).unlink()
    marker = tmp_path / "marker"
    crafted(run.folder / "checkpoint.pkl", marker, "pickle")
    folder, lines = _rerun(tmp_path)
    named = [line for line in lines if "checkpoint.pkl" in line]
    assert len(named) == 1 and "is of an earlier version and never read" in named[0] and "starts afresh" in named[0]
    assert not marker.exists() and (folder / "results.csv").read_bytes() == results
    assert list((tmp_path / "runs" / ".damaged" / run.folder.name).glob("*/checkpoint.pkl"))
