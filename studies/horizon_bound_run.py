"""Run part of study ``horizon-bound`` (some envs) and write the whole study's report.

The full study is hours on the deep envs; its Cliff Walking part is minutes. This runs only the runs of the
named envs into the same run store ``OUT/runs`` that ``mpc-bridge study horizon-bound --out OUT`` uses (same
identities: the full study later reuses them), then writes ``OUT/horizon-bound/`` from every run of the
study's grid, the others listed as unfinished::

    python -m studies.horizon_bound_run --envs CliffWalking-v1 --workers 1 --out results
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from mpc_bridge.io import write_json
from studies.runner import STORE_FOLDER, execute_runs, get_study
from studies.spec import REPORT_SEED_MIN
from studies.store import RunStore

__all__ = ["run_envs", "main"]


def run_envs(envs: Sequence[str], *, out: str | os.PathLike, workers: int = 1, quick: bool = False,
             seeds: int | None = None) -> Path:
    """Run the study's runs on ``envs`` and write the report of the whole grid.

    Parameters
    ----------
    envs : sequence of str
        Env ids of the grid to run (the others are reported as unfinished unless already done).
    out : str or path-like
        Output root (the study folder is ``out/horizon-bound``, the store ``out/runs``).
    workers : int, default 1
        Runs at a time.
    quick : bool, default False
        The quick preset.
    seeds : int, optional
        Seeds per configuration (default the preset's).

    Returns
    -------
    pathlib.Path
        The study folder.
    """
    from studies.report import write_report

    study = get_study("horizon-bound")
    specs = list(study.build(quick, seeds, None))
    known = sorted({s.options["env_id"] for s in specs})
    unknown = sorted(set(envs) - set(known))
    if not envs or unknown:
        raise ValueError(f"envs must name envs of the grid, one or more of {known}; got {list(envs)}")
    root = Path(out)
    store = RunStore(root / STORE_FOLDER)
    execute_runs([s for s in specs if s.options["env_id"] in envs], store, workers=workers)
    entries = [store.entry(s) for s in specs]
    folder = root / study.name
    development = any(isinstance(e.tags.get("seed"), int) and e.tags["seed"] < REPORT_SEED_MIN for e in entries)
    write_json(folder / "study.json", {
        "name": study.name, "quick": quick, "seeds": seeds, "first_seed": None, "development": development,
        "ran_envs": list(envs),
        "runs": [{"identity": e.identity, "folder": os.path.relpath(e.folder, folder), "kind": e.kind, **e.tags}
                 for e in entries]})
    write_report(study, entries, store, folder, development=development)
    return folder


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m studies.horizon_bound_run --envs ENV [ENV ...] [--workers W] --out DIR``."""
    p = argparse.ArgumentParser(prog="python -m studies.horizon_bound_run", description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", required=True)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    folder = run_envs(args.envs, out=args.out, workers=args.workers, quick=args.quick, seeds=args.seeds)
    print(folder / "summary.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
