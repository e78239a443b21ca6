"""The study runner: a grid of runs from a run store, on a local process pool or a Ray cluster.

A study (:class:`studies.spec.Study`) builds a list of :class:`studies.spec.RunSpec`; each is a registered job
kind and its options. The runner

- keys every run by identity in the run store ``OUT/runs`` (:class:`studies.store.RunStore`): a run that two
  studies (or two rows) share is computed once, a run asked with other options is another run, and a folder
  whose recorded identity differs is never reused;
- skips the done runs and starts the others (an interrupted run resumes from its own checkpoint; a failed one
  is retried and, if it fails again, reported as failed);
- starts a run that reads other runs (:attr:`studies.jobs.JobKind.needs`) only once they are done, right after
  them, and first recomputes the files of done runs it reads that a committed store lacks (weights);
- writes ``OUT/NAME/results.csv``, ``summary.md`` (failed runs named there) and PNGs from the done runs only.

Workers: a pool of ``spawn`` processes that ignore SIGINT (the parent handles Ctrl-C), and die with the parent
(``PR_SET_PDEATHSIG`` on Linux plus a thread that watches the parent pid), so a killed study leaves no worker.
Rerunning the same command picks up where it stopped.
"""

from __future__ import annotations

import heapq
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.io import write_json
from mpc_bridge.metrics import DEFAULT_REPS, QUICK_REPS, bootstrap_reps
from studies.jobs import job_kind
from studies.spec import REPORT_SEED_MIN, STUDIES, RunSpec, Study
from studies.store import LOCK_FILE, STATES, SUMMARY_FILE, RunStore, StoredRun

__all__ = ["execute_runs", "run_study", "study_status", "format_status", "study_names", "get_study", "RunsFailed",
           "STORE_FOLDER"]

STORE_FOLDER = "runs"
"""The run store's folder inside a study's ``--out`` (shared by every study written there)."""


class RunsFailed(RuntimeError):
    """Some runs of a study failed; the report was written without them.

    Attributes
    ----------
    folder : pathlib.Path
        The study folder (its ``summary.md`` names the failed runs).
    failed : dict
        ``run name -> error`` for the failed runs.
    """

    def __init__(self, folder: Path, failed: dict[str, str]) -> None:
        self.folder, self.failed = Path(folder), dict(failed)
        super().__init__(f"{len(failed)} run(s) failed and are left out of the report (named in "
                         f"{self.folder / 'summary.md'}; rerun the same command to retry them)")


def _load_catalog() -> None:
    import studies.catalog  # noqa: F401  (registers the built-in studies)


def study_names() -> list[str]:
    """The registered study names, sorted (the built-in ones of :mod:`studies.catalog` included).

    Returns
    -------
    list of str
        The names.
    """
    _load_catalog()
    return sorted(STUDIES)


def get_study(name: str) -> Study:
    """The registered study ``name``.

    Parameters
    ----------
    name : str
        A study name (:func:`study_names`).

    Returns
    -------
    Study
        The study; an unknown name raises ``ValueError`` listing the studies.
    """
    names = study_names()
    if name not in STUDIES:
        raise ValueError(f"name must be a registered study, one of {names}, got {name!r} (mpc-bridge study --list)")
    return STUDIES[name]


# ------------------------------------------------------------------------------------------------- workers
def _die_with_parent(parent: int) -> None:
    """Make this process end when ``parent`` does (PR_SET_PDEATHSIG where there is one, and a watcher thread)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - not glibc
            pass

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True, name="watch-parent").start()
    if os.getppid() != parent:  # the parent died before the hooks were set
        os._exit(1)


def _run_task(kind_fn: Callable, options: dict[str, Any], folder: str) -> Any:
    """Run one job (module-level: picklable for the pool and Ray), holding the run folder's lock.

    Two studies sharing a store may ask for the same run at the same time: the second finds the folder locked
    (an ``flock`` the system releases when its holder dies) and fails with a clear message instead of writing
    into a run in progress.
    """
    path = Path(folder)
    path.mkdir(parents=True, exist_ok=True)
    with open(path / LOCK_FILE, "a") as lock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - no flock (Windows): run unguarded
            return kind_fn(dict(options), path)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"run folder {path} is being computed by another process; rerun this study when "
                               "it is done") from None
        return kind_fn(dict(options), path)


def _worker(tasks: Any, results: Any, parent: int, slots: Any, slot: int) -> None:
    """A pool worker: runs tasks until the ``None`` sentinel; errors go back as text.

    ``slots[slot]`` (shared memory, written before a task starts) tells the parent which task this worker is
    in, should it die there (a queue message could be lost with the process).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends the workers
    _die_with_parent(parent)
    while True:
        task = tasks.get()
        if task is None:
            return
        index, fn, options, folder = task
        slots[slot] = index
        try:
            summary = _run_task(fn, options, folder)
            results.put(("ok", index, summary))
        except BaseException as exc:  # report, never kill the worker over one run
            results.put(("error", index, _error_text(exc)))


