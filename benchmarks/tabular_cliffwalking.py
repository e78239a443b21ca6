"""Front-end of the ``tabular-cliffwalking`` study: the paper's Fig. 4a as a fair comparison (SPEC section 8).

The grid and the report are the registered study (:mod:`studies.paper_cliffwalking`): on CliffWalking-v1 the
paper's rows (Q-learning, n-step TD n = 1..6 with ε 0.1, Dyna-Q and Dyna-MPC N = 2, 3, 6 with 20 planning
updates), n-step TD and n-step Sarsa at the equal ε 0.01, n-step tree backup (the off-policy-correct form), and
the compute-matched rows (Dyna-Q with 40 / 60 / 120 planning updates, Dyna-MPC N = 2 with 10); 10 seeds from
100, 500 episodes, greedy evaluation after every episode (step cap from the env registry). The report gives
first hold of the optimal return -13 (headline), first reach, the area under the curve with rliable intervals,
and the compute spent (value updates and model look-ups per real step and until -13 holds). Runs live in the
run store ``OUT/runs``; the paper rows are the very runs of ``paper-cliffwalking`` (same identity), computed once.

This script runs (or resumes) the study and copies its ``summary.md`` into the ``tabular_cliffwalking`` section
of ``benchmarks/RESULTS.md`` (reporting seeds and the full preset only; see ``sample_efficiency.py``).

    python benchmarks/tabular_cliffwalking.py --workers 2 --out runs
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sample_efficiency import front_end  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Run (or resume) the study and write its section of ``benchmarks/RESULTS.md``."""
    return front_end("tabular-cliffwalking", "tabular_cliffwalking",
                     "tabular_cliffwalking: the paper's Fig. 4a as a fair comparison (first hold of -13)",
                     argv, __doc__)


if __name__ == "__main__":
    sys.exit(main())
