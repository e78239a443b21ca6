"""Gather a study's runs into one tidy CSV, a summary table and learning-curve figures."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mpc_bridge.io import atomic_write, atomic_write_text, read_csv, write_csv
from studies.metrics import curve_metrics

if TYPE_CHECKING:
    from studies.runner import RunSpec, Study

__all__ = ["gather", "write_report", "summary_rows", "RESULT_COLUMNS"]

RESULT_COLUMNS = ("study", "env", "method", "horizon", "model", "buffer_size", "seed", "step", "episode",
                  "eval_return", "eval_return_std")
GROUP = ("env", "method", "horizon", "model", "buffer_size")


def gather(specs: Sequence[RunSpec], root: Path, *, study: str) -> list[dict[str, Any]]:
    """One row per (run, evaluation point), from every run folder that has an ``eval.csv``.

    Parameters
    ----------
    specs : sequence of RunSpec
        The study's runs (their tags become the tag columns).
    root : pathlib.Path
        Folder holding the run folders.
    study : str
        Study name, written in the ``study`` column.

    Returns
    -------
    list of dict
        Long-format rows with :data:`RESULT_COLUMNS`.
    """
    rows = []
    for spec in specs:
        path = Path(root) / spec.run_id / "eval.csv"
        if not path.exists():
            continue
        for r in read_csv(path):
            rows.append({
                "study": study, **{k: spec.tags.get(k, "") for k in RESULT_COLUMNS[1:7]},
                "step": int(r["step"]), "episode": int(r["episode"]),
                "eval_return": float(r["eval_return_mean"]), "eval_return_std": float(r["eval_return_std"]),
            })
    return rows


def _runs(rows: list[dict[str, Any]]) -> dict[tuple, dict[Any, list[dict[str, Any]]]]:
    groups: dict[tuple, dict[Any, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        groups[tuple(r[k] for k in GROUP)][r["seed"]].append(r)
    return groups


def summary_rows(rows: list[dict[str, Any]], thresholds: dict[str, float], x: str = "step") -> list[dict[str, Any]]:
    """Per configuration: seeds, median steps to threshold (reach and hold), AUC and final return.

    Parameters
    ----------
    rows : list of dict
        Rows from :func:`gather`.
    thresholds : dict
        Success threshold per env id.
    x : {"step", "episode"}
        The axis the thresholds are counted on.

    Returns
    -------
    list of dict
        One row per (env, method, horizon, model, buffer_size).
    """
    out = []
    for key, seeds in sorted(_runs(rows).items(), key=lambda kv: tuple(map(str, kv[0]))):
        thr = thresholds.get(key[0], float("nan"))
        ms = [curve_metrics([r[x] for r in rs], [r["eval_return"] for r in rs], thr) for rs in seeds.values()]
        reach = np.array([m["first_reach"] for m in ms])
        hold = np.array([m["first_hold"] for m in ms])
        auc = np.array([m["auc"] for m in ms])
        final = np.array([m["final"] for m in ms])
        out.append({
            **dict(zip(GROUP, key)), "seeds": len(ms), "threshold": thr,
            "reached": int(np.sum(~np.isnan(reach))),
            f"median_{x}s_to_reach": float(np.nanmedian(reach)) if np.any(~np.isnan(reach)) else float("nan"),
            "held": int(np.sum(~np.isnan(hold))),
            f"median_{x}s_to_hold": float(np.nanmedian(hold)) if np.any(~np.isnan(hold)) else float("nan"),
            "auc_mean": float(np.mean(auc)), "auc_std": float(np.std(auc)),
            "final_mean": float(np.mean(final)), "final_std": float(np.std(final)),
        })
    return out


def _markdown(table: list[dict[str, Any]]) -> str:
    if not table:
        return "_no finished runs_\n"
    cols = list(table[0])

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "—" if np.isnan(v) else f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in cols) + " |" for r in table]
    return "\n".join(lines) + "\n"


def _plot(rows: list[dict[str, Any]], env: str, path: Path, x: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    groups = sorted(_runs([r for r in rows if r["env"] == env]).items(), key=lambda kv: str(kv[0]))
    varying = [i for i in range(1, len(GROUP)) if len({k[i] for k, _ in groups}) > 1]
    colors = plt.get_cmap("tab20")
    lows = []
    for j, (key, seeds) in enumerate(groups):
        xs = sorted({r[x] for rs in seeds.values() for r in rs})
        curves = []
        for rs in seeds.values():
            m = {r[x]: r["eval_return"] for r in rs}
            curves.append([m.get(v, np.nan) for v in xs])
        c = np.array(curves, dtype=float)
        mean, std = np.nanmean(c, axis=0), np.nanstd(c, axis=0)
        lows.append(np.nanpercentile(mean, 5))
        label = " ".join(str(key[i]) if GROUP[i] == "method" else f"{GROUP[i]}={key[i]}" for i in varying)
        ax.plot(xs, mean, color=colors(j % 20), lw=1.3, label=f"{label or key[1]} (n={len(curves)})")
        ax.fill_between(xs, mean - std, mean + std, color=colors(j % 20), alpha=0.12, lw=0)
    if lows:  # frame the means, not the first evaluations' spread
        top = max(r["eval_return"] for r in rows if r["env"] == env)
        bottom = min(lows)
        ax.set_ylim(bottom - 0.1 * (top - bottom + 1e-9), top + 0.1 * (top - bottom + 1e-9))
    if x == "episode":
        ax.set_xscale("log")
    ax.set_xlabel("env steps" if x == "step" else "episodes")
    ax.set_ylabel("evaluation return")
    ax.set_title(env)
    ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def write_report(study: Study, rows: list[dict[str, Any]], folder: Path, x: str | None = None) -> None:
    """Write ``results.csv``, ``summary.md`` and one PNG per env into ``folder``.

    Parameters
    ----------
    study : Study
        The study (its thresholds and optional extra report).
    rows : list of dict
        Rows from :func:`gather`.
    folder : pathlib.Path
        The study folder.
    x : {"step", "episode"}, optional
        Curve axis; defaults to the study's ``x_axis``.
    """
    folder = Path(folder)
    write_csv(folder / "results.csv", rows, RESULT_COLUMNS)
    x = x or study.x_axis
    table = summary_rows(rows, study.thresholds, x=x)
    text = f"# {study.name}\n\n{study.description}\n\n" + _markdown(table)
    atomic_write_text(folder / "summary.md", text)
    for env in sorted({r["env"] for r in rows}):
        _plot(rows, env, folder / f"{env.replace('/', '_')}.png", x)
    if study.report is not None:
        study.report(rows, folder)