def _error_text(exc: BaseException) -> str:
    first = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {first}\n{''.join(traceback.format_exception(exc)).rstrip()}"


def _first_line(text: str) -> str:
    return text.splitlines()[0] if text else ""


_Job = tuple[Callable, dict[str, Any], str]
_Done = Callable[[int, "str | None", Any], None]


class _Pool:
    """``workers`` spawn processes fed from a queue (and restarted when one dies in a task); :meth:`close` ends
    them all."""

    def __init__(self, workers: int, tasks: int) -> None:
        self.ctx = mp.get_context("spawn")
        self.tasks = self.ctx.Queue()
        self.results = self.ctx.Queue()
        self.slots = self.ctx.Array("i", [-1] * (workers + tasks), lock=False)  # task index per worker
        self.procs: dict[int, Any] = {}  # slot -> process
        self.size = workers
        self.finished = False
        for _ in range(workers):
            self._start()

    def _start(self) -> None:
        slot = max(self.procs, default=-1) + 1  # slots are never reused
        p = self.ctx.Process(target=_worker, args=(self.tasks, self.results, os.getpid(), self.slots, slot),
                             daemon=True)
        # Start it with SIGINT ignored (inherited through exec, kept by Python): a Ctrl-C in the terminal
        # reaches the whole process group, and only the parent must act on it.
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            p.start()
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
        self.procs[slot] = p

    def close(self) -> None:
        procs = list(self.procs.values())
        if self.finished:  # every task reported back: the workers are leaving on their sentinels
            deadline = time.monotonic() + 5.0
            for p in procs:
                p.join(max(0.0, deadline - time.monotonic()))
        for p in procs:
            if p.is_alive():
                p.terminate()
        deadline = time.monotonic() + 5.0
        for p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1.0)
        for q in (self.tasks, self.results):
            q.cancel_join_thread()
            q.close()

    def run(self, jobs: list[_Job], plan: _Plan, done: _Done) -> None:
        """Run ``jobs`` in the order ``plan`` gives, at most one per worker at a time (so that a run whose needs
        were just met overtakes the queue)."""
        running: set[int] = set()

        def feed() -> None:
            while len(running) < self.size and (i := plan.take()) is not None:
                fn, options, folder = jobs[i]
                running.add(i)
                self.tasks.put((i, fn, options, folder))

        def report(index: int, error: str | None, summary: Any) -> None:
            running.discard(index)
            done(index, error, summary)
            feed()

        feed()
        reaped: set[int] = set()
        while running:
            try:
                msg, index, payload = self.results.get(timeout=0.5)
            except queue.Empty:
                for slot, p in list(self.procs.items()):
                    if p.exitcode is None or slot in reaped:
                        continue
                    reaped.add(slot)
                    index = self.slots[slot]
                    if p.exitcode != 0 and index in running:  # died in a run (killed, out of memory)
                        self._start()  # in its place (slots are never reused)
                        report(index, f"worker died (exit code {p.exitcode}) while running this job", None)
                if running and not any(p.is_alive() for p in self.procs.values()):
                    for index in sorted(running):
                        report(index, "every worker died before this job reported back", None)
                    while (index := plan.take()) is not None:
                        done(index, "every worker died before this job started", None)
                continue
            if index in running:
                report(index, payload if msg == "error" else None, payload if msg == "ok" else None)
        for slot in self.procs:
            if slot not in reaped:
                self.tasks.put(None)
        self.finished = True


