"""The study runner: a grid of independent runs, on a local process pool or a Ray cluster.

A study is a list of :class:`RunSpec` (each a :class:`learned_mpc.run.TrainOptions` plus the tags that
name it in the results). Every run is a function of its options and seed that writes its CSVs and
checkpoints into its own folder, so the runner only has to:

- skip runs whose folder has a ``done.json`` (written atomically when the run returns);
- start the others (an interrupted run resumes from its own checkpoint);
- gather every run's ``eval.csv`` into one long-format ``results.csv`` with ``summary.md`` and PNGs.

Nothing is lost to Ctrl-C or a killed worker: rerunning the same command picks up where it stopped.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from learned_mpc.run import TrainOptions
from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.io import read_json, write_json

__all__ = ["RunSpec", "Study", "STUDIES", "register_study", "run_study", "execute_runs"]

TAG_COLUMNS = ("study", "env", "method", "horizon", "model", "buffer_size", "seed")


@dataclass(frozen=True)
class RunSpec:
    """One run of a study."""

    run_id: str
    """Folder name of the run inside ``OUT/STUDY/runs/`` (letters, digits, ``-_.=``)."""
    options: TrainOptions
    """What the run is; its ``out`` is set by the runner."""
    tags: dict[str, Any] = field(default_factory=dict)
    """Values of the results' tag columns (``env``, ``method``, ``horizon``, ...) for this run."""

    def __post_init__(self) -> None:
        if not self.run_id or not all(c.isalnum() or c in "-_.=" for c in self.run_id):
            raise ValueError(f"run_id must be letters, digits or '-_.=', got {self.run_id!r}")


@dataclass(frozen=True)
class Study:
    """A named grid of runs and how to report it."""

    name: str
    """CLI name, e.g. ``"paper-cliffwalking"``."""
    description: str
    """One line shown by ``mpc-bridge study --help`` and in ``summary.md``."""
    build: Callable[[bool, int | None], Sequence[RunSpec]]
    """``build(quick, seeds)`` returns the runs (``seeds=None``: the study's default count)."""
    thresholds: dict[str, float]
    """Success threshold of the evaluation return per env id (SPEC section 8)."""
    report: Callable[[list[dict[str, Any]], Path], None] | None = None
    """Optional extra reporting on the gathered rows (figures of the paper), writing into the study folder."""
    x_axis: str = "step"
    """Axis that thresholds and curves are counted on: ``"step"`` (env steps) or ``"episode"``."""

    def __post_init__(self) -> None:
        check_choice("x_axis", self.x_axis, ("step", "episode"))


STUDIES: dict[str, Study] = {}


def register_study(study: Study) -> Study:
    """Add ``study`` to the registry the CLI reads (a later registration of the same name replaces it)."""
    STUDIES[study.name] = study
    return study


def _run_one(options: TrainOptions) -> dict[str, Any]:
    """Run one training run in a worker and mark it done (module-level: picklable for pools and Ray)."""
    import torch

    from learned_mpc.run import train

    torch.set_num_threads(1)
    summary = train(replace(options, progress=False))
    write_json(Path(options.out) / "done.json", summary)
    return summary


def execute_runs(
    specs: Sequence[RunSpec],
    root: Path,
    *,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, str]:
    """Run every spec whose folder under ``root`` has no ``done.json``.

    Parameters
    ----------
    specs : sequence of RunSpec
        The runs.
    root : pathlib.Path
        Folder holding one sub-folder per run.
    workers : int, default 1
        Runs at a time (local backend).
    backend : {"local", "ray"}
        A local process pool, or Ray tasks (one CPU each) on the cluster at ``address``.
    address : str, optional
        Ray cluster address; ``None`` starts a local Ray instance.
    log : callable, default print
        Receives one line per started, finished or failed run.

    Returns
    -------
    dict
        ``run_id -> error text`` for the runs that failed (empty when all succeeded).
    """
    check_choice("backend", backend, ("local", "ray"))
    check_positive("workers", workers, integer=True)
    ids = [s.run_id for s in specs]
    if len(set(ids)) != len(ids):
        raise ValueError("run_id values of a study must be unique")
    pending = [replace(s.options, out=root / s.run_id) for s in specs if not (root / s.run_id / "done.json").exists()]
    log(f"{len(specs) - len(pending)} of {len(specs)} runs already done; {len(pending)} to run")
    failures: dict[str, str] = {}
    if not pending:
        return failures
    if backend == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(address=address, include_dashboard=False, log_to_driver=False,
                     **({} if address else {"num_cpus": workers}))
        remote = ray.remote(num_cpus=1, max_retries=0)(_run_one)
        refs = {remote.remote(o): o for o in pending}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            o = refs.pop(ready[0])
            try:
                ray.get(ready[0])
                log(f"done {o.out.name}")
            except Exception as exc:  # a failed run must not sink the others
                failures[o.out.name] = str(exc)
                log(f"FAILED {o.out.name}: {exc}")
        return failures
    if workers == 1:
        for o in pending:
            try:
                _run_one(o)
                log(f"done {o.out.name}")
            except Exception as exc:
                failures[o.out.name] = traceback.format_exc()
                log(f"FAILED {o.out.name}: {exc}")
        return failures
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(_run_one, o): o for o in pending}
        try:
            for fut in cf.as_completed(futures):
                o = futures[fut]
                try:
                    fut.result()
                    log(f"done {o.out.name}")
                except Exception as exc:
                    failures[o.out.name] = str(exc)
                    log(f"FAILED {o.out.name}: {exc}")
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return failures


def run_study(
    name: str,
    *,
    out: str | os.PathLike,
    quick: bool = False,
    seeds: int | None = None,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
) -> Path:
    """Run (or resume) a registered study and write ``OUT/NAME/results.csv``, ``summary.md`` and PNGs.

    Parameters
    ----------
    name : str
        A registered study (see :data:`STUDIES`).
    out : str or path-like
        Output root; the study writes into ``out/name``.
    quick : bool, default False
        Use the study's ``--quick`` preset (minutes).
    seeds : int, optional
        Number of seeds; ``None``: the study's default.
    workers : int, optional
        Parallel runs; ``None``: the number of CPUs.
    backend : {"local", "ray"}
        Where runs execute.
    address : str, optional
        Ray cluster address (``backend="ray"``).

    Returns
    -------
    pathlib.Path
        The study folder.
    """
    import studies.catalog  # noqa: F401  (registers the built-in studies)
    from studies.report import gather, write_report

    check_choice("name", name, sorted(STUDIES))
    if seeds is not None:
        check_positive("seeds", seeds, integer=True)
    study = STUDIES[name]
    folder = Path(out) / name
    specs = list(study.build(quick, seeds))
    write_json(folder / "study.json", {"name": name, "quick": quick, "seeds": seeds,
                                       "runs": [{"run_id": s.run_id, **s.tags} for s in specs]})
    failures = execute_runs(specs, folder / "runs", workers=workers or os.cpu_count() or 1,
                            backend=backend, address=address)
    rows = gather(specs, folder / "runs", study=name)
    write_report(study, rows, folder)
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed (rerun to retry): {sorted(failures)}")
    return folder


def load_done(run_dir: Path) -> dict[str, Any] | None:
    """The summary a finished run left in ``done.json``, or ``None``."""
    path = Path(run_dir) / "done.json"
    return read_json(path) if path.exists() else None
