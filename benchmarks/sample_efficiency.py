"""Front-end of the ``sample-efficiency`` study: env steps to a held evaluation threshold (SPEC section 8).

The grid, the protocol and the report are the registered study (:mod:`studies.sample_efficiency`): Pendulum-v1
DDPG / DDPG-MPC N = 2, 3 and CartPole-v1 DQN / DQN-MPC N = 2, 3, each with the preset and a 5k buffer, plus the
Stable-Baselines3 peers (job kind ``train-sb3``); 5 seeds from 100, deterministic evaluation over 10 episodes
(Pendulum every 500 of 20k steps, CartPole every 2000 of 50k); first hold as the headline next to first reach
and the area under the curve, with rliable intervals and the probability of improvement over the baseline with
the same buffer. Runs live in the run store ``OUT/runs`` (keyed by identity, shared with every other study
written to ``OUT``), so an interrupted benchmark resumes where it stopped.

This script runs (or resumes) the study and copies its ``summary.md`` into the ``sample_efficiency`` section of
``benchmarks/RESULTS.md``, but only for reporting seeds (``--first-seed`` >= 100) and the full preset: a
development run (``--first-seed`` below 100) or ``--quick`` is never a results table. The earlier runs'
curves (5 evaluation episodes, first reach) are kept in ``sample_efficiency*.jsonl``.

    python benchmarks/sample_efficiency.py --workers 2 --out runs      # the full protocol (hours; 75 runs)
    python benchmarks/sample_efficiency.py --quick --out /tmp/se       # the smoke preset (seconds)
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import machine_line, update_section  # noqa: E402

STUDY = "sample-efficiency"
SECTION = "sample_efficiency"


def front_end(study: str, section: str, title: str, argv: list[str] | None, doc: str) -> int:
    """Run a registered study from a benchmark script and write its summary as a RESULTS.md section.

    Parameters
    ----------
    study : str
        The registered study.
    section : str
        The section of ``benchmarks/RESULTS.md``.
    title : str
        The section's heading.
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).
    doc : str
        The script's docstring (its ``--help``).

    Returns
    -------
    int
        Exit status: 0, 1 when runs failed (named in the summary), 2 for bad arguments.
    """
    from studies.runner import RunsFailed, run_study
    from studies.spec import REPORT_SEED_MIN

    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the study's quick preset (never a results table)")
    parser.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the preset's)")
    parser.add_argument("--first-seed", type=int, default=REPORT_SEED_MIN,
                        help=f"first seed (default {REPORT_SEED_MIN}; below it: development, never a results table)")
    parser.add_argument("--workers", type=int, default=None, help="runs at a time (default: the number of CPUs)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    parser.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    parser.add_argument("--out", default="runs", help=f"output root: OUT/{study} and the run store OUT/runs")
    parser.add_argument("--no-write", action="store_true", help="do not touch benchmarks/RESULTS.md")
    args = parser.parse_args(argv)
    command = f"python benchmarks/{Path(sys.argv[0]).name if argv is None else section + '.py'} " + shlex.join(
        sys.argv[1:] if argv is None else argv)
    try:
        folder = run_study(study, out=args.out, quick=args.quick, seeds=args.seeds, first_seed=args.first_seed,
                           workers=args.workers, backend=args.backend, address=args.address)
        rc = 0
    except RunsFailed as exc:
        print(f"{section}: {exc}", file=sys.stderr)
        folder, rc = exc.folder, 1
    except ValueError as exc:
        print(f"{section}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{section}: interrupted; finished runs are kept, rerun the same command to resume", file=sys.stderr)
        return 130
    body = (folder / "summary.md").read_text(encoding="utf-8").split("\n", 1)[1].lstrip("\n")
    text = f"## {title}\n\n`{command.strip()}`; {machine_line()}.\n\n{body}"
    print(text)
    development = args.quick or args.first_seed < REPORT_SEED_MIN
    if development:
        print(f"{section}: --quick or seeds below {REPORT_SEED_MIN}: a development run, RESULTS.md left as it is",
              file=sys.stderr)
    elif not args.no_write and rc == 0:
        update_section(section, text)
    return rc


def main(argv: list[str] | None = None) -> int:
    """Run (or resume) the study and write its section of ``benchmarks/RESULTS.md``."""
    return front_end(STUDY, SECTION, "Sample efficiency (Pendulum-v1 to -200, CartPole-v1 to 475; first hold)",
                     argv, __doc__)


if __name__ == "__main__":
    sys.exit(main())