def _run_ray(jobs: list[_Job], plan: _Plan, done: _Done, workers: int, address: str | None) -> None:
    import ray

    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 **({} if address else {"num_cpus": workers}))
    # As many tasks in flight as the cluster has CPUs (no deeper queue, so the plan's order holds).
    size = max(1, int(ray.cluster_resources().get("CPU", workers))) if address else workers
    remote = ray.remote(num_cpus=1, max_retries=0)(_run_task)
    refs: dict[Any, int] = {}

    def feed() -> None:
        while len(refs) < size and (i := plan.take()) is not None:
            refs[remote.remote(*jobs[i])] = i

    try:
        feed()
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            index = refs.pop(ready[0])
            try:
                summary = ray.get(ready[0])
            except Exception as exc:  # one failed run must not sink the others
                cause = getattr(exc, "cause", None) or exc
                done(index, _error_text(cause) if isinstance(cause, BaseException) else str(exc), None)
            else:
                done(index, None, summary)
            feed()
    finally:
        for ref in refs:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


class _Plan:
    """Which task starts next: a task waits until every task it needs is done; among the ready ones, first those
    that needed another (depth first: a training's evaluations run before the next training starts, so weights
    that are never committed are used while they are on disk, and a stop leaves finished work behind), then the
    recomputations of missing files, then the rest in the study's order."""

    def __init__(self, needs: list[set[int]], restores: set[int]) -> None:
        self.needs = [set(n) for n in needs]
        self.users: list[set[int]] = [set() for _ in needs]
        for i, n in enumerate(needs):
            for j in n:
                self.users[j].add(i)
        self.rank = [0 if n else 1 if i in restores else 2 for i, n in enumerate(needs)]
        self.waiting = set(range(len(needs)))
        self.ready = [(self.rank[i], i) for i in range(len(needs)) if not needs[i]]
        heapq.heapify(self.ready)

    def take(self) -> int | None:
        """The next task to start (``None``: none is ready now)."""
        while self.ready:
            _, i = heapq.heappop(self.ready)
            if i in self.waiting:
                self.waiting.discard(i)
                return i
        return None

    def finished(self, i: int, ok: bool) -> list[int]:
        """Record task ``i`` as ended; if it failed, the waiting tasks that needed it (directly or not), which
        will never start: the caller reports them failed."""
        self.waiting.discard(i)
        if ok:
            for u in self.users[i]:
                self.needs[u].discard(i)
                if not self.needs[u] and u in self.waiting:
                    heapq.heappush(self.ready, (self.rank[u], u))
            return []
        lost, stack = [], list(self.users[i])
        while stack:
            u = stack.pop()
            if u in self.waiting:
                self.waiting.discard(u)
                lost.append(u)
                stack.extend(self.users[u])
        return sorted(lost)


def _restore_task(options: dict[str, Any], folder: str) -> dict[str, Any]:
    """Task: recompute the missing ``outputs`` of the done run ``options["run"]`` (module-level: picklable)."""
    started = time.perf_counter()
    run = options["run"]
    store = RunStore(options["root"])
    before = (run.folder / SUMMARY_FILE).read_bytes()  # a replaced run gets its recomputation's summary
    for name in options["outputs"]:
        store.restore_output(run, name, log=lambda s: None, run_fn=options["fn"],
                             replace_unreproducible=options["replace"])
    return {"wall_time_s": time.perf_counter() - started,
            "replaced": (run.folder / SUMMARY_FILE).read_bytes() != before}


def _verified_state(store: RunStore, run: StoredRun, log: Callable[[str], None]) -> str:
    """The run's state after :meth:`studies.store.RunStore.verify`: a damaged done run is repaired (its bad files
    set aside, one line logged) and is then new (recomputed in this call) or, with only weights damaged, done."""
    st = store.state(run)
    if st == "foreign" and (line := store.restore_record(run)) is not None:
        log(line)
        st = store.state(run)
    if st == "done":
        damage = store.verify(run)
        if damage is not None:
            log(store.repair(damage))
            st = store.state(run)
    return st


def _check_checkpoints(store: RunStore, run: StoredRun, log: Callable[[str], None]) -> None:
    """Set aside a checkpoint of a run to do that is cut short, corrupt or would run code when read, or a pickle
    checkpoint of an earlier version (one line each): the run then starts afresh in this call instead of failing
    on it at every call."""
    from mpc_bridge.runs import check_run_file

    for ckpt in sorted(run.folder.glob("checkpoint.*")):
        if not ckpt.is_file() or ckpt.suffix not in (".pt", ".npz", ".pkl"):
            continue
        reason = ("is of an earlier version and never read (a pickle can run code when read)" if ckpt.suffix == ".pkl"
                  else check_run_file(ckpt))
        if reason is None:
            continue
        aside = store.aside(run)
        os.replace(ckpt, aside / ckpt.name)
        log(f"damaged checkpoint of run {run.name}: {ckpt.name} {reason}; set aside in {aside}, the run starts afresh")


