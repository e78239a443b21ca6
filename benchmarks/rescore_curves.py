"""Re-score learning curves kept as JSON lines with the one metrics module (SPEC 8), no training.

Each line holds ``label``, ``env``, ``seed`` and ``curve`` (``[[step, mean evaluation return], ...]``), the format
of the committed ``benchmarks/sample_efficiency*.jsonl`` logs of the old benchmark script. Prints a markdown table
per env: first hold (the headline) and first reach as median [range] with the never count, the AUC (mean
evaluation return over the run) as IQM with its 95% interval, and P(AUC > baseline) with its interval and verdict,
all from :mod:`mpc_bridge.metrics`. Seeds below 100 (development) are refused unless ``--development``.

    python benchmarks/rescore_curves.py benchmarks/sample_efficiency.jsonl \\
        --baseline Pendulum-v1="ours DDPG" --baseline CartPole-v1="ours DQN"
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mpc_bridge.envs import env_spec
from mpc_bridge.metrics import curve_metrics, iqm_interval, probability_of_improvement, seed_summary, verdict

REPORT_SEED_MIN = 100


def _fmt_steps(s: dict) -> str:
    if np.isnan(s["median"]):
        return f"never ({s['n_never']}/{s['n']} never)"
    rng = f"[{s['min']:.0f}, {s['max']:.0f}]" if s["n_never"] == 0 else f"[{s['min']:.0f}, never]"
    return f"{s['median']:.0f} {rng}" + (f" ({s['n_never']}/{s['n']} never)" if s["n_never"] else "")


def rescore(lines: list[dict], baselines: dict[str, str], development: bool = False) -> str:
    """The markdown tables of the re-scored curves.

    Parameters
    ----------
    lines : list of dict
        Parsed JSON lines (``label``, ``env``, ``seed``, ``curve``).
    baselines : dict
        ``env -> label`` of the baseline the P(improvement) column compares with.
    development : bool, default False
        Accept seeds below 100 (the output is then marked as development).

    Returns
    -------
    str
        One markdown table per env.
    """
    low = [r["seed"] for r in lines if r["seed"] < REPORT_SEED_MIN]
    if low and not development:
        raise ValueError(f"the log holds development seeds {sorted(set(low))} (below {REPORT_SEED_MIN}); "
                         "pass --development to score them anyway")
    out = []
    for env in dict.fromkeys(r["env"] for r in lines):
        threshold = env_spec(env).threshold
        labels = list(dict.fromkeys(r["label"] for r in lines if r["env"] == env))
        auc, rows = {}, []
        for label in labels:
            runs = [r for r in lines if r["env"] == env and r["label"] == label]
            ms = [curve_metrics([p[0] for p in r["curve"]], [p[1] for p in r["curve"]], threshold) for r in runs]
            auc[label] = np.array([m["auc"] for m in ms])
            rows.append((label, len(runs), seed_summary([m["first_hold"] for m in ms]),
                         seed_summary([m["first_reach"] for m in ms])))
        iqm = iqm_interval(auc)
        base = baselines.get(env)
        out.append(f"\n{env} (threshold {threshold:g}){' — DEVELOPMENT SEEDS' if low else ''}\n")
        out.append(f"| method | seeds | first hold: median [range] | first reach: median [range] | "
                   f"AUC: IQM [95% CI] | P(AUC > {base}) [95% CI] |")
        out.append("|---|---|---|---|---|---|")
        for label, n, hold, reach in rows:
            p = "—"
            if base in auc and label != base:
                pi, lo, hi = probability_of_improvement(auc[label], auc[base])
                p = f"{pi:.2f} [{lo:.2f}, {hi:.2f}] {verdict(lo, hi, 0.5)}"
            i, lo, hi = iqm[label]
            out.append(f"| {label} | {n} | {_fmt_steps(hold)} | {_fmt_steps(reach)} | {i:.0f} [{lo:.0f}, {hi:.0f}] "
                       f"| {p} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line: ``rescore_curves.py LOG [--baseline ENV=LABEL ...] [--development]``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("log", type=Path)
    parser.add_argument("--baseline", action="append", default=[], metavar="ENV=LABEL")
    parser.add_argument("--development", action="store_true", help="accept seeds below 100")
    args = parser.parse_args(argv)
    try:
        lines = [json.loads(t) for t in args.log.read_text().splitlines() if t.strip()]
        baselines = dict(b.split("=", 1) for b in args.baseline)
        print(rescore(lines, baselines, development=args.development), end="")
    except (OSError, ValueError, KeyError) as exc:
        print(f"rescore_curves: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
