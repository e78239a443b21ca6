"""Files load as data, never as code (issue 27, part 5): weights and checkpoints through
``torch.load(weights_only=True)``, tabular state as ``.npz`` with ``allow_pickle=False``. A crafted pickle whose
``__reduce__`` writes a marker file, placed as ``agent.pt``, as a deep and a tabular checkpoint and in a study's
store: no marker, one clear line naming the file, and the run recomputed where it can be."""

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from learned_mpc.options import TrainOptions
from learned_mpc.run import train
from learned_mpc.training import load_agent
from mpc_bridge.io import UnsafeFileError, load_tree, save_tree
from mpc_bridge.runs import NPZ, TORCH, RunKilled, check_run_file, load_torch, read_checkpoint
from studies.cli import main
from studies.jobs import register_job
from studies.runner import execute_runs
from studies.spec import RunSpec
from studies.store import MANIFEST_FILE, RunStore


class Payload:
    """Unpickling this runs ``exec``: it writes the marker file (what an attacker's shell command would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').write('ran')",)


def crafted(path, marker, form):
    """Write a malicious file at ``path``: a bare pickle, or a torch zip archive whose data.pkl holds the payload."""
    if form == "pickle":
        path.write_bytes(pickle.dumps({"agent": Payload(marker)}))
    else:
        torch.save({"format": 1, "algo": "dqn", "env_id": "CartPole-v1", "agent": Payload(marker)}, path)


def test_the_payload_really_runs_when_unpickled(tmp_path):
    # the control: read the unsafe way, the crafted file does run its code
    crafted(tmp_path / "evil.pt", tmp_path / "ran", "torch")
    torch.load(tmp_path / "evil.pt", weights_only=False)
    assert (tmp_path / "ran").read_text() == "ran"


TINY = {"hidden": [16], "model_hidden": [16], "batch_size": 16, "learning_starts": 100}


def deep(out, **kw):
    return TrainOptions(**{"env_id": "CartPole-v1", "algo": "dqn-mpc", "horizon": 2, "steps": 300, "seed": 100,
                           "eval_every": 150, "eval_episodes": 1, "quick": True, "out": out, "progress": False,
                           "overrides": {**TINY, "checkpoint_every": 100}, **kw})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("deep") / "run"
    train(deep(out))
    return out


def test_a_trained_agent_and_its_checkpoint_load_with_weights_only(trained, tmp_path):
    agent = load_agent(trained)
    assert agent.critic is not None
    blob = torch.load(trained / "agent.pt", weights_only=True)  # torch's own safe loader, nothing allowlisted
    assert {"algo", "env_id", "agent"} <= set(blob)
    with pytest.raises(RunKilled):
        train(deep(tmp_path / "k"), stop_after_checkpoints=1)
    envelope = read_checkpoint(tmp_path / "k" / "checkpoint.pt", TORCH)
    buffer = envelope["state"]["buffer"]
    assert any(isinstance(v, np.ndarray) for v in buffer.values())  # numpy state comes back as numpy
    torch.load(tmp_path / "k" / "checkpoint.pt", weights_only=True)  # the file itself is weights-only safe


@pytest.mark.parametrize("form", ["pickle", "torch"])
def test_a_crafted_agent_pt_is_refused_in_one_line_and_runs_nothing(trained, tmp_path, form):
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    marker = tmp_path / "marker"
    crafted(run / "agent.pt", marker, form)
    with pytest.raises(ValueError) as err:
        load_agent(run)
    assert not marker.exists()
    text = str(err.value)
    assert "\n" not in text and str(run / "agent.pt") in text
    if form == "torch":
        assert isinstance(err.value, UnsafeFileError) and "refused" in text
        assert "asks to run or build exec when read" in text
    assert not marker.exists()


@pytest.mark.parametrize("form", ["pickle", "torch"])
def test_a_crafted_deep_checkpoint_is_refused_in_one_line(tmp_path, capsys, form):
    out = tmp_path / "k"
    with pytest.raises(RunKilled):
        train(deep(out), stop_after_checkpoints=1)
    marker = tmp_path / "marker"
    crafted(out / "checkpoint.pt", marker, form)
    with pytest.raises(ValueError, match=r"checkpoint .*checkpoint.pt.*--no-resume") as err:
        train(deep(out))
    assert "\n" not in str(err.value) and not marker.exists()
    args = ["train", "--env", "CartPole-v1", "--algo", "dqn-mpc", "--horizon", "2", "--steps", "300", "--seed", "100",
            "--eval-every", "150", "--eval-episodes", "1", "--quick", "--no-progress", "--out", str(out)]
    args += [a for k, v in {**TINY, "checkpoint_every": 100}.items() for a in ("--set", f"{k}={v}")]
    assert main(args) == 2
    err_text = capsys.readouterr().err.strip()
    assert len(err_text.splitlines()) == 1 and "checkpoint.pt" in err_text and not marker.exists()


def tabular(out):
    return TrainOptions(env_id="CliffWalking-v1", algo="dyna-mpc", horizon=2, episodes=30, seed=101, out=out,
                        progress=False, overrides={"checkpoint_every": 10, "n_planning": 5})


def test_a_crafted_tabular_checkpoint_is_refused_and_a_legacy_pickle_is_never_read(tmp_path, capsys):
    out = tmp_path / "t"
    with pytest.raises(RunKilled):
        train(tabular(out), stop_after_checkpoints=1)
    marker = tmp_path / "marker"
    # an .npz whose member is a pickled object array: numpy would unpickle it only with allow_pickle=True
    np.savez(out / "checkpoint.npz", __tree__=np.array([Payload(marker)], dtype=object))
    with pytest.raises(UnsafeFileError, match=r"checkpoint .*checkpoint.npz was refused.*--no-resume") as err:
        train(tabular(out))
    assert "\n" not in str(err.value) and not marker.exists()
    crafted(out / "checkpoint.npz", marker, "pickle")  # a bare pickle under the .npz name
    with pytest.raises(UnsafeFileError, match=r"checkpoint .*checkpoint.npz was refused: it holds pickled objects"):
        train(tabular(out))
    assert not marker.exists()
    # a checkpoint.pkl of an earlier version is never read: the run starts afresh and removes it
    (out / "checkpoint.npz").unlink()
    crafted(out / "checkpoint.pkl", marker, "pickle")
    capsys.readouterr()
    summary = train(tabular(out))
    assert summary["episodes"] == 30 and not marker.exists() and not (out / "checkpoint.pkl").exists()
    said = capsys.readouterr().err.strip().splitlines()
    assert len(said) == 1 and "checkpoint.pkl of an earlier version, which is never read" in said[0]
    ref = train(tabular(tmp_path / "ref"))
    assert (out / "eval.csv").read_bytes() == (tmp_path / "ref" / "eval.csv").read_bytes()
    assert ref["final_eval_return"] == summary["final_eval_return"]


# --- in a study's store: a job that reads a training run's agent.pt ------------------------------------------------
def _reader(options, folder):
    store = RunStore(Path(folder).parent)
    run = store.needed(RunSpec("train", options["train"]), "agent.pt")
    agent = load_agent(run.folder)
    with torch.no_grad():
        total = float(sum(p.sum() for p in agent.critic.parameters()))
    (Path(folder) / "eval.csv").write_text(f"step,episode,eval_return_mean,eval_return_std\n0,0,{total!r},0\n")
    return {}


register_job("test-agent-reader", _reader, needs=lambda o: [(RunSpec("train", o["train"]), ("agent.pt",))],
             tags=lambda o: {"method": "reader", "seed": 100})


@pytest.mark.parametrize("damage", ["crafted", "truncated"])
@pytest.mark.parametrize("legacy", [False, True], ids=["manifest", "legacy"])
def test_a_crafted_or_cut_agent_pt_in_a_study_store_is_set_aside_and_recomputed(tmp_path, legacy, damage):
    train_spec = RunSpec("train", {k: v for k, v in deep(tmp_path).to_dict().items()
                                   if k not in ("out", "progress", "resume")})
    reader = RunSpec("test-agent-reader", {"train": dict(train_spec.options)})
    store = RunStore(tmp_path / "runs")
    assert execute_runs([train_spec, reader], store, log=lambda s: None) == {}
    run = store.entry(train_spec)
    first = (store.entry(reader).folder / "eval.csv").read_bytes()
    shutil.rmtree(store.entry(reader).folder)  # the reader runs again and reads the weights
    if legacy:
        (run.folder / MANIFEST_FILE).unlink()
    marker = tmp_path / "marker"
    if damage == "crafted":
        crafted(run.folder / "agent.pt", marker, "torch")
    else:  # a torn write: the file cut at a byte in its middle
        data = (run.folder / "agent.pt").read_bytes()
        (run.folder / "agent.pt").write_bytes(data[: len(data) * 3 // 5])
    lines = []
    fresh = RunStore(tmp_path / "runs")
    assert execute_runs([reader], fresh, log=lines.append) == {}
    assert not marker.exists()
    named = [line for line in lines if line.startswith("damaged run")]
    assert len(named) == 1 and ": agent.pt " in named[0] and run.folder.name in named[0]
    assert ("manifest" if not legacy else "was refused" if damage == "crafted" else "cannot be read") in named[0]
    assert any(line.startswith("recomputed agent.pt of") and "its CSVs checked" in line for line in lines)
    assert (fresh.entry(reader).folder / "eval.csv").read_bytes() == first  # the same weights again
    assert list((tmp_path / "runs" / ".damaged" / run.folder.name).glob("*/agent.pt"))  # kept aside
    assert check_run_file(run.folder / "agent.pt") is None
    assert not marker.exists()


# --- the data-only formats -----------------------------------------------------------------------------------------
def test_a_tree_round_trips_with_its_types(tmp_path):
    tree = {"q": np.arange(6.0).reshape(2, 3), "pairs": [(1, 2), (3, 4)], "big": 2**100, "nan": float("nan"),
            "inf": -float("inf"), "s": np.float64(0.1), "i": np.int64(7), "u": np.arange(3, dtype=np.uint64),
            "none": None, "flag": True, 3: "int key", "nested": {"rng": {"state": 2**127 + 1, "inc": 5}}}
    with open(tmp_path / "t.npz", "wb") as fh:
        save_tree(tree, fh)
    back = load_tree(tmp_path / "t.npz")
    assert np.array_equal(back["q"], tree["q"]) and back["pairs"] == [(1, 2), (3, 4)]
    assert back["big"] == 2**100 and np.isnan(back["nan"]) and back["inf"] == -float("inf")
    assert type(back["s"]) is np.float64 and type(back["i"]) is np.int64 and back["u"].dtype == np.uint64
    assert back[3] == "int key" and back["nested"]["rng"]["state"] == 2**127 + 1 and back["none"] is None
    with pytest.raises(TypeError, match="cannot be stored as data"):
        save_tree({"f": Payload("x")}, open(tmp_path / "u.npz", "wb"))


def test_a_checkpoint_of_the_earlier_format_with_raw_numpy_arrays_still_loads(tmp_path):
    # before this version, checkpoint.pt held numpy arrays pickled as numpy pickles them: allowlisted, as data
    old = {"format": 1, "record": {}, "wall_time_s": 1.0, "checkpoints": 1,
           "state": {"buffer": {"obs": np.ones((4, 2), dtype=np.float32), "ptr": np.int64(3)},
                     "rng": {"bit_generator": "PCG64", "state": {"state": 2**100, "inc": 3}}}}
    torch.save(old, tmp_path / "checkpoint.pt")
    envelope = read_checkpoint(tmp_path / "checkpoint.pt", TORCH)
    assert np.array_equal(envelope["state"]["buffer"]["obs"], np.ones((4, 2), dtype=np.float32))
    assert int(envelope["state"]["buffer"]["ptr"]) == 3
    assert NPZ.suffix == "npz" and TORCH.suffix == "pt"
    assert load_torch(tmp_path / "checkpoint.pt", mmap=True)["wall_time_s"] == 1.0