def execute_runs(
    specs: Sequence[RunSpec],
    store: RunStore | str | os.PathLike,
    *,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    log: Callable[[str], None] = print,
    replace_unreproducible: bool = False,
) -> dict[str, str]:
    """Run every spec that is not done in ``store`` (each distinct identity once), a run only after those it needs.

    A job kind may declare the runs it reads (:attr:`studies.jobs.JobKind.needs`, e.g. an evaluation of a
    training run's agent): such a run starts once they are done, right after them (before other runs start); a
    needed run that is not done is run first, in this call, whether ``specs`` holds it or not; a done one that
    misses the files it reads (weights are never committed) has them recomputed first, as a task of its own,
    checked against its stored CSVs. A needed run that fails (or whose folder holds another run) fails the runs
    that need it, which never start; the others go on.

    Parameters
    ----------
    specs : sequence of RunSpec
        The runs.
    store : RunStore or path-like
        The run store (or its root folder).
    workers : int, default 1
        Runs at a time: 1 runs in this process, more on a pool of spawn processes (local backend) or as Ray
        tasks of one CPU each.
    backend : {"local", "ray"}
        A local process pool, or Ray tasks on the cluster at ``address``.
    address : str, optional
        Ray cluster address (``backend="ray"`` only); ``None`` starts a local Ray instance.
    log : callable, default print
        Receives one line per finished or failed run (and per recomputed file set).
    replace_unreproducible : bool, default False
        A needed done run whose recomputation does not reproduce its stored CSVs here becomes that recomputation
        (:meth:`studies.store.RunStore.restore_output`); default: the runs that need it fail, saying so.

    Returns
    -------
    dict
        ``identity -> error text`` for the runs that failed (empty when all succeeded).
    """
    check_choice("backend", backend, ("local", "ray"))
    check_positive("workers", workers, integer=True)
    if address is not None and backend != "ray":
        raise ValueError("address is only used with backend 'ray' (add --backend ray, or drop --address)")
    store = store if isinstance(store, RunStore) else RunStore(store)
    entries: dict[str, StoredRun] = {}
    for spec in specs:
        run = store.entry(spec)
        entries.setdefault(run.identity, run)
    failures: dict[str, str] = {}
    pending: list[StoredRun] = []
    for run in entries.values():
        st = _verified_state(store, run, log)
        if st == "done":
            continue
        if st == "foreign":
            failures[run.identity] = store.foreign_reason(run)
            log(f"FAILED {run.name}: {failures[run.identity]}")
            continue
        pending.append(run)
    log(f"{len(entries) - len(pending) - len(failures)} of {len(entries)} runs already done; {len(pending)} to run")
    if not pending:
        return failures
    where = {r.identity: i for i, r in enumerate(pending)}
    asked = len(pending)
    reads: list[list[tuple[StoredRun, tuple[str, ...]]]] = []  # per pending run: the runs it reads, their files
    for run in pending:  # grows: a needed run that is not done is run first, in this call
        reads.append([(store.entry(spec), outputs) for spec, outputs in job_kind(run.kind).required(run.options)])
        for dep, _ in reads[-1]:
            if dep.identity not in where and _verified_state(store, dep, log) not in ("done", "foreign"):
                where[dep.identity] = len(pending)
                pending.append(dep)
    if len(pending) > asked:
        log(f"and {len(pending) - asked} run(s) that those need, not done in the store: run first")
    jobs: list[_Job] = [(job_kind(r.kind).run, r.options, str(r.folder)) for r in pending]
    needs: list[set[int]] = [set() for _ in pending]
    blocked: dict[int, str] = {}
    restore_of: dict[str, int] = {}  # identity of a done run -> its restore task
    restoring: list[StoredRun] = []  # task index - len(pending) -> the done run
    for i, deps in enumerate(reads):
        for dep, outputs in deps:
            if dep.identity in where:
                needs[i].add(where[dep.identity])
                continue
            if store.state(dep) == "foreign":
                blocked[i] = f"needs run {dep.name}, whose folder cannot be used: {store.foreign_reason(dep)}"
                continue
            missing = [o for o in outputs if not (dep.folder / o).is_file()]
            if not missing:
                continue
            if dep.identity not in restore_of:
                restore_of[dep.identity] = len(jobs)
                restoring.append(dep)
                jobs.append((_restore_task, {"run": dep, "root": str(store.root), "outputs": [],
                                             "fn": job_kind(dep.kind).run, "replace": replace_unreproducible},
                             str(dep.folder)))
                needs.append(set())
            k = restore_of[dep.identity]
            jobs[k][1]["outputs"] += [o for o in missing if o not in jobs[k][1]["outputs"]]
            needs[i].add(k)
    plan = _Plan(needs, set(range(len(pending), len(jobs))))
    if restoring:
        log(f"{len(restoring)} done run(s) miss files that runs to do read (never committed): recomputed first, each "
            "checked against its stored CSVs")
    for run in pending:
        store.claim(run)
        _check_checkpoints(store, run, log)
    finished = [0]

    def done(index: int, error: str | None, summary: Any) -> None:
        if index >= len(pending):  # a restore task
            dep = restoring[index - len(pending)]
            what = ", ".join(jobs[index][1]["outputs"])
            if error is None:
                log(f"recomputed {what} of {dep.name} in {summary['wall_time_s'] / 60:.1f} min; " +
                    ("it did not reproduce the stored CSVs here: the recomputation replaced the run (rewrite the "
                     "reports of the studies that share it: --report-only)" if summary["replaced"] else
                     "its CSVs checked"))
            else:
                log(f"FAILED to recompute {what} of {dep.name}: {_first_line(error)}")
            lost = plan.finished(index, error is None)
            why = f"needs {what} of run {dep.name}, which could not be recomputed: {_first_line(error or '')}"
        else:
            run = pending[index]
            if error is None:
                try:
                    store.finish(run, summary if isinstance(summary, dict) else None)
                except Exception as exc:  # e.g. a summary that is not JSON-able
                    error = _error_text(exc)
            finished[0] += 1
            if error is None:
                log(f"[{finished[0]}/{len(pending)}] done {run.name}")
            else:
                failures[run.identity] = error
                store.record_failure(run, error)
                log(f"[{finished[0]}/{len(pending)}] FAILED {run.name}: {_first_line(error)}")
            lost = plan.finished(index, error is None)
            why = f"needs run {run.name}, which failed: {_first_line(error or '')}"
        for j in lost:
            done(j, why, None)

    for i in sorted(blocked):
        if i in plan.waiting:
            plan.waiting.discard(i)
            done(i, blocked[i], None)
    if backend == "ray":
        _run_ray(jobs, plan, done, workers, address)
    elif workers == 1 or len(jobs) == 1:
        while (i := plan.take()) is not None:
            fn, options, folder = jobs[i]
            try:
                summary = _run_task(fn, options, folder)
            except Exception as exc:
                done(i, _error_text(exc), None)
            else:
                done(i, None, summary)
    else:
        pool = _Pool(min(workers, len(jobs)), len(jobs))
        try:
            pool.run(jobs, plan, done)
        finally:
            pool.close()
    return failures


