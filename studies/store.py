"""The run store: run folders keyed by identity, shared by every study that writes into the same root.

A run's identity is the sha256 of its job kind and its canonical options (:func:`studies.jobs.canonical_options`:
defaults filled in; ``progress``, ``resume`` and ``out`` dropped), never of a folder's path. Its folder is
``root/<kind>-<first 16 hex digits>/`` and holds ``job.json`` (kind, canonical options, identity), written
before the job starts, plus whatever the job writes. A run is:

- ``"done"`` when its ``summary.json`` (the lifecycle's one done marker) exists and ``job.json`` matches;
- ``"failed"`` when its last attempt left ``failed.json`` (the error), until an attempt succeeds;
- ``"partial"`` when it started and did not finish (the job resumes its own checkpoint);
- ``"foreign"`` when the folder's ``job.json`` records another identity, or is missing from a folder that has
  files: such a folder is never reused as this run;
- ``"new"`` otherwise.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpc_bridge.io import read_json, write_json
from mpc_bridge.machine import machine_info
from mpc_bridge.runs import portable_summary, read_summary, reference_workload_ms
from studies.jobs import canonical_options, job_kind
from studies.spec import RunSpec

__all__ = ["RunStore", "StoredRun", "identity", "STATES", "LOCK_FILE"]

STATES = ("new", "partial", "done", "failed", "foreign")
JOB_FILE, FAILED_FILE, SUMMARY_FILE, LOCK_FILE = "job.json", "failed.json", "summary.json", ".lock"
LABEL_TAGS = ("method",)
"""Tags a :class:`RunSpec` may set over the ones its options give (the row's label); others only add."""


def identity(kind: str, options: Mapping[str, Any]) -> str:
    """The identity of a run: sha256 (hex) of its kind and canonical options as compact, key-sorted JSON.

    Parameters
    ----------
    kind : str
        A registered job kind.
    options : mapping
        The run's options (canonicalised here).

    Returns
    -------
    str
        64 hex digits.
    """
    canon = canonical_options(kind, options)
    record: dict[str, Any] = {"kind": kind, "options": canon}
    version = job_kind(kind).version
    if version != 1:  # version 1 hashes as before versions existed, so the runs stored then stay valid
        record["version"] = version
    text = json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class StoredRun:
    """A run as the store sees it: canonical options, identity, folder and tag columns."""

    kind: str
    """Job kind."""
    options: dict[str, Any]
    """Canonical options."""
    identity: str
    """sha256 of kind and canonical options."""
    folder: Path
    """``root/<kind>-<identity[:16]>``."""
    tags: dict[str, Any] = field(default_factory=dict)
    """Tag columns: those the options give, plus the spec's own (``method``)."""

    @property
    def name(self) -> str:
        """A short human name: ``env method seed=S (folder)`` (the env when the run has one: one method name can
        run on several envs of a study)."""
        env = f"{self.tags['env']} " if self.tags.get("env") else ""
        return f"{env}{self.tags.get('method', self.kind)} seed={self.tags.get('seed', '?')} ({self.folder.name})"


def _is_done(folder: Path) -> bool:
    try:
        from mpc_bridge.runs import is_done
    except ImportError:  # the lifecycle module not there yet: its marker is summary.json all the same
        return (folder / SUMMARY_FILE).is_file()
    return bool(is_done(folder))


class RunStore:
    """Run folders under ``root`` keyed by identity.

    Parameters
    ----------
    root : str or path-like
        Folder of the store (created on the first run). Two studies with the same root share their runs.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise ValueError(f"root {root} is a file; the run store needs a folder (pick another --out)")
        self.root = root

    def __repr__(self) -> str:
        return f"RunStore({str(self.root)!r})"

    def entry(self, spec: RunSpec) -> StoredRun:
        """The stored run of ``spec``: canonical options, identity, folder and tags.

        Parameters
        ----------
        spec : RunSpec
            The run.

        Returns
        -------
        StoredRun
            Raises ``ValueError`` for an unknown kind, bad options, or a tag that contradicts the options.
        """
        if not isinstance(spec, RunSpec):
            raise ValueError(f"spec must be a RunSpec, got {type(spec).__name__}")
        canon = canonical_options(spec.kind, spec.options)
        ident = identity(spec.kind, canon)
        tags = dict(job_kind(spec.kind).tags(canon))
        for key, value in spec.tags.items():
            if key in tags and key not in LABEL_TAGS and tags[key] != value:
                raise ValueError(f"tag {key!r}={value!r} contradicts the options ({key}={tags[key]!r}); tags come "
                                 "from the options: drop it from the RunSpec's tags")
            tags[key] = value
        return StoredRun(spec.kind, canon, ident, self.root / f"{spec.kind}-{ident[:16]}", tags)

    def _record(self, run: StoredRun) -> dict[str, Any]:
        return {"kind": run.kind, "options": run.options, "identity": run.identity}

    def recorded_identity(self, run: StoredRun) -> str | None:
        """The identity the folder's ``job.json`` records (recomputed from its kind and options).

        Parameters
        ----------
        run : StoredRun
            The run whose folder to read.

        Returns
        -------
        str or None
            The identity; None without a ``job.json``; ``"corrupt"`` when it cannot be read or its identity
            field disagrees with its own kind and options.
        """
        path = run.folder / JOB_FILE
        if not path.is_file():
            return None
        try:
            rec = read_json(path)
            recomputed = identity(rec["kind"], rec["options"])
        except (OSError, ValueError, KeyError, TypeError):
            return "corrupt"
        return recomputed if rec.get("identity") == recomputed else "corrupt"

    def state(self, run: StoredRun) -> str:
        """The run's state in the store.

        Parameters
        ----------
        run : StoredRun
            The run.

        Returns
        -------
        str
            One of :data:`STATES` (see the module docstring).
        """
        folder = run.folder
        if not folder.exists():
            return "new"
        recorded = self.recorded_identity(run)
        if recorded is None:
            return "foreign" if any(folder.iterdir()) else "new"
        if recorded != run.identity:
            return "foreign"
        if _is_done(folder):
            return "done"
        if (folder / FAILED_FILE).exists():
            return "failed"
        others = {p.name for p in folder.iterdir()} - {JOB_FILE, LOCK_FILE}
        return "partial" if others else "new"

    def foreign_reason(self, run: StoredRun) -> str:
        """Why a ``"foreign"`` folder is not this run, with the way out.

        Parameters
        ----------
        run : StoredRun
            The run.

        Returns
        -------
        str
            One line naming the folder.
        """
        recorded = self.recorded_identity(run)
        what = ("has files but no job.json" if recorded is None else
                "has an unreadable or inconsistent job.json" if recorded == "corrupt" else
                f"holds another run (identity {recorded[:16]}, not {run.identity[:16]})")
        return f"folder {run.folder} {what}; it is never reused as this run: move or remove it and rerun"

    def claim(self, run: StoredRun) -> Path:
        """Prepare the folder for an attempt: write ``job.json`` if missing, clear an earlier ``failed.json``.

        Parameters
        ----------
        run : StoredRun
            The run.

        Returns
        -------
        pathlib.Path
            Its folder. Raises ``ValueError`` (with :meth:`foreign_reason`) for a ``"foreign"`` folder.
        """
        st = self.state(run)
        if st == "foreign":
            raise ValueError(self.foreign_reason(run))
        if not (run.folder / JOB_FILE).exists():
            write_json(run.folder / JOB_FILE, self._record(run))
        (run.folder / FAILED_FILE).unlink(missing_ok=True)
        return run.folder

    def finish(self, run: StoredRun, summary: Mapping[str, Any] | None) -> None:
        """Write ``summary.json`` (the done marker, last) from the job's return value unless the job wrote it.

        Parameters
        ----------
        run : StoredRun
            The run.
        summary : mapping or None
            What the job returned (JSON-able); ``reference_ms``, the machine's speed unit now
            (:func:`mpc_bridge.runs.reference_workload_ms`), is added as :meth:`mpc_bridge.runs.RunFolder.finish`
            adds it to the runs that write their own, and so is ``machine``
            (:func:`mpc_bridge.machine.machine_info`, SPEC 8's provenance).
        """
        if not (run.folder / SUMMARY_FILE).exists():
            full = {**dict(summary or {}), "reference_ms": reference_workload_ms(), "machine": machine_info()}
            write_json(run.folder / SUMMARY_FILE, portable_summary(full, run.folder))

    def record_failure(self, run: StoredRun, error: str) -> None:
        """Record a failed attempt in ``failed.json`` (a foreign folder is left untouched).

        Parameters
        ----------
        run : StoredRun
            The run.
        error : str
            The error (first line: type and message; then the traceback).
        """
        if self.state(run) == "foreign":
            return
        write_json(run.folder / FAILED_FILE, {"error": str(error), "identity": run.identity})

    def failure(self, run: StoredRun) -> str | None:
        """The recorded error of a failed (or foreign) run.

        Parameters
        ----------
        run : StoredRun
            The run.

        Returns
        -------
        str or None
            The error text, None if the run is not failed.
        """
        if self.state(run) == "foreign":
            return self.foreign_reason(run)
        path = run.folder / FAILED_FILE
        if self.state(run) != "failed":
            return None
        try:
            return str(read_json(path).get("error", "failed"))
        except (OSError, ValueError):
            return "failed (failed.json unreadable)"

    def needed(self, spec: RunSpec, *names: str) -> StoredRun:
        """The done run of ``spec`` that a job reads, with its files ``names`` (recomputed if missing).

        For a job whose kind declares ``spec`` in :attr:`studies.jobs.JobKind.needs`: the runner has run it (and
        recomputed missing files) first, so this only checks; called outside the runner it recomputes.

        Parameters
        ----------
        spec : RunSpec
            The needed run.
        *names : str
            Files of it the job opens (e.g. ``"agent.pt"``).

        Returns
        -------
        StoredRun
            The run; ``ValueError`` if it is not done in this store.
        """
        run = self.entry(spec)
        if self.state(run) != "done":
            raise ValueError(f"the run {run.folder.name} that this one reads is not done in {self.root} (state "
                             f"{self.state(run)}); run it first (the study runner does, before this one)")
        for name in names:
            self.restore_output(run, name)
        return run

    def restore_output(self, run: StoredRun, name: str, *, verify: tuple[str, ...] = ("eval.csv", "episodes.csv"),
                       log: Any = print, run_fn: Any = None, replace_unreproducible: bool = False) -> Path:
        """The done run's output file ``name``, recomputed if it is missing (weights that are never committed).

        A committed run store keeps each done run's small text only (``.gitignore``: no ``*.pt``), so a clone has
        ``summary.json`` and the CSVs but not, say, the agent's weights that a later evaluation needs. Same seed,
        same result: the job is run again, by the same code, into a scratch folder of the store; only if every
        file in ``verify`` comes out byte-identical to the stored run's is ``name`` moved into the run folder
        (else ``ValueError`` names the first file that differs, and nothing is moved). A lock file makes a second
        caller wait for the first one's result instead of recomputing it. A recomputation that is stopped keeps its
        scratch folder, so the next one resumes from its checkpoint (the check above still applies).

        Parameters
        ----------
        run : StoredRun
            A done run.
        name : str
            A file the job writes into its folder (e.g. ``"agent.pt"``).
        verify : tuple of str, default ("eval.csv", "episodes.csv")
            Files of the stored run that the recomputation must reproduce exactly.
        log : callable, default print
            Receives one line when the file is recomputed.
        run_fn : callable, optional
            The job's ``run(options, folder)``; default the registered kind's (given by a worker process that
            may not have the kind registered).
        replace_unreproducible : bool, default False
            If the recomputation does not reproduce a ``verify`` file (the stored run came from another machine
            or library version), make the recomputation the run: its files replace the stored ones
            (``summary.json`` last), so the weights and the CSVs describe one agent; the studies that report the
            run change when their report is rewritten. Default: ``ValueError``, nothing changed.

        Returns
        -------
        pathlib.Path
            ``run.folder / name``.
        """
        import fcntl
        import shutil

        target = run.folder / name
        if target.is_file():
            return target
        if self.state(run) != "done":
            raise ValueError(f"run {run.folder.name} is not done in {self.root} (state {self.state(run)}); run it "
                             f"first, then {name} is there")
        missing = [v for v in verify if not (run.folder / v).is_file()]
        if missing:
            raise ValueError(f"run {run.folder.name} misses {missing}: cannot check a recomputed {name} against it; "
                             "delete the run folder to train it again")
        with open(run.folder / f".{name}.restore.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # a second caller waits here, then finds the file
            if target.is_file():
                return target
            scratch = self.root / f".restore-{run.folder.name}"  # kept when stopped: the next call resumes it
            log(f"recomputing {name} of {run.name}: not in the store (never committed); its CSVs are checked")
            scratch.mkdir(parents=True, exist_ok=True)  # as the runner gives a job its folder
            (run_fn or job_kind(run.kind).run)(dict(run.options), scratch)
            try:
                if not (scratch / name).is_file():
                    raise ValueError(f"job kind {run.kind!r} writes no {name}; nothing to restore")
                differ = next((v for v in verify if (scratch / v).read_bytes() != (run.folder / v).read_bytes()), None)
                if differ is None:
                    os.replace(scratch / name, target)
                elif replace_unreproducible:
                    log(f"recomputing {run.name} did not reproduce its {differ} here (another machine or library "
                        "version): the recomputation replaces the stored run (its CSVs and summary too)")
                    files = sorted(f for f in scratch.iterdir() if f.is_file() and f.name != SUMMARY_FILE)
                    (run.folder / SUMMARY_FILE).unlink()  # not done while its files change: a report skips it
                    for f in (*files, scratch / SUMMARY_FILE):
                        os.replace(f, run.folder / f.name)
                else:
                    raise ValueError(f"recomputing run {run.folder.name} did not reproduce its {differ} (another "
                                     f"machine or library version?); {name} is not restored: rerun with "
                                     "--replace-unreproducible to make the recomputation the run, or delete the run "
                                     "folder to train it again")
            finally:  # done or refuted: the scratch run is of no further use
                shutil.rmtree(scratch, ignore_errors=True)
        return target

    def summary(self, run: StoredRun) -> dict[str, Any]:
        """The ``summary.json`` of a done run.

        Parameters
        ----------
        run : StoredRun
            A done run.

        Returns
        -------
        dict
            Its summary.
        """
        return read_summary(run.folder)
