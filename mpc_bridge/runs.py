"""The run lifecycle: one folder per run, its record, checkpoints, resume and the one done marker.

Every job that writes a run folder (the deep and the tabular training loops, and any other) goes through
:class:`RunFolder`:

- ``config.json``: the run's full resolved record (everything that sets its result; never the folder's
  path). Opening a folder whose record differs raises ``ValueError`` naming the first differing field.
- ``checkpoint.<suffix>`` while the run is unfinished: one atomic file (:func:`mpc_bridge.io.atomic_write`)
  holding the job's state, the record and the wall time so far. Its serialisation is pluggable
  (:data:`NPZ`, :data:`TORCH`), and both read as data only (never a pickle that could run code); the
  lifecycle is the same. A job checkpoints every so many steps and at least every ``checkpoint_seconds`` of wall
  time (:meth:`RunFolder.checkpoint_due`, 60 s by default), so a killed run loses about a minute at most.
- ``summary.json``: THE done marker, written last and atomically, with ``wall_time_s`` accumulated over
  every session of the run (a killed and resumed run adds the time of each session up to its last
  checkpoint). The checkpoint is removed after it.

States: ``"new"`` (nothing to resume), ``"partial"`` (a checkpoint to resume from), ``"done"``. Nothing
half-made is left on error: a run that fails before its first checkpoint removes the folder it created (a
folder that existed before is kept, with only the files this run wrote removed). A checkpoint that cannot
be read (corrupt, truncated, empty, garbage) raises ``ValueError`` naming the file and suggesting
``--no-resume``. For tests, ``stop_after_checkpoints=k`` raises :class:`RunKilled` right after the k-th
checkpoint of a session, as if the process had been killed there.

Typical use::

    folder = RunFolder(out, record, resume=True, serializer=NPZ, outputs=("eval.csv",))
    if folder.state() == "done":
        return folder.summary()
    with folder:  # cleans up on error
        state = folder.load_checkpoint() if folder.state() == "partial" else fresh_state()
        ...  # work; write outputs to folder.output("eval.csv"); folder.save_checkpoint(state) now and then
        return folder.finish(summary)

This module imports no torch until :data:`TORCH` is used.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from mpc_bridge.checks import check_positive
from mpc_bridge.io import (
    UnsafeFileError,
    _jsonable,
    atomic_write,
    check_file,
    load_tree,
    read_json,
    save_tree,
    write_json,
)
from mpc_bridge.machine import machine_info

__all__ = [
    "RunFolder",
    "RunKilled",
    "Serializer",
    "NPZ",
    "TORCH",
    "LEGACY_CHECKPOINTS",
    "load_torch",
    "check_run_file",
    "is_done",
    "read_summary",
    "portable_summary",
    "reference_workload_ms",
    "read_checkpoint",
    "eval_summary",
    "first_difference",
    "CONFIG_FILE",
    "SUMMARY_FILE",
    "CHECKPOINT_FORMAT",
]

CONFIG_FILE = "config.json"
"""The run's record."""
SUMMARY_FILE = "summary.json"
"""The one done marker."""
CHECKPOINT_FORMAT = 1
"""Version of the checkpoint envelope (``format``, ``record``, ``wall_time_s``, ``checkpoints``, ``state``)."""

_WAY_OUT = "use another folder or --no-resume (resume=False) to start afresh"


@dataclass(frozen=True)
class Serializer:
    """How a checkpoint is written and read.

    Attributes
    ----------
    suffix : str
        File suffix of the checkpoint (``checkpoint.<suffix>``).
    dump : callable
        ``dump(obj, fh)`` writes ``obj`` to a binary file object.
    load : callable
        ``load(fh) -> obj`` reads it back.
    """

    suffix: str
    dump: Callable[[Any, BinaryIO], None]
    load: Callable[[BinaryIO], Any]


_NDARRAY = "__ndarray__"
_TORCH_DTYPES = frozenset(np.dtype(t).str for t in (np.float16, np.float32, np.float64, np.int8, np.int16, np.int32,
                                                    np.int64, np.uint8, np.bool_, np.complex64, np.complex128))