def _check_out(out: str | os.PathLike) -> Path:
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"out {path} is a file; give a folder for the study's results (e.g. --out runs)")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"out {path} is not writable ({exc.strerror or exc}); give a folder you can write "
                         "(e.g. --out runs)") from None
    return path


def _checked_study(name: str, quick: bool, seeds: int | None, first_seed: int | None) -> tuple[Study, list[RunSpec]]:
    study = get_study(name)
    if seeds is not None:
        check_positive("seeds", seeds, integer=True)
    if first_seed is not None:
        check_positive("first_seed", first_seed, strict=False, integer=True)
    specs = list(study.build(quick, seeds, first_seed))
    if not specs:
        raise ValueError(f"study {name!r} built no runs")
    return study, specs


def _env_filter(name: str, entries: Sequence[StoredRun], envs: Sequence[str] | None) -> Callable[[StoredRun], bool]:
    """Which runs :func:`run_study` executes: all, or those whose ``env`` tag is in ``envs`` (checked)."""
    if envs is None:
        return lambda e: True
    known = sorted({str(e.tags.get("env")) for e in entries if e.tags.get("env") is not None})
    unknown = [v for v in envs if v not in known]
    if not envs or unknown:
        raise ValueError(f"envs must name one or more envs of study {name!r}'s grid, {known}; got {list(envs)}")
    wanted = set(envs)
    return lambda e: e.tags.get("env") in wanted


