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
- ``"damaged"`` when it is done but :meth:`RunStore.verify` found a file of it missing, cut short or malformed
  (this store object remembers it until the run is repaired);
- ``"new"`` otherwise.

Integrity: a done run's ``manifest.json`` records the sha256 and size of each of its files (written atomically
right after ``summary.json``). Every study call verifies each run it reports or reads (:meth:`RunStore.verify`):
a missing file, or one whose bytes differ from the manifest, damages the run. A run done before manifests existed
(a legacy run) has its files checked by their form instead (:func:`mpc_bridge.runs.check_run_file`: CSV rows as
long as the header, numbers in ``eval.csv``, JSON that parses, whole zip archives, ``.pt`` that loads as data;
``eval.csv`` must be there) and, if they pass, its manifest is recorded then.
:meth:`RunStore.repair` sets the damaged files aside under ``root/.damaged/`` (nothing is deleted): a damaged CSV
or JSON file makes the whole run new again (the runner recomputes it in the same call); any other file (weights)
is only set aside, and recomputed when a run reads it, checked against the run's CSVs
(:meth:`RunStore.restore_output`), as the weights a committed store never holds.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpc_bridge.io import _jsonable, file_sha256, read_json, write_json
from mpc_bridge.machine import machine_info
from mpc_bridge.runs import check_run_file, portable_summary, read_summary, reference_workload_ms
from studies.jobs import canonical_options, job_kind
from studies.spec import RunSpec

__all__ = ["RunStore", "StoredRun", "Damage", "identity", "STATES", "LOCK_FILE", "MANIFEST_FILE", "DAMAGED_FOLDER"]

STATES = ("new", "partial", "done", "failed", "foreign", "damaged")
JOB_FILE, FAILED_FILE, SUMMARY_FILE, LOCK_FILE = "job.json", "failed.json", "summary.json", ".lock"
MANIFEST_FILE = "manifest.json"
"""A done run's checksums: ``{"format": 1, "files": {name: {"sha256": hex, "bytes": n}}}``."""
MANIFEST_FORMAT = 1
DAMAGED_FOLDER = ".damaged"
"""Folder of the store where :meth:`RunStore.repair` sets damaged files aside (``<run folder>/<UTC time>/``)."""
DATA_SUFFIXES = (".csv", ".json")
"""A damaged file with one of these suffixes (the run's record and tables) makes the whole run be recomputed."""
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


@dataclass(frozen=True)
class Damage:
    """What :meth:`RunStore.verify` found wrong with a done run."""

    run: StoredRun
    """The run."""
    files: tuple[tuple[str, str], ...]
    """``(file name, what is wrong)`` for each damaged file, the first one first."""

    @property
    def data(self) -> bool:
        """Whether a record or table file (:data:`DATA_SUFFIXES`) is damaged: the whole run is recomputed."""
        return any(name.endswith(DATA_SUFFIXES) for name, _ in self.files)

    def reason(self) -> str:
        """``<file> <what is wrong>`` of the first damaged file (and how many more)."""
        (name, why), more = self.files[0], len(self.files) - 1
        return f"{name} {why}" + (f" (and {more} more file(s))" if more else "")

    def line(self) -> str:
        """One line: ``damaged run <name>: <file> <what is wrong>``."""
        return f"damaged run {self.run.name}: {self.reason()}"


def _manifest_names(folder: Path) -> list[str]:
    """The files of a run folder that its manifest covers: all but locks, hidden files, failure notes,
    checkpoints and the manifest itself."""
    return sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")
                  and p.name not in (MANIFEST_FILE, FAILED_FILE) and not p.name.startswith("checkpoint."))