def _torch_safe(obj: Any) -> Any:
    """``obj`` with its numpy arrays and scalars as tagged tensors: what ``torch.load(weights_only=True)`` reads."""
    import torch

    if isinstance(obj, np.ndarray) and not obj.dtype.hasobject:
        arr = np.ascontiguousarray(obj)
        if arr.dtype.str in _TORCH_DTYPES:
            data = torch.from_numpy(arr)
        else:  # a dtype torch has no tensor for (uint64, ...): its bytes
            data = torch.from_numpy(np.frombuffer(arr.tobytes(), dtype=np.uint8).copy())
        return {_NDARRAY: data, "dtype": arr.dtype.str, "shape": list(arr.shape), "scalar": False}
    if isinstance(obj, np.generic) and not isinstance(obj, np.object_):
        tagged = _torch_safe(np.asarray(obj))
        tagged["scalar"] = True
        return tagged
    if isinstance(obj, dict):
        return {k: _torch_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_torch_safe(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_torch_safe(v) for v in obj)
    return obj


def _torch_unsafe(obj: Any) -> Any:
    """:func:`_torch_safe` undone: the tagged tensors as the numpy arrays and scalars they were."""
    if isinstance(obj, dict):
        if _NDARRAY in obj and set(obj) == {_NDARRAY, "dtype", "shape", "scalar"}:
            dtype = np.dtype(obj["dtype"])
            data = obj[_NDARRAY].numpy()
            arr = (data if data.dtype == dtype else np.frombuffer(data.tobytes(), dtype=dtype)).reshape(obj["shape"])
            arr = np.array(arr, copy=True)
            return arr[()] if obj["scalar"] else arr
        return {k: _torch_unsafe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_torch_unsafe(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_torch_unsafe(v) for v in obj)
    return obj


def _numpy_globals() -> list[Any]:
    """The numpy types that arrays pickled by older versions name: allowlisted for ``weights_only`` (they build
    arrays and dtypes, nothing else)."""
    core = getattr(np, "_core", None) or np.core
    items: list[Any] = [np.ndarray, np.dtype]
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        items += [(core.multiarray._reconstruct, f"{module}._reconstruct"),
                  (core.multiarray.scalar, f"{module}.scalar")]
    items += [t for t in vars(getattr(np, "dtypes", object)).values()
              if isinstance(t, type) and issubclass(t, np.dtype)]
    return items


def _unsupported(exc: BaseException) -> str | None:
    """The global a refused pickle asked for (``posix.system``), from torch's weights-only error."""
    import re

    found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(exc))
    return found.group(1) if found else None


def load_torch(source: str | os.PathLike | BinaryIO, *, name: str | None = None, mmap: bool = False) -> Any:
    """Read a ``torch.save`` file as data: ``torch.load(weights_only=True)``, numpy arrays allowlisted.

    Tensors, containers, plain scalars, ``torch.Size`` and dtypes load (what weights, optimiser states and the
    checkpoints of this toolkit hold); anything else a pickle could name (a function to call, a class to build)
    is refused before it runs, with one line naming the file and the global it asked for.

    Parameters
    ----------
    source : str, path-like or binary file object
        The file.
    name : str, optional
        The file's name in messages (default: its path).
    mmap : bool, default False
        Map the tensors' storage instead of reading it (a check that need not hold a large file in memory; a
        path only).

    Returns
    -------
    object
        What was saved (tagged numpy arrays restored as arrays).

    Raises
    ------
    mpc_bridge.io.UnsafeFileError
        If the file asks to run or build anything beyond data.
    ValueError
        If it cannot be read (empty, truncated, corrupt).
    """
    import pickle
    import warnings

    import torch

    label = name or str(getattr(source, "name", source))
    try:
        with torch.serialization.safe_globals(_numpy_globals()), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Detected pickle protocol")  # a foreign pickle: refused below
            obj = torch.load(source, weights_only=True, map_location="cpu", **({"mmap": True} if mmap else {}))
    except pickle.UnpicklingError as exc:
        wanted = _unsupported(exc)
        if wanted is not None or "weights only" in str(exc).lower() or "weights_only" in str(exc):
            raise UnsafeFileError(f"{label} was refused: it asks to run or build {wanted or 'an object'} when read, "
                                  "which weights never need (torch.load weights_only=True); nothing in it was run"
                                  ) from exc
        raise ValueError(f"{label} cannot be read ({_one_line(exc)}); it is empty, truncated or corrupt") from exc
    except Exception as exc:  # noqa: BLE001 - any other failure to read is a corrupt file
        raise ValueError(f"{label} cannot be read ({_one_line(exc)}); it is empty, truncated or corrupt") from exc
    return _torch_unsafe(obj)


def _torch_dump(obj: Any, fh: BinaryIO) -> None:
    import torch

    torch.save(_torch_safe(obj), fh)


def _torch_load(fh: BinaryIO) -> Any:
    return load_torch(fh)


NPZ = Serializer("npz", save_tree, load_tree)
"""Checkpoints as data-only ``.npz`` (:func:`mpc_bridge.io.save_tree`: numpy state, e.g. the tabular suite)."""
TORCH = Serializer("pt", _torch_dump, _torch_load)
"""Checkpoints with ``torch.save``, read back with ``torch.load(weights_only=True)`` (:func:`load_torch`; numpy
arrays in the state are stored as tagged tensors); torch is imported lazily."""
LEGACY_CHECKPOINTS = ("checkpoint.pkl",)
"""Checkpoints of earlier versions that are never read (a pickle can run code): removed, the run starts afresh."""


def check_run_file(path: str | os.PathLike) -> str | None:
    """:func:`mpc_bridge.io.check_file`, and for a ``.pt`` or ``.npz`` whether it loads as data.

    Parameters
    ----------
    path : str or path-like
        A file of a run folder.

    Returns
    -------
    str or None
        What is wrong with it (one short phrase), ``None`` if it is fine.
    """
    path = Path(path)
    reason = check_file(path)
    if reason is not None or path.suffix not in (".pt", ".npz"):
        return reason
    try:
        if path.suffix == ".pt":
            load_torch(path, mmap=True)
        else:
            load_tree(path)
    except UnsafeFileError:
        return "was refused: it asks to run code when read"
    except ValueError as exc:
        return f"cannot be read ({' '.join(str(exc).split())[:80]})"
    return None


class RunKilled(Exception):
    """Raised by the test kill hook right after a checkpoint, as if the process had been killed there."""


def _roundtrip(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples become lists, paths strings, numpy values plain), key order kept."""
    return json.loads(json.dumps(_jsonable(obj)))


def _no_nan(obj: Any) -> Any:
    """NaN (and inf) floats as ``None``, so that a summary is strict JSON (``null`` reads "never" / undefined)."""
    if isinstance(obj, dict):
        return {k: _no_nan(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_no_nan(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def eval_summary(rows: Sequence[Mapping[str, Any]], threshold: float | None, *, x: str = "step"
                 ) -> dict[str, Any]:
    """The summary numbers of a run's evaluation curve, from :mod:`mpc_bridge.metrics`.

    Parameters
    ----------
    rows : sequence of mapping
        ``eval.csv`` rows, in order, with ``eval_return_mean`` and the column ``x``.
    threshold : float or None
        The env's SPEC 8 threshold (``env_spec(id).threshold``); ``None``: the threshold metrics are ``None``.
    x : str, default "step"
        The column that counts progress (``"step"``, or ``"episode"`` for the tabular suite).

    Returns
    -------
    dict
        ``final_eval_return``, ``best_eval_return``, ``mean_eval_return`` (area under the curve),
        ``first_reach`` and ``first_hold`` (in units of ``x``; ``None`` for never), ``threshold``. The values
        are ``None`` when there are no rows.
    """
    from mpc_bridge.metrics import curve_metrics

    if not rows:
        return {"final_eval_return": None, "best_eval_return": None, "mean_eval_return": None,
                "first_reach": None, "first_hold": None, "threshold": threshold}
    steps = [float(r[x]) for r in rows]
    returns = [float(r["eval_return_mean"]) for r in rows]
    m = curve_metrics(steps, returns, threshold)
    return _no_nan({"final_eval_return": m["final"], "best_eval_return": float(max(returns)),
                    "mean_eval_return": m["auc"], "first_reach": m["first_reach"], "first_hold": m["first_hold"],
                    "threshold": threshold})


def _missing() -> str:
    return "(absent)"


def first_difference(asked: Any, stored: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first field where two records differ, walking ``asked`` in its own key order.

    Parameters
    ----------
    asked : object
        The record asked for (JSON-like: dicts, lists, scalars).
    stored : object
        The record found.
    path : str, default ""
        Prefix of the reported field name.

    Returns
    -------
    tuple or None
        ``(field, asked_value, stored_value)`` with ``field`` a dotted path (``"agent.lr"``, ``"hidden[1]"``)
        and ``"(absent)"`` for a value one side lacks; ``None`` if the records are equal.
    """
    if isinstance(asked, Mapping) and isinstance(stored, Mapping):
        for key in list(asked) + [k for k in stored if k not in asked]:
            name = f"{path}.{key}" if path else str(key)
            if key not in stored:
                return name, asked[key], _missing()
            if key not in asked:
                return name, _missing(), stored[key]
            found = first_difference(asked[key], stored[key], name)
            if found is not None:
                return found
        return None
    if isinstance(asked, list) and isinstance(stored, list) and len(asked) == len(stored):
        for i, (a, s) in enumerate(zip(asked, stored)):
            found = first_difference(a, s, f"{path}[{i}]")
            if found is not None:
                return found
        return None
    if asked == stored and type(asked) is type(stored):
        return None
    if asked == stored and isinstance(asked, (int, float)) and isinstance(stored, (int, float)) \
            and not isinstance(asked, bool) and not isinstance(stored, bool):
        return None
    return path or "(record)", asked, stored


def _show(value: Any) -> str:
    return value if value == _missing() else json.dumps(value)


def _describe(field: str) -> str:
    """The field without its record section: ``run.steps`` -> ``steps``, ``agent.hidden[1]`` -> ``hidden[1]``."""
    return field.split(".", 1)[1] if "." in field else field


def _one_line(exc: BaseException, limit: int = 120) -> str:
    """``Type: message`` of ``exc`` on one line (a reader's message may span lines), cut to ``limit`` characters."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())[:limit]}"


def _read_json_file(path: Path, what: str) -> Any:
    try:
        return read_json(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{what} {path} cannot be read ({_one_line(exc)}); it is truncated or corrupt: "
                         f"{_WAY_OUT}") from exc


def is_done(path: str | os.PathLike) -> bool:
    """Whether the run folder ``path`` holds a finished run (its ``summary.json`` exists).

    Parameters
    ----------
    path : str or path-like
        The run folder.

    Returns
    -------
    bool
        True once the run's lifecycle wrote its done marker.
    """
    return (Path(path) / SUMMARY_FILE).is_file()


def read_summary(path: str | os.PathLike) -> dict[str, Any]:
    """The summary of the finished run in folder ``path``.

    Parameters
    ----------
    path : str or path-like
        The run folder.

    Returns
    -------
    dict
        The contents of ``summary.json`` (with ``wall_time_s``).

    Raises
    ------
    ValueError
        If the run is not finished or its summary cannot be read.
    """
    file = Path(path) / SUMMARY_FILE
    if not file.is_file():
        raise ValueError(f"run folder {Path(path)} holds no finished run (no {SUMMARY_FILE}); run it (again) to "
                         "finish or resume it")
    summary = _read_json_file(file, "summary")
    if not isinstance(summary, dict):
        raise ValueError(f"summary {file} is not a JSON object: {_WAY_OUT}")
    return _resolved(summary, Path(path))


def reference_workload_ms(repeats: int = 7) -> float:
    """Wall time of a fixed workload shaped like a control step, in this process now: a machine's speed unit.

    Wall times and compute per control step are measured on whatever machine a run ran on; runs made in different
    sessions may have run on machines of different speed (here up to 5-7x). :meth:`RunFolder.finish` times this
    workload in the run's process as it finishes and stores it as ``reference_ms``: a run's times divided by it
    compare across machines (to the extent the run's mix of interpreter work and small linear algebra resembles
    the workload's). The workload: 200 steps of an 8-state linear system (a matrix-vector product, a small solve
    and a pure-Python loop of 50 additions each); the median over ``repeats``.

    Parameters
    ----------
    repeats : int, default 7
        Timings to take the median of (each ~2-10 ms).

    Returns
    -------
    float
        Milliseconds.
    """
    check_positive("repeats", repeats, integer=True)
    rng = np.random.default_rng(0)
    A = 0.9 * np.eye(8) + 0.01 * rng.standard_normal((8, 8))
    M = A @ A.T + np.eye(8)
    x0 = rng.standard_normal(8)
    times = []
    for _ in range(repeats):
        x = x0.copy()
        t0 = time.perf_counter()
        for _ in range(200):
            x = A @ x + np.linalg.solve(M, x) * 1e-3
            acc = 0.0
            for k in range(50):
                acc += k * 1e-9
            x[0] += acc
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


PATH_FIELDS = "relative_paths"
"""Key of ``summary.json`` that lists its fields holding paths relative to the run folder."""


def _inside(value: Any, root: Path) -> str | None:
    """``value`` relative to ``root`` if it is an absolute path string inside ``root``, else ``None``."""
    if not isinstance(value, str) or not os.path.isabs(value):
        return None
    rel = os.path.relpath(os.path.normpath(value), os.path.normpath(root))
    return None if rel == ".." or rel.startswith(".." + os.sep) else rel


def portable_summary(summary: dict[str, Any], folder: str | os.PathLike) -> dict[str, Any]:
    """The form of a run's summary that ``summary.json`` stores: paths inside the run folder made relative to it.

    A committed or moved run folder then names no machine's paths; :func:`read_summary` resolves them again.
    Top-level string fields and the values of ``files`` that are absolute paths inside ``folder`` become relative
    (``out`` becomes ``"."``), and :data:`PATH_FIELDS` lists them. Idempotent.

    Parameters
    ----------
    summary : dict
        A summary as a run returns it (absolute paths), or one already portable.
    folder : str or path-like
        The run folder, as the summary's paths name it.

    Returns
    -------
    dict
        A new dict.
    """
    root = Path(folder)
    out = dict(summary)
    fields = set(out.get(PATH_FIELDS, []))
    for key, value in summary.items():
        rel = _inside(value, root)
        if rel is not None:
            out[key] = rel
            fields.add(key)
    if isinstance(summary.get("files"), dict):
        files = dict(summary["files"])
        for name, value in files.items():
            rel = _inside(value, root)
            if rel is not None:
                files[name] = rel
                fields.add("files")
        out["files"] = files
    if fields:
        out[PATH_FIELDS] = sorted(fields)
    return out


def _resolved(summary: dict[str, Any], folder: Path) -> dict[str, Any]:
    """:func:`portable_summary` undone: the fields it lists as absolute paths under ``folder`` (as given)."""
    fields = summary.pop(PATH_FIELDS, None)
    if not fields:
        return summary
    base = Path(os.path.abspath(folder))
    for key in fields:
        value = summary.get(key)
        if isinstance(value, str):
            summary[key] = str(base) if value == "." else str(base / value)
        elif isinstance(value, dict):
            summary[key] = {n: str(base / v) if isinstance(v, str) and not os.path.isabs(v) else v
                            for n, v in value.items()}
    return summary


def read_checkpoint(file: str | os.PathLike, serializer: Serializer = NPZ) -> dict[str, Any]:
    """Read a checkpoint envelope written by :meth:`RunFolder.save_checkpoint`.

    Parameters
    ----------
    file : str or path-like
        The checkpoint file.
    serializer : Serializer, default NPZ
        How it was written.

    Returns
    -------
    dict
        The envelope: ``format``, ``record``, ``wall_time_s``, ``checkpoints`` and ``state`` (the job's object).

    Raises
    ------
    ValueError
        Naming the file and suggesting ``--no-resume`` when it is empty, truncated, corrupt or not a checkpoint;
        :class:`mpc_bridge.io.UnsafeFileError` (a ``ValueError``) when reading it could run code (refused, nothing
        run).
    """
    file = Path(file)
    try:
        with open(file, "rb") as fh:
            envelope = serializer.load(fh)
    except UnsafeFileError as exc:
        raise UnsafeFileError(f"checkpoint {' '.join(str(exc).split())}: rerun with --no-resume (resume=False) or "
                              "delete it") from exc
    except Exception as exc:  # noqa: BLE001 - any failure to read is a corrupt checkpoint
        raise ValueError(f"checkpoint {file} cannot be read ({_one_line(exc)}); it is empty, "
                         f"truncated or corrupt: rerun with --no-resume (resume=False) or delete it") from exc
    keys = ("format", "record", "wall_time_s", "checkpoints", "state")
    if not isinstance(envelope, dict) or any(k not in envelope for k in keys):
        raise ValueError(f"checkpoint {file} is not a run checkpoint (no {', '.join(keys)}): rerun with "
                         "--no-resume (resume=False) or delete it")
    if envelope["format"] != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {file} has format {envelope['format']!r}, this version reads "
                         f"{CHECKPOINT_FORMAT}: rerun with --no-resume (resume=False)")
    return envelope


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


class RunFolder:
    """One run's folder and its lifecycle (see the module docstring).

    Parameters
    ----------
    path : str or path-like
        The run folder (resolved; its spelling never matters). Created at the first write, not before.
    record : mapping
        The run's full resolved record, JSON-able (written as ``config.json``); it must not contain the path.
    resume : bool, default True
        Resume a partial run and return a finished one. ``False``: start afresh; the folder's run files (record,
        summary, checkpoint and ``outputs``) are removed at this run's first write (so a run that fails before
        writing anything leaves the old one as it was).
    serializer : Serializer, default NPZ
        Checkpoint format (:data:`NPZ` or :data:`TORCH`, or your own).
    outputs : sequence of str, default ()
        Names of the files the job writes in the folder (removed by ``resume=False`` and on an early failure).
    stop_after_checkpoints : int, optional
        Test hook: raise :class:`RunKilled` right after this many checkpoints of this session.
    checkpoint_seconds : float, default 60.0
        :meth:`checkpoint_due` turns true once this much wall time passed since the last checkpoint (or the start
        of the session): the job then checkpoints at its next safe point.

    Raises
    ------
    ValueError
        If ``path`` is a file or cannot be written, or the folder holds a run whose record differs (the message
        names the first differing field), or its record or summary cannot be read.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        record: Mapping[str, Any],
        *,
        resume: bool = True,
        serializer: Serializer = NPZ,
        outputs: Sequence[str] = (),
        stop_after_checkpoints: int | None = None,
        checkpoint_seconds: float = 60.0,
    ) -> None:
        if not isinstance(path, (str, os.PathLike)) or str(path) == "":
            raise ValueError(f"path must be a folder path, got {path!r}")
        if not isinstance(record, Mapping):
            raise ValueError(f"record must be a mapping (the run's JSON-able config), got {type(record).__name__}")
        if not isinstance(serializer, Serializer):
            raise ValueError(f"serializer must be a Serializer (NPZ, TORCH), got {type(serializer).__name__}")
        check_positive("checkpoint_seconds", checkpoint_seconds)
        if stop_after_checkpoints is not None and (isinstance(stop_after_checkpoints, bool) or not isinstance(
                stop_after_checkpoints, int) or stop_after_checkpoints < 1):
            raise ValueError("stop_after_checkpoints must be a positive integer or None, "
                             f"got {stop_after_checkpoints!r}")
        self.path = Path(path).expanduser().resolve()
        self.record = _roundtrip(record)
        self.serializer = serializer
        self.outputs = tuple(str(o) for o in outputs)
        self.stop_after_checkpoints = stop_after_checkpoints
        self.checkpoint_seconds = float(checkpoint_seconds)
        self.config_path = self.path / CONFIG_FILE
        self.summary_path = self.path / SUMMARY_FILE
        self.checkpoint_path = self.path / f"checkpoint.{serializer.suffix}"
        self._check_writable()
        self._created: Path | None = None  # the topmost folder this object created
        self._written: set[str] = set()  # files this session wrote
        self._checkpoints = 0  # this session's
        self._checkpoints_before = 0  # earlier sessions'
        self._durable = False  # a checkpoint or summary exists: the folder is no longer ours to remove
        self._wall_before = 0.0
        self._t0 = time.perf_counter()
        self._last_checkpoint_t = self._t0
        self._pending_clear = not resume  # --no-resume: the old run's files go at the first write, not before
        self._state = "new" if self._pending_clear else self._inspect()
        self._durable = self._state != "new"

    # -- opening ----------------------------------------------------------------------------------------------
    def _check_writable(self) -> None:
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"run folder {self.path} is a file, not a folder: give another --out")
        base = _nearest_existing(self.path)
        if not base.is_dir():
            raise ValueError(f"run folder {self.path} cannot be made: {base} is a file; give another --out")
        if not os.access(base, os.W_OK | os.X_OK):
            raise ValueError(f"run folder {self.path} cannot be written ({base} is not writable); give another --out")

    def _clear(self) -> None:
        self._pending_clear = False
        if not self.path.is_dir():
            return
        for name in (CONFIG_FILE, SUMMARY_FILE, self.checkpoint_path.name, *LEGACY_CHECKPOINTS, *self.outputs):
            (self.path / name).unlink(missing_ok=True)

    def _inspect(self) -> str:
        has_config, has_summary = self.config_path.is_file(), self.summary_path.is_file()
        has_checkpoint = self.checkpoint_path.is_file()
        if not has_config:
            if has_summary or has_checkpoint:
                found = SUMMARY_FILE if has_summary else self.checkpoint_path.name
                raise ValueError(f"run folder {self.path} holds {found} but no {CONFIG_FILE}, so it cannot be "
                                 f"checked against this run: {_WAY_OUT}")
            return "new"
        stored = _read_json_file(self.config_path, "run record")
        diff = first_difference(self.record, stored)
        if diff is not None:
            field, asked, ran = diff
            field = _describe(field)
            if has_summary:
                raise ValueError(f"finished run in {self.path} asked for {field}={_show(asked)} but it ran "
                                 f"{field}={_show(ran)}: {_WAY_OUT}")
            raise ValueError(f"run folder {self.path} holds a run with {field}={_show(ran)}, asked for "
                             f"{field}={_show(asked)}: {_WAY_OUT}")
        if has_summary:
            return "done"
        legacy = [n for n in LEGACY_CHECKPOINTS if (self.path / n).is_file()]
        if legacy and not has_checkpoint:
            print(f"run folder {self.path} holds {legacy[0]} of an earlier version, which is never read (a pickle can "
                  "run code when read): the run starts afresh", file=sys.stderr)
        return "partial" if has_checkpoint else "new"

    def state(self) -> str:
        """``"new"``, ``"partial"`` (a checkpoint to resume from) or ``"done"`` (``summary.json`` exists)."""
        return self._state

    def summary(self) -> dict[str, Any]:
        """The finished run's summary (:func:`read_summary`)."""
        return read_summary(self.path)

    # -- writing ----------------------------------------------------------------------------------------------
    def _ensure_dir(self) -> None:
        if self._pending_clear:
            self._clear()
        if self.path.is_dir():
            return
        top = self.path
        while not top.parent.exists():
            top = top.parent
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"run folder {self.path} cannot be made ({exc.strerror or exc}); give another --out") \
                from exc
        if self._created is None:
            self._created = top

    def output(self, name: str) -> Path:
        """The path of output file ``name`` in the folder (made if missing), noted for clean-up on failure.

        Parameters
        ----------
        name : str
            File name inside the folder.

        Returns
        -------
        pathlib.Path
            ``path / name``.
        """
        if not isinstance(name, str) or not name or "/" in name or name in (CONFIG_FILE, SUMMARY_FILE):
            raise ValueError(f"name must be a plain file name other than {CONFIG_FILE} and {SUMMARY_FILE}, "
                             f"got {name!r}")
        self._ensure_dir()
        self._written.add(name)
        return self.path / name

    def _write(self, file: Path, writer: Callable[[], Any]) -> None:
        self._ensure_dir()
        try:
            writer()
        except OSError as exc:
            raise ValueError(f"cannot write {file} ({exc.strerror or exc}); check that --out is writable and has "
                             "space") from exc
        self._written.add(file.name)

    def _write_record(self) -> None:
        self._ensure_dir()  # first, so that a pending --no-resume clear happens before the check
        if not self.config_path.is_file():
            self._write(self.config_path, lambda: write_json(self.config_path, self.record))

    def wall_time(self) -> float:
        """Seconds of wall time of the run: earlier sessions (up to their last checkpoint) plus this one."""
        return self._wall_before + (time.perf_counter() - self._t0)

    def checkpoint_due(self) -> bool:
        """Whether ``checkpoint_seconds`` of wall time passed since the last checkpoint (or the session's start).

        A job asks at its safe points (an episode's end) besides its own step count, so that a killed run loses
        at most about that much work however slow its steps are.

        Returns
        -------
        bool
            True when a checkpoint is due by wall time.
        """
        return time.perf_counter() - self._last_checkpoint_t >= self.checkpoint_seconds

    def save_checkpoint(self, state: Any) -> Path:
        """Write ``state`` (with the record and the wall time so far) as the folder's checkpoint, atomically.

        Parameters
        ----------
        state : object
            Everything the job needs to continue identically (serialisable by the folder's serializer).

        Returns
        -------
        pathlib.Path
            The checkpoint file.

        Raises
        ------
        RunKilled
            After the ``stop_after_checkpoints``-th checkpoint of this session (test hook).
        """
        if self._state == "done":
            raise ValueError(f"run folder {self.path} is finished; it takes no more checkpoints")
        self._write_record()
        envelope = {"format": CHECKPOINT_FORMAT, "record": self.record, "wall_time_s": self.wall_time(),
                    "checkpoints": self._checkpoints_before + self._checkpoints + 1, "state": state}
        self._write(self.checkpoint_path,
                    lambda: atomic_write(self.checkpoint_path, lambda fh: self.serializer.dump(envelope, fh)))
        self._checkpoints += 1
        self._last_checkpoint_t = time.perf_counter()
        self._durable = True
        self._state = "partial"
        if self.stop_after_checkpoints is not None and self._checkpoints >= self.stop_after_checkpoints:
            raise RunKilled(f"stopped after {self._checkpoints} checkpoint(s) of {self.path} (test hook)")
        return self.checkpoint_path

    def load_checkpoint(self, restore: Callable[[Any], None] | None = None) -> Any:
        """Read the folder's checkpoint and carry on its wall time.

        Parameters
        ----------
        restore : callable, optional
            Called as ``restore(state)``; an error in it is reported as a checkpoint that does not fit this run.

        Returns
        -------
        object
            The saved ``state``.

        Raises
        ------
        ValueError
            Naming the checkpoint file and suggesting ``--no-resume`` when it cannot be read or restored.
        """
        if not self.checkpoint_path.is_file():
            raise ValueError(f"run folder {self.path} has no checkpoint {self.checkpoint_path.name} to resume from")
        envelope = read_checkpoint(self.checkpoint_path, self.serializer)
        diff = first_difference(self.record, envelope["record"])
        if diff is not None:
            raise ValueError(f"checkpoint {self.checkpoint_path} belongs to a run with {_describe(diff[0])}="
                             f"{_show(diff[2])}, not {_show(diff[1])}: rerun with --no-resume (resume=False)")
        if restore is not None:
            try:
                restore(envelope["state"])
            except Exception as exc:  # noqa: BLE001 - a state that does not fit is a corrupt checkpoint
                raise ValueError(f"checkpoint {self.checkpoint_path} does not fit this run ({type(exc).__name__}: "
                                 f"{str(exc)[:120]}): rerun with --no-resume (resume=False)") from exc
        self._wall_before = float(envelope["wall_time_s"])
        self._t0 = self._last_checkpoint_t = time.perf_counter()
        self._checkpoints_before = int(envelope["checkpoints"])
        return envelope["state"]

    def finish(self, summary: Mapping[str, Any]) -> dict[str, Any]:
        """Write ``summary.json`` (the done marker) last, with ``wall_time_s``; remove the checkpoint.

        Parameters
        ----------
        summary : mapping
            The run's summary (JSON-able). ``wall_time_s`` (accumulated over sessions), ``reference_ms`` (the
            machine's speed unit now, :func:`reference_workload_ms`), ``machine`` (the machine it ran on,
            :func:`mpc_bridge.machine.machine_info`), ``out`` (the folder) and ``files`` (the
            record and the outputs, by name) are added.

        Returns
        -------
        dict
            The summary as it reads back from ``summary.json``.
        """
        if not isinstance(summary, Mapping):
            raise ValueError(f"summary must be a mapping, got {type(summary).__name__}")
        if self._state == "done":
            raise ValueError(f"run folder {self.path} is finished already")
        self._write_record()
        files = {name: str(self.path / name) for name in (CONFIG_FILE, *self.outputs) if (self.path / name).is_file()}
        full = _no_nan(_roundtrip({**summary, "wall_time_s": self.wall_time(), "reference_ms": reference_workload_ms(),
                                   "machine": machine_info(), "out": str(self.path), "files": files}))
        stored = portable_summary(full, self.path)
        self._write(self.summary_path, lambda: write_json(self.summary_path, stored))
        self._durable = True
        self._state = "done"
        self.checkpoint_path.unlink(missing_ok=True)
        for name in LEGACY_CHECKPOINTS:
            (self.path / name).unlink(missing_ok=True)
        return _resolved(stored, self.path)

    # -- clean-up on failure ----------------------------------------------------------------------------------
    def discard(self) -> None:
        """Remove what this run made, if it never reached a checkpoint (the folder if it made it, else its files)."""
        if self._durable:
            return
        if self._created is not None:
            shutil.rmtree(self._created, ignore_errors=True)
            self._created = None
        else:
            for name in self._written:
                (self.path / name).unlink(missing_ok=True)
        self._written.clear()

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None and not issubclass(exc_type, RunKilled):
            self.discard()