def _locked(folder: Path) -> bool:
    """Whether a process holds the run folder's lock (:func:`_run_task`), i.e. the run is being computed."""
    path = folder / LOCK_FILE
    if not path.is_file():
        return False
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock (Windows)
        return False
    with open(path, "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(lock, fcntl.LOCK_UN)
    return False


def study_status(
    name: str,
    *,
    out: str | os.PathLike,
    quick: bool = False,
    seeds: int | None = None,
    first_seed: int | None = None,
) -> list[dict[str, Any]]:
    """The state of every run of a study in the run store ``out/runs``, without starting or writing anything.

    Parameters
    ----------
    name : str
        A registered study (:func:`study_names`).
    out : str or path-like
        Output root, as given to :func:`run_study`.
    quick, seeds, first_seed
        The preset and seeds, as given to :func:`run_study`.

    Returns
    -------
    list of dict
        One row per distinct run, in the study's order: its tags (``env``, ``method``, ``seed``, ...),
        ``folder`` (the run folder's name), ``state`` (one of :data:`studies.store.STATES`, or ``"running"``
        while a process holds the run's lock; a done run is verified, without writing, and ``"damaged"`` when a
        file of it is missing, cut or malformed) and ``error`` (the first line of a failed, foreign or damaged
        run's error, else empty).
    """
    _, specs = _checked_study(name, quick, seeds, first_seed)
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise ValueError(f"out {root} is a file; give the folder the study writes into (e.g. --out runs)")
    store = RunStore(root / STORE_FOLDER)
    rows, seen = [], set()
    for spec in specs:
        run = store.entry(spec)
        if run.identity in seen:
            continue
        seen.add(run.identity)
        state = store.state(run)
        if state == "done" and store.verify(run, record=False) is not None:  # writes nothing
            state = "damaged"
        error = store.failure(run) if state in ("failed", "foreign", "damaged") else None
        if state in ("new", "partial") and _locked(run.folder):
            state = "running"
        rows.append({**run.tags, "method": run.tags.get("method", run.kind), "folder": run.folder.name,
                     "state": state, "error": _first_line(error or "")})
    return rows


def format_status(name: str, rows: Sequence[dict[str, Any]]) -> str:
    """:func:`study_status` as Markdown: a count per state, then one table row per run.

    Parameters
    ----------
    name : str
        The study's name (the heading).
    rows : sequence of dict
        The rows of :func:`study_status`.

    Returns
    -------
    str
        The Markdown text.
    """
    order = (*STATES, "running")
    counts = {s: sum(r["state"] == s for r in rows) for s in order}
    head = ", ".join(f"{counts[s]} {s}" for s in order if counts[s])
    fixed = ("env", "method", "seed", "folder", "state", "error")
    varying = [k for k in dict.fromkeys(k for r in rows for k in r)
               if k not in fixed and len({str(r.get(k, "")) for r in rows}) > 1]
    columns = ["env", "method", *varying, "seed"]
    lines = [f"# {name}: {counts['done']} of {len(rows)} runs done ({head})", "",
             "| " + " | ".join([*columns, "run", "state"]) + " |", "|---" * (len(columns) + 2) + "|"]
    for r in rows:
        state = f"{r['state']}: {r['error']}" if r["error"] else r["state"]
        cells = ["" if r.get(c) is None else str(r.get(c, "")) for c in columns]
        lines.append("| " + " | ".join([*cells, r["folder"], state]) + " |")
    return "\n".join(lines)


def run_study(
    name: str,
    *,
    out: str | os.PathLike,
    quick: bool = False,
    seeds: int | None = None,
    first_seed: int | None = None,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    envs: Sequence[str] | None = None,
    report_only: bool = False,
    log: Callable[[str], None] = print,
    replace_unreproducible: bool = False,
) -> Path:
    """Run (or resume) a registered study and write ``OUT/NAME/results.csv``, ``summary.md`` and PNGs
    (``OUT/NAME-quick/`` for the quick preset, whose first line says so: quick and full never share a folder).

    Parameters
    ----------
    name : str
        A registered study (:func:`study_names`).
    out : str or path-like
        Output root: the study writes into ``out/NAME`` and keeps its runs in the store ``out/runs``.
    quick : bool, default False
        Use the study's ``--quick`` preset (minutes).
    seeds : int, optional
        Number of seeds; ``None``: the preset's.
    first_seed : int, optional
        First seed; ``None``: the preset's (100). Below 100 the report is marked as development, not results.
    workers : int, optional
        Parallel runs; ``None``: the number of CPUs.
    backend : {"local", "ray"}
        Where runs execute.
    address : str, optional
        Ray cluster address (``backend="ray"`` only).
    envs : sequence of str, optional
        Run only the runs whose ``env`` tag is one of these (a long study one env at a time); the report still
        covers the whole grid, the other runs listed as unfinished unless done. ``None``: every run.
    report_only : bool, default False
        Run nothing: write the report from the runs already done in the store (the others listed as unfinished),
        e.g. while the study runs in another process, or after report code changed.
    log : callable, default print
        Progress lines.
    replace_unreproducible : bool, default False
        See :func:`execute_runs`.

    Returns
    -------
    pathlib.Path
        The study folder. Raises :class:`RunsFailed` (after writing the report) if some runs failed.
    """
    from studies.report import write_report

    study, specs = _checked_study(name, quick, seeds, first_seed)
    if workers is not None:
        check_positive("workers", workers, integer=True)
    check_choice("backend", backend, ("local", "ray"))
    if address is not None and backend != "ray":
        raise ValueError("address is only used with backend 'ray' (add --backend ray, or drop --address)")
    if report_only and (envs is not None or workers is not None or backend != "local" or replace_unreproducible):
        raise ValueError("report_only runs nothing: drop envs, workers, backend and replace_unreproducible (--envs, "
                         "--workers, --backend, --replace-unreproducible)")
    root = _check_out(out)
    store = RunStore(root / STORE_FOLDER)
    entries = [store.entry(s) for s in specs]
    envs = [envs] if isinstance(envs, str) else envs
    chosen = _env_filter(name, entries, envs)
    folder = root / (f"{name}-quick" if quick else name)  # a quick report never shares a folder with a full one
    grid_seeds = sorted({e.tags["seed"] for e in entries if isinstance(e.tags.get("seed"), int)})
    development = any(seed < REPORT_SEED_MIN for seed in grid_seeds)
    # The grid as resolved (the seeds it holds, not the arguments that chose them), so that a later --report-only
    # or a one-env --envs call of the same grid rewrites this file byte-identical.
    write_json(folder / "study.json", {
        "name": name, "quick": quick, "seeds": grid_seeds, "development": development,
        "runs": [{"identity": e.identity, "folder": os.path.relpath(e.folder, folder), "kind": e.kind, **e.tags}
                 for e in entries]})
    if report_only:
        damaged = _verify_all(store, entries, log, "left out of this report: rerun without --report-only to "
                              "recompute it")
        done = sum(store.state(e) == "done" for e in entries)
        log(f"report only: {done} of {len(entries)} runs done" + (f" ({damaged} damaged)" if damaged else "")
            + "; nothing run")
    else:
        execute_runs([s for s, e in zip(specs, entries) if chosen(e)], store, workers=workers or os.cpu_count() or 1,
                     backend=backend, address=address, log=log, replace_unreproducible=replace_unreproducible)
        _verify_all(store, entries, log, "not run in this call (--envs): left out of this report")
    with bootstrap_reps(QUICK_REPS if quick else DEFAULT_REPS):  # a quick report's line 1 says it
        failed = write_report(study, entries, store, folder, development=development, quick=quick)
    log(f"report written to {folder / 'summary.md'}")
    if failed:
        raise RunsFailed(folder, failed)
    return folder


def _verify_all(store: RunStore, entries: Sequence[StoredRun], log: Callable[[str], None], why: str) -> int:
    """Verify every done run a report reads (each once per store object); log one line per damaged run, which the
    report then names as failed. Returns how many are damaged."""
    damaged = 0
    for run in {e.identity: e for e in entries}.values():
        damage = store.verify(run) if store.state(run) == "done" else None
        if damage is not None:
            damaged += 1
            log(f"{damage.line()}; {why}")
    return damaged