def _entry(path: Path) -> dict[str, Any]:
    return {"sha256": file_sha256(path), "bytes": path.stat().st_size}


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
        self._damaged: dict[str, Damage] = {}  # identity -> the damage verify found (until repaired)
        self._verified: set[str] = set()  # identities verified whole in this object's lifetime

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
            return "damaged" if run.identity in self._damaged else "done"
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
        """Write ``summary.json`` (the done marker) from the job's return value unless the job wrote it, then the
        run's ``manifest.json`` (:meth:`write_manifest`).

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
        self.write_manifest(run)

    # -- integrity ----------------------------------------------------------------------------------------------
    def write_manifest(self, run: StoredRun, names: list[str] | None = None) -> None:
        """Record the checksums of the done run's files in ``manifest.json`` (atomically).

        Parameters
        ----------
        run : StoredRun
            A run whose files are final.
        names : list of str, optional
            Update only these files' entries (others kept; a listed file that is absent is dropped); ``None``:
            every file of the folder, anew.
        """
        path = run.folder / MANIFEST_FILE
        files: dict[str, Any] = {}
        if names is not None:
            old = self._read_manifest(run)
            files = dict(old) if old is not None else {}
        for name in (_manifest_names(run.folder) if names is None else names):
            file = run.folder / name
            if file.is_file():
                files[name] = _entry(file)
            else:
                files.pop(name, None)
        write_json(path, {"format": MANIFEST_FORMAT, "files": files})
        self._damaged.pop(run.identity, None)
        self._verified.add(run.identity)

    def _read_manifest(self, run: StoredRun) -> dict[str, Any] | None:
        """The manifest's ``files``; ``None`` when there is none or it cannot be read (checked as legacy)."""
        try:
            rec = read_json(run.folder / MANIFEST_FILE)
        except (OSError, ValueError):
            return None
        files = rec.get("files") if isinstance(rec, dict) and rec.get("format") == MANIFEST_FORMAT else None
        if not isinstance(files, dict) or not all(isinstance(v, dict) and isinstance(v.get("sha256"), str)
                                                   for v in files.values()):
            return None
        return files

    def _legacy_damage(self, run: StoredRun) -> list[tuple[str, str]]:
        """The damage of a run without a (readable) manifest, judged by each file's form."""
        folder = run.folder
        bad = [(name, why) for name in _manifest_names(folder) if (why := check_run_file(folder / name)) is not None]
        try:
            summary = read_json(folder / SUMMARY_FILE)
        except (OSError, ValueError):
            summary = None
        if not isinstance(summary, dict) and not any(name == SUMMARY_FILE for name, _ in bad):
            bad.insert(0, (SUMMARY_FILE, "is not a JSON object"))
        # Every kind of the committed store writes eval.csv, and a report drops a run without one from its tables
        # ("no curve"). The summary's own file list is no guide: some committed summaries list files the run
        # never had (2 of 46 uav-flights runs list config.json).
        if not (folder / "eval.csv").is_file():
            bad.append(("eval.csv", "is missing"))
        return bad

    def verify(self, run: StoredRun, *, record: bool = True) -> Damage | None:
        """Check a done run's files against its manifest (a legacy run: by their form, then record its manifest).

        A file the manifest lists that is missing, or whose size or sha256 differs, is damage; so is, for a run
        without a manifest, a malformed file (:func:`mpc_bridge.runs.check_run_file`) or a missing ``eval.csv``.
        Missing weights (a file other than CSV or JSON) are no damage: a committed store never holds them, and
        :meth:`restore_output` recomputes them when a run reads them. Cheap to call again: a run found whole is not
        checked twice by one store object.

        Parameters
        ----------
        run : StoredRun
            The run (anything but a done run is left alone: ``None``).
        record : bool, default True
            Record a whole legacy run's manifest; ``False`` writes nothing (``study --status``).

        Returns
        -------
        Damage or None
            What is wrong (the run's :meth:`state` is then ``"damaged"``), ``None`` if it is whole.
        """
        if run.identity in self._verified or not run.folder.is_dir() or not _is_done(run.folder):
            return None
        if self.recorded_identity(run) != run.identity:
            return None  # foreign: never this run's files
        files = self._read_manifest(run)
        bad: list[tuple[str, str]] = []
        if files is None:
            bad = self._legacy_damage(run)
            if not bad:
                if record:
                    self.write_manifest(run)  # legacy and whole: its manifest from now on
                else:
                    self._verified.add(run.identity)
                return None
        else:
            for name, rec in files.items():
                path = run.folder / name
                if not path.is_file():
                    if name.endswith(DATA_SUFFIXES):
                        bad.append((name, "is missing"))
                    continue  # weights: recomputed when read (restore_output)
                size = path.stat().st_size
                if size != rec.get("bytes"):
                    bad.append((name, f"has {size} bytes, its manifest records {rec.get('bytes')} (cut short or "
                                      "changed)"))
                elif file_sha256(path) != rec["sha256"]:
                    bad.append((name, "does not match its manifest's sha256 (changed or corrupt)"))
        if not bad:
            self._verified.add(run.identity)
            return None
        bad.sort(key=lambda item: not item[0].endswith(DATA_SUFFIXES))  # the files that decide the repair first
        damage = Damage(run, tuple(bad))
        self._damaged[run.identity] = damage
        return damage

    def aside(self, run: StoredRun) -> Path:
        """A new, empty folder ``root/.damaged/<run folder>/<UTC time>[-k]/`` to set a run's damaged files in.

        Parameters
        ----------
        run : StoredRun
            The run.

        Returns
        -------
        pathlib.Path
            The folder, made (never one used before: nothing set aside is overwritten).
        """
        base = self.root / DAMAGED_FOLDER / run.folder.name
        base.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        for k in range(10_000):
            path = base / (stamp if k == 0 else f"{stamp}-{k}")
            try:
                path.mkdir()
            except FileExistsError:
                continue
            return path
        raise ValueError(f"cannot make a folder under {base} to set damaged files aside")

    def restore_record(self, run: StoredRun) -> str | None:
        """Rewrite a cut or corrupt ``job.json`` when the run's manifest proves what it held.

        ``job.json`` is the store's own record of the run (kind, canonical options, identity), so its bytes
        follow from the identity asked for; if their sha256 is the one the folder's manifest recorded, the folder
        is this run's and the record is written again. Otherwise the folder stays ``"foreign"``.

        Parameters
        ----------
        run : StoredRun
            The run whose folder's ``job.json`` cannot be read.

        Returns
        -------
        str or None
            One line for the log when the record was rewritten, else ``None``.
        """
        if self.recorded_identity(run) != "corrupt":
            return None
        files = self._read_manifest(run)
        entry = (files or {}).get(JOB_FILE)
        text = json.dumps(_jsonable(self._record(run)), indent=2, sort_keys=True) + "\n"
        if entry is None or hashlib.sha256(text.encode("utf-8")).hexdigest() != entry["sha256"]:
            return None
        write_json(run.folder / JOB_FILE, self._record(run))
        return (f"damaged run {run.name}: {JOB_FILE} cannot be read; rewritten from the run's identity (its manifest's "
                "sha256 matches)")

    def repair(self, damage: Damage) -> str:
        """Set a damaged run's bad files aside under :data:`DAMAGED_FOLDER` so that the runner recomputes them.

        A damaged CSV or JSON file: every file of the run but ``job.json`` is moved aside, and the run is new
        (the runner runs it in the same call). Only other files (weights): those are moved aside and the run
        stays done; they are recomputed when a run reads them (:meth:`restore_output`).

        Parameters
        ----------
        damage : Damage
            What :meth:`verify` found.

        Returns
        -------
        str
            One line for the log: the damage, where the files went and what happens next.
        """
        run = damage.run
        aside = self.aside(run)
        if damage.data:
            names = [p.name for p in run.folder.iterdir() if p.is_file() and p.name not in (JOB_FILE, LOCK_FILE)
                     and not p.name.startswith(".")]
            (run.folder / SUMMARY_FILE).replace(aside / SUMMARY_FILE)  # first: not done while files move
            for name in names:
                if (run.folder / name).is_file():
                    os.replace(run.folder / name, aside / name)
            next_step = "recomputed now"
        else:
            for name, _ in damage.files:
                if (run.folder / name).is_file():
                    os.replace(run.folder / name, aside / name)
            next_step = "recomputed when a run reads it, checked against the run's CSVs"
        self._damaged.pop(run.identity, None)
        self._verified.discard(run.identity)
        return f"{damage.line()}; set aside in {aside}, {next_step}"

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
        if self.state(run) == "damaged":
            return (f"damaged: {self._damaged[run.identity].reason()}; rerun the study (not --report-only) to "
                    "recompute it")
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
                    if (run.folder / MANIFEST_FILE).is_file():
                        self.write_manifest(run, [name])  # the recomputed bytes are the run's now
                elif replace_unreproducible:
                    log(f"recomputing {run.name} did not reproduce its {differ} here (another machine or library "
                        "version): the recomputation replaces the stored run (its CSVs and summary too)")
                    files = sorted(f for f in scratch.iterdir() if f.is_file() and f.name != SUMMARY_FILE)
                    (run.folder / SUMMARY_FILE).unlink()  # not done while its files change: a report skips it
                    for f in files:
                        os.replace(f, run.folder / f.name)
                    os.replace(scratch / SUMMARY_FILE, run.folder / SUMMARY_FILE)
                    self.write_manifest(run)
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
