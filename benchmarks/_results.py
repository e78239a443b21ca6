"""Write a benchmark's section of ``benchmarks/RESULTS.md`` in place.

Each benchmark owns one section, delimited by ``<!-- BEGIN name -->`` / ``<!-- END name -->`` markers;
rerunning a benchmark replaces its section and leaves the others alone. The write is atomic and
serialised with a lock file, so benchmarks run at the same time do not clobber each other.
"""

from __future__ import annotations

import fcntl
import platform
import re
import sys
from datetime import datetime, timezone
from pathlib import Path

from mpc_bridge.io import atomic_write_text

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
HEADER = (
    "# Benchmark results\n\n"
    "Each section is written by the benchmark it names, with the command that produced it. Times are\n"
    "compared as ratios within one run, because the machines are shared and noisy.\n"
)


def machine_line() -> str:
    """A one-line description of the machine and the date, for a section's header."""
    import os

    return (
        f"{platform.machine()}, {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
        f"{datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}"
    )


def update_section(name: str, markdown: str, path: Path = RESULTS) -> Path:
    """Replace (or append) the section ``name`` of the results file with ``markdown``.

    Parameters
    ----------
    name : str
        Section key, e.g. ``"mpc_solvers"``; letters, digits, ``_`` and ``-``.
    markdown : str
        The section's body (it should start with a ``##`` heading and give the command).
    path : pathlib.Path, optional
        The results file; defaults to ``benchmarks/RESULTS.md``.

    Returns
    -------
    pathlib.Path
        The results file.
    """
    if not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        raise ValueError(f"name must be letters, digits, '_' or '-', got {name!r}")
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    block = f"{begin}\n{markdown.strip()}\n{end}"
    lock = path.with_suffix(".lock")
    with open(lock, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        text = path.read_text(encoding="utf-8") if path.exists() else HEADER
        pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
        text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
        atomic_write_text(path, text)
    return path
