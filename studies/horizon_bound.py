"""Study ``horizon-bound`` (SPEC sections 7 and 8, study 7): the horizon bound from measured proxies next to the N
that learns best.

Grid: N = 1..6 on Pendulum-v1 (DDPG-MPC, tuned preset), CartPole-v1 (DQN-MPC, tuned preset), the UAV
(``mpc_bridge/UAVObstacle-v0``, DDPG-MPC, paper preset with ``paper-uav``'s gate fix eps_m = 0.2) and
CliffWalking-v1 (Dyna-MPC, paper preset), plus
``horizon="auto"`` on the three deep envs (N set at every evaluation point to the argmin of the Thm 4.3 form
from the current proxies, N in 1..6). Equal buffers: every run of an env has the same capacity, and none fills
within its budget (Pendulum 200k for 20k steps, CartPole 100k for 50k, the UAV 100k for 60 episodes), so each
holds its whole history. Seeds from 100: 5 per deep configuration, 10 on Cliff Walking.

Every run logs its proxies while it trains (``proxies.csv``, ``proxy_buckets.csv``; see
:mod:`learned_mpc.proxies` for their definitions, the tabular ones included); the report never reruns
training. Per env, over every proxy point of every fixed-N run (seeds x evaluation points): both bounds as
functions of N (:func:`mpc_bridge.theory.mbpo_bound` as printed, :func:`mpc_bridge.theory.mbpo_bound_prime` the
Thm 4.3 form) at the median proxies, the interquartile band of the per-point curves (each normalised to [0, 1]
over N = 1..6), the argmin at the median proxies and the share of points with each argmin; the measured best N
by area under the curve (IQM with a 95% stratified bootstrap interval, rliable, and P(best > runner-up)) and by
first hold (median over seeds with range). Cliff Walking runs are job kind ``"train-tabular-proxies"``: the
tabular ``"train"`` job plus the proxy log, written from the training loop's per-episode callback.

Outputs besides the runner's ``results.csv``/``runs.csv``/``summary.md``: ``bound.csv`` (SPEC 11), ``proxies.csv``
(every proxy point of every run, tidy), one ``bound_<env>.png`` per env.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mpc_bridge.metrics import verdict
from studies.jobs import job_kind, register_job
from studies.paper_deep import UAV_GATE_FIX
from studies.report import INTERIM_RULE, chance_note, interim_note, planned_counts, run_gate_never_opened, seeds_cell
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, register_study

__all__ = ["STUDY", "build", "FULL", "QUICK", "HORIZONS", "BOUND_COLUMNS", "TABULAR_KIND", "bound_table",
           "report"]

HORIZONS = (1, 2, 3, 4, 5, 6)
"""The fixed horizons of the grid."""
TABULAR_KIND = "train-tabular-proxies"
"""Job kind of the Dyna-MPC runs (the tabular ``"train"`` job with the proxy log)."""

PENDULUM, CARTPOLE, UAV, CLIFF = "Pendulum-v1", "CartPole-v1", "mpc_bridge/UAVObstacle-v0", "CliffWalking-v1"

PAPER_N_STAR = {PENDULUM: 2, CARTPOLE: 2, UAV: 2}
"""The paper's N* "from" equ15/equ16 (CartPole, Pendulum; the UAV runs N = 2); it states none for Cliff Walking."""

FULL: dict[str, Any] = {
    "deep_seeds": 5, "tabular_seeds": 10, "auto": True,
    "envs": {
        PENDULUM: {"algo": "ddpg-mpc", "preset": "tuned", "steps": 20_000, "eval_every": 500, "eval_episodes": 10},
        CARTPOLE: {"algo": "dqn-mpc", "preset": "tuned", "steps": 50_000, "eval_every": 2000, "eval_episodes": 10,
                   "overrides": {"eps_decay_steps": 7000}},
        UAV: {"algo": "ddpg-mpc", "preset": "paper", "episodes": 60, "eval_every": 500, "eval_episodes": 10,
              "overrides": dict(UAV_GATE_FIX)},
        CLIFF: {"algo": "dyna-mpc", "preset": "paper", "episodes": 500},
    },
}
"""The full preset. Pendulum and CartPole follow ``sample-efficiency``'s protocol (Pendulum evaluated every 500
steps; CartPole's exploration decays over 16% of the run after learning starts), so its N = 2 and N = 3 runs are
that study's, shared through the run store. The UAV runs with ``paper-uav``'s gate fix, eps_m = 0.2
(:data:`studies.paper_deep.UAV_GATE_FIX`): at the repository's default 0.05 its model's gate cannot open (two
obstacle-velocity outputs alone hold the held-out error above 0.05), and a shut gate makes every N train the
baseline's target. Measured: 35 runs at 0.05 (30 episodes, seeds 100-104, still in the run store) kept the gate
shut in all 35 and gave identical returns at every N; at 0.2 the gate opened at episode 21 of 30 on dev seed 7, so
the UAV runs 60 episodes."""
QUICK: dict[str, Any] = {
    "deep_seeds": 1, "tabular_seeds": 1, "auto": True, "horizons": (1, 2),
    "envs": {
        PENDULUM: {"algo": "ddpg-mpc", "preset": "tuned", "steps": 600, "eval_every": 200, "eval_episodes": 1,
                   "quick": True, "overrides": {"learning_starts": 200}},
        CLIFF: {"algo": "dyna-mpc", "preset": "paper", "episodes": 30},
    },
}
"""The ``--quick`` preset (a smoke test of the path: minutes)."""

BOUND_COLUMNS = ("env", "N", "gamma", "C_printed", "C_thm43", "C_printed_norm", "C_thm43_norm", "C_printed_norm_q25",
                 "C_printed_norm_q75", "C_thm43_norm_q25", "C_thm43_norm_q75", "argmin_share_C", "argmin_share_C_prime",
                 "eps_m", "eps_pi", "eps_m_prime", "eps_m_runs_N", "eps_pi_runs_N", "eps_m_prime_runs_N", "runs",
                 "auc_median", "auc_iqm", "auc_lo", "auc_hi", "first_hold_median", "first_hold_min", "first_hold_max",
                 "first_hold_n_never", "wall_time_s_median")
"""Columns of ``bound.csv``: one row per (env, N), N = 1..6 and ``auto``; the bounds at the env's median proxies
(``r_max = 1``), their normalised interquartile band over proxy points, and the measured metrics of the N's runs."""
PROXY_TABLE_COLUMNS = ("env", "horizon", "seed", "step", "episode", "gamma", "eps_m", "eps_pi", "slope",
                       "eps_m_prime", "gate", "horizon_used", "argmin_C", "argmin_C_prime")


# ------------------------------------------------------------------------------------------ the tabular job
def _tabular_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    opts = job_kind("train").normalise(options)
    if opts["algo"] != "dyna-mpc":
        raise ValueError(f"job kind {TABULAR_KIND!r} runs dyna-mpc, got algo {opts['algo']!r}; use kind 'train'")
    return opts


def _tabular_tags(options: dict[str, Any]) -> dict[str, Any]:
    return job_kind("train").tags(options)


def _run_tabular(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The ``"train-tabular-proxies"`` job: :func:`learned_mpc.tabular.training.train_tabular` with the proxy log.

    ``proxies.csv`` is rewritten (atomically) at every evaluation point; a resumed run drops the rows after its
    checkpointed episode (measuring that episode from the checkpoint when its row was not written) and
    recomputes the rest, so its rows equal an uninterrupted run's.
    """
    from learned_mpc.proxies import PROXY_COLUMNS, TabularProxyLog
    from learned_mpc.run import TrainOptions
    from learned_mpc.tabular.training import config_from_options, train_tabular
    from mpc_bridge.envs.registry import find_env_spec, make_env
    from mpc_bridge.io import read_csv, write_csv
    from mpc_bridge.runs import NPZ, read_checkpoint

    opts = TrainOptions(**options, out=Path(folder), progress=False, resume=True)
    config = config_from_options(opts)
    spec = find_env_spec(opts.env_id)
    cap = config.eval_max_steps or (spec.step_cap if spec is not None and spec.step_cap else 100)
    log = TabularProxyLog(lambda: make_env(opts.env_id, **config.env_kwargs), config.gamma, int(cap))
    folder = Path(folder)
    path = folder / "proxies.csv"
    if (folder / "summary.json").is_file():  # done (or a record mismatch, which train_tabular names)
        return train_tabular(opts)
    if path.is_file():
        log.load_csv_rows(read_csv(path))
    ckpt = folder / f"checkpoint.{NPZ.suffix}"
    if ckpt.is_file():  # resume: keep the rows up to the checkpoint's episode, measure it if it was missed
        st = read_checkpoint(ckpt, NPZ)["state"]
        log.truncate(int(st["episode"]))
        if int(st["episode"]) % config.eval_every == 0 and (not log.rows or log.rows[-1]["episode"] < st["episode"]):
            log.measure(np.asarray(st["q"]), np.asarray(st["model"]["visited"], dtype=bool), step=st["total_steps"],
                        episode=st["episode"], updates=st["value_updates"], horizon=int(config.horizon))
    else:
        log.truncate(0)

    def callback(run: Any, row: dict[str, Any]) -> None:
        if run.episode % run.config.eval_every == 0:
            log.measure(run.agent.q, run.agent.model.visited, step=run.total_steps, episode=run.episode,
                        updates=run.agent.value_updates, horizon=int(run.config.horizon))
            write_csv(path, log.csv_rows(), (*PROXY_COLUMNS, "greedy"))

    return train_tabular(opts, callback=callback)


register_job(TABULAR_KIND, _run_tabular, normalise=_tabular_normalise, tags=_tabular_tags)


# ---------------------------------------------------------------------------------------------------- grid
def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's runs, seeds outermost.

    Parameters
    ----------
    quick : bool
        The quick preset (:data:`QUICK`) instead of the full one (:data:`FULL`).
    seeds : int, optional
        Seeds per configuration (default: the preset's, 5 deep and 10 tabular).
    first_seed : int, optional
        First seed (default 100).

    Returns
    -------
    list of RunSpec
        ``"train"`` runs of the deep envs (N = 1..6 and ``"auto"``) and ``"train-tabular-proxies"`` runs.
    """
    preset = QUICK if quick else FULL
    start = REPORT_SEED_MIN if first_seed is None else first_seed
    horizons = preset.get("horizons", HORIZONS)
    n_seeds = {"deep": seeds or preset["deep_seeds"], "tabular": seeds or preset["tabular_seeds"]}
    specs: list[RunSpec] = []
    for i in range(max(n_seeds.values())):
        seed = start + i
        for env, cfg in preset["envs"].items():
            tabular = cfg["algo"] == "dyna-mpc"
            if i >= n_seeds["tabular" if tabular else "deep"]:
                continue
            cfg = dict(cfg)
            algo = cfg.pop("algo")
            for n in (*horizons, *(() if tabular or not preset["auto"] else ("auto",))):
                options = {"env_id": env, "algo": algo, "horizon": n, "seed": seed, **cfg}
                specs.append(RunSpec(TABULAR_KIND if tabular else "train", options,
                                     {"method": f"{algo.upper()} N={n}"}))
    return specs


# -------------------------------------------------------------------------------------------------- report
def _f(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def _proxy_points(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    from mpc_bridge.io import read_csv

    points = []
    for r in runs:
        if r.get("status") != "done":
            continue
        path = Path(r["folder"]) / "proxies.csv"
        if not path.is_file():
            continue
        for p in read_csv(path):
            points.append({"env": r["env"], "horizon": r["horizon"], "seed": r["seed"], "step": int(p["step"]),
                           "episode": int(p["episode"]), "gamma": _f(p["gamma"]), "eps_m": _f(p["eps_m"]),
                           "eps_pi": _f(p["eps_pi"]), "slope": _f(p["slope"]), "eps_m_prime": _f(p["eps_m_prime"]),
                           "gate": p["gate"], "horizon_used": p["horizon"], "argmin_C": p["argmin_C"],
                           "argmin_C_prime": p["argmin_C_prime"]})
    return points


def _curves(gamma: float, eps_pi: float, eps_m: float, eps_mp: float) -> tuple[np.ndarray, np.ndarray]:
    from mpc_bridge.theory import mbpo_bound, mbpo_bound_prime

    ns = np.asarray(HORIZONS, dtype=float)
    return mbpo_bound(ns, gamma, eps_pi, eps_m), mbpo_bound_prime(ns, gamma, eps_pi, eps_mp)


def _norm(c: np.ndarray) -> np.ndarray:
    span = float(np.max(c) - np.min(c))
    return np.zeros_like(c) if span <= 0 else (c - np.min(c)) / span


def _wall(folder: str) -> float:
    from mpc_bridge.io import read_json

    try:
        return float(read_json(Path(folder) / "summary.json")["wall_time_s"])
    except (OSError, KeyError, TypeError, ValueError):
        return math.nan


def bound_table(runs: list[dict[str, Any]], points: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], dict]:
    """``bound.csv`` rows and a per-env digest for the summary and the figures.

    Parameters
    ----------
    runs : list of dict
        The report's per-run dicts (tags, ``status``, ``folder``, ``auc``, ``first_hold``).
    points : list of dict
        Every proxy point of the done runs (:func:`_proxy_points`).

    Returns
    -------
    rows : list of dict
        :data:`BOUND_COLUMNS` rows.
    digest : dict
        ``env -> {...}`` (curves, argmins, measured best N, the auto runs' results).
    """
    from mpc_bridge.metrics import iqm_interval, probability_of_improvement, seed_summary

    rows: list[dict[str, Any]] = []
    digest: dict[str, dict[str, Any]] = {}
    for env in sorted({r["env"] for r in runs if r.get("status") == "done"}):
        done = [r for r in runs if r["env"] == env and r.get("status") == "done"]
        defined = [p for p in points if p["env"] == env and p["horizon"] != "auto"
                   and np.isfinite(p["eps_pi"]) and np.isfinite(p["eps_m_prime"])]
        # the bound is about a policy-improvement step: points where the greedy policy did not move (eps_pi = 0:
        # before learning starts, or after convergence) bound nothing and are counted apart
        fixed_pts = [p for p in defined if p["eps_pi"] > 0]
        # runs shared from a study made before proxy logging carry no proxies.csv: their AUC and first hold count
        unlogged = sum(1 for r in done if r["horizon"] != "auto" and not (Path(r["folder"]) / "proxies.csv").is_file())
        d: dict[str, Any] = {"points": len(fixed_pts), "still": len(defined) - len(fixed_pts), "unlogged": unlogged,
                             "fixed_runs": sum(1 for r in done if r["horizon"] != "auto"), "runs": len(done),
                             "gate_shut": sum(run_gate_never_opened(r["folder"]) for r in done)}
        if fixed_pts:
            gamma = float(np.median([p["gamma"] for p in fixed_pts]))
            med = {k: float(np.median([p[k] for p in fixed_pts])) for k in ("eps_m", "eps_pi", "eps_m_prime")}
            q = {k: tuple(float(x) for x in np.percentile([p[k] for p in fixed_pts], [25, 75]))
                 for k in ("eps_m", "eps_pi", "eps_m_prime")}
            c, cp = _curves(gamma, med["eps_pi"], med["eps_m"], med["eps_m_prime"])
            per = [_curves(p["gamma"], p["eps_pi"], p["eps_m"], p["eps_m_prime"]) for p in fixed_pts]
            nc = np.array([_norm(a) for a, _ in per])
            ncp = np.array([_norm(b) for _, b in per])
            share_c = np.bincount([int(np.argmin(a)) for a, _ in per], minlength=len(HORIZONS)) / len(per)
            share_cp = np.bincount([int(np.argmin(b)) for _, b in per], minlength=len(HORIZONS)) / len(per)
            d.update(gamma=gamma, median=med, quartiles=q, C=c, C_prime=cp, C_norm=_norm(c), C_prime_norm=_norm(cp),
                     C_band=np.percentile(nc, [25, 75], axis=0), C_prime_band=np.percentile(ncp, [25, 75], axis=0),
                     C_raw_band=np.percentile([a for a, _ in per], [25, 75], axis=0),
                     C_prime_raw_band=np.percentile([b for _, b in per], [25, 75], axis=0),
                     argmin_C=HORIZONS[int(np.argmin(c))], argmin_C_prime=HORIZONS[int(np.argmin(cp))],
                     share_C=share_c, share_C_prime=share_cp)
        labels = [n for n in (*HORIZONS, "auto") if any(r["horizon"] == n for r in done)]
        auc = {str(n): np.array([r["auc"] for r in done if r["horizon"] == n and np.isfinite(_f(r.get("auc")))])
               for n in labels}
        auc = {k: v for k, v in auc.items() if v.size}
        iqm = iqm_interval(auc) if auc else {}
        hold_values = {str(n): [_f(r.get("first_hold")) for r in done if r["horizon"] == n] for n in labels}
        holds = {k: seed_summary(v) for k, v in hold_values.items()}
        planned = planned_counts([r for r in runs if r["env"] == env], lambda r: str(r["horizon"]))
        d.update(iqm=iqm, holds=holds, auc=auc, hold_values=hold_values, planned=planned)
        fixed_iqm = {k: v for k, v in iqm.items() if k != "auto"}
        if fixed_iqm:
            order = sorted(fixed_iqm, key=lambda k: -fixed_iqm[k][0])
            d["best_auc"] = order[0]
            if len(order) > 1:
                d["p_best_vs_next"] = (order[1], probability_of_improvement(auc[order[0]], auc[order[1]]))
            if "auto" in auc:
                d["p_auto_vs_best"] = probability_of_improvement(auc["auto"], auc[order[0]])
            star = str(PAPER_N_STAR.get(env, ""))
            if star in auc and star != order[0]:
                d["p_best_vs_star"] = probability_of_improvement(auc[order[0]], auc[star])
                d["star"] = star
        fh = {k: v for k, v in holds.items() if k != "auto" and np.isfinite(v["median"])}
        d["best_hold"] = min(fh, key=lambda k: fh[k]["median"]) if fh else None
        walls = {str(n): float(np.median([_wall(r["folder"]) for r in done if r["horizon"] == n])) for n in labels}
        d["wall"] = walls
        auto_pts = [p for p in points if p["env"] == env and p["horizon"] == "auto" and p["argmin_C_prime"] != ""]
        if auto_pts:
            used = [int(float(p["horizon_used"])) for p in auto_pts]
            d["auto_used"] = np.bincount(used, minlength=max(HORIZONS) + 1)[1:] / len(used)
        digest[env] = d
        for i, n in enumerate((*HORIZONS, "auto")):
            if n not in labels and n == "auto":
                continue
            key = str(n)
            row: dict[str, Any] = {"env": env, "N": n, "runs": sum(r["horizon"] == n for r in done)}
            if fixed_pts and n != "auto":
                npts = [p for p in fixed_pts if p["horizon"] == n]
                row.update(gamma=d["gamma"], C_printed=float(d["C"][i]), C_thm43=float(d["C_prime"][i]),
                           C_printed_norm=float(d["C_norm"][i]), C_thm43_norm=float(d["C_prime_norm"][i]),
                           C_printed_norm_q25=float(d["C_band"][0][i]), C_printed_norm_q75=float(d["C_band"][1][i]),
                           C_thm43_norm_q25=float(d["C_prime_band"][0][i]),
                           C_thm43_norm_q75=float(d["C_prime_band"][1][i]),
                           argmin_share_C=float(d["share_C"][i]), argmin_share_C_prime=float(d["share_C_prime"][i]),
                           **d["median"])
                if npts:
                    row.update(eps_m_runs_N=float(np.median([p["eps_m"] for p in npts])),
                               eps_pi_runs_N=float(np.median([p["eps_pi"] for p in npts])),
                               eps_m_prime_runs_N=float(np.median([p["eps_m_prime"] for p in npts])))
            if key in auc:
                row.update(auc_median=float(np.median(auc[key])), auc_iqm=iqm[key][0], auc_lo=iqm[key][1],
                           auc_hi=iqm[key][2])
            if key in holds:
                h = holds[key]
                row.update(first_hold_median=h["median"], first_hold_min=h["min"], first_hold_max=h["max"],
                           first_hold_n_never=h["n_never"])
            row["wall_time_s_median"] = walls.get(key, math.nan)
            rows.append(row)
    return rows, digest


def _num(v: Any, digits: int = 3) -> str:
    x = _f(v)
    return "never" if not math.isfinite(x) else f"{x:.{digits}g}"


def _plot(env: str, d: dict[str, Any], path: Path) -> None:
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ns = np.asarray(HORIZONS)
    ax = axes[0]
    if "C" in d:  # magnitudes on a log axis (scaled to [0, 1] each, unlike bounds had looked alike)
        for key, band, label, colour in (("C", "C_raw_band", "equ15 as printed C(N)", "C0"),
                                         ("C_prime", "C_prime_raw_band", "Thm 4.3 form C'(N)", "C3")):
            values = np.asarray(d[key], dtype=float)
            best = int(np.argmin(values))
            ax.plot(ns, values, "o-", color=colour, label=f"{label}: argmin N = {ns[best]}")
            ax.fill_between(ns, d[band][0], d[band][1], color=colour, alpha=0.2)
            ax.plot([ns[best]], [values[best]], marker="*", ms=14, color=colour, mec="k", ls="")
        ax.set_yscale("log")
        ax.set_title(f"bounds at the median proxies (star: argmin)\n(band: IQR over {d['points']} proxy points)",
                     fontsize=9)
    else:
        ax.set_title("no proxy points", fontsize=9)
    ax.set_xlabel("N")
    ax.set_ylabel("bound on the return gap (r_max = 1, log scale)")
    ax.legend(fontsize=7)
    labels = [k for k in [*(str(n) for n in HORIZONS), "auto"] if k in d["auc"]]
    xs = [max(HORIZONS) + 1.5 if k == "auto" else float(k) for k in labels]
    ax = axes[1]
    for x, k in zip(xs, labels):
        v = d["auc"][k]
        ax.plot([x] * v.size, v, ".", color="0.6")
        m, lo, hi = d["iqm"][k]
        ax.errorbar([x], [m], yerr=[[m - lo], [hi - m]], fmt="o", color="C2" if k == "auto" else "k", capsize=3)
    ax.set_xticks(xs, labels)
    ax.set_xlim(0.5, max(HORIZONS) + 2)
    ax.set_xlabel("N")
    ax.set_ylabel("mean evaluation return (AUC)")
    ax.set_title("measured: AUC IQM, 95% bootstrap CI (dots: seeds)"
                 + ("\nthe gate stayed shut in every run: N changed nothing" if _all_shut(d) else ""), fontsize=9)
    ax = axes[2]
    from mpc_bridge.envs import find_env_spec

    spec = find_env_spec(env)
    if spec is None or spec.threshold is None:
        ax.text(0.5, 0.5, "no threshold:\nthe env defines none,\nso no first hold", ha="center", va="center",
                transform=ax.transAxes, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title("measured: first hold", fontsize=9)
    else:
        for x, k in zip(xs, labels):
            h = d["holds"].get(k)
            if h is None:
                continue
            held = [v for v in d["hold_values"].get(k, []) if math.isfinite(v)]
            ax.plot([x] * len(held), held, ".", color="0.6")
            if math.isfinite(h["median"]):
                ax.errorbar([x], [h["median"]], yerr=[[h["median"] - h["min"]], [h["max"] - h["median"]]], fmt="o",
                            color="C2" if k == "auto" else "k", capsize=3)
            else:
                ax.annotate("median:\nnever", (x, 0.5), xycoords=("data", "axes fraction"), ha="center", va="center",
                            fontsize=7)
        ax.set_xticks(xs, [f"{k}\n{d['holds'][k]['n_never']}/{d['holds'][k]['n']}\nnever" if k in d["holds"]
                           and d["holds"][k]["n_never"] else k for k in labels])
        ax.set_xlim(0.5, max(HORIZONS) + 2)
        ax.set_xlabel("N")
        ax.set_ylabel("first hold (env steps)")
        ax.set_title("measured: first hold, median and range\n(dots: seeds that held)", fontsize=9)
    fig.suptitle(env, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _settle(x: np.ndarray, y: np.ndarray, v: str) -> str:
    """``", seeds to settle: ..."`` for an inconclusive comparison (:func:`studies.report.seeds_cell`), else ``""``."""
    cell = seeds_cell(x, y, v != "inconclusive")
    return f", seeds to settle: {cell}" if cell else ""


def _interim(d: Mapping[str, Any], a: str, b: str) -> str:
    """``", interim: ..."`` when N = ``a`` or N = ``b`` has fewer done runs with an AUC than the grid plans."""
    done = (d["auc"][a].size, d["auc"][b].size)
    plan = (d.get("planned", {}).get(a, done[0]), d.get("planned", {}).get(b, done[1]))
    return f", {interim_note(done, plan)}" if done != plan else ""


def _comparisons(digest: Mapping[str, Mapping[str, Any]]) -> list[tuple[np.ndarray, np.ndarray, Any]]:
    """Every P(improvement) the summary reads a verdict on: best vs runner-up, auto vs best, best vs the paper's N*."""
    out = []
    for d in digest.values():
        if _all_shut(d) or d.get("best_auc") is None:
            continue
        best = d["best_auc"]
        if "p_best_vs_next" in d:
            out.append((d["auc"][best], d["auc"][d["p_best_vs_next"][0]], d["p_best_vs_next"][1]))
        if "p_auto_vs_best" in d:
            out.append((d["auc"]["auto"], d["auc"][best], d["p_auto_vs_best"]))
        if "p_best_vs_star" in d:
            out.append((d["auc"][best], d["auc"][d["star"]], d["p_best_vs_star"]))
    return out


def _all_shut(d: Mapping[str, Any]) -> bool:
    """Whether every done run of an env kept its model gate shut (N then changes nothing)."""
    return bool(d.get("runs")) and d.get("gate_shut", 0) == d["runs"]


def _verdicts(env: str, d: dict[str, Any]) -> list[str]:
    star = PAPER_N_STAR.get(env)
    if star is None:
        return ["- paper claim: none (the paper states no N* for this env)"]
    out = []
    shut = _all_shut(d)
    if "argmin_C" in d:
        word = "agrees" if d["argmin_C"] == star else "disagrees"
        out.append(f"- paper claim 'equ15/equ16 give N* = {star}': **{word}**"
                   f" (the printed bound's argmin from the measured proxies is N = {d['argmin_C']}; the Thm 4.3 form's "
                   f"is N = {d['argmin_C_prime']})")
    best = d.get("best_auc")
    if shut:
        out.append(f"- paper claim 'N* = {star} learns best': **untestable here** (the gate stayed shut in every run: "
                   "no N entered training)")
    elif best is not None:
        if best == str(star):
            out.append(f"- paper claim 'N* = {star} learns best' (AUC): **agrees** (N = {star} has the highest IQM)")
        elif "p_best_vs_star" in d:
            p, lo, hi = d["p_best_vs_star"]
            v = verdict(lo, hi, 0.5)
            word = {"agrees": "disagrees", "disagrees": "agrees", "inconclusive": "inconclusive"}[v]
            out.append(f"- paper claim 'N* = {star} learns best' (AUC): **{word}** (P(N={best} > N={star}) = {p:.2f} "
                       f"[{lo:.2f}, {hi:.2f}]{_settle(d['auc'][best], d['auc'][str(star)], v)}"
                       f"{_interim(d, best, str(star))})")
    return out


def _env_text(env: str, d: dict[str, Any]) -> str:
    lines = [f"### {env}", ""]
    if "C" in d:
        med, q = d["median"], d["quartiles"]
        lines.append(f"Proxies over {d['points']} points (seeds x evaluation points of the fixed-N runs where the "
                     f"greedy policy moved, eps_pi > 0; {d['still']} more points had eps_pi = 0), median [IQR]: "
                     + ", ".join(f"{k} {_num(med[k])} [{_num(q[k][0])}, {_num(q[k][1])}]"
                                 for k in ("eps_m", "eps_pi", "eps_m_prime")) + f"; gamma {d['gamma']:g}.")
        if d["unlogged"]:
            lines.append(f"{d['unlogged']} of the {d['fixed_runs']} fixed-N runs logged no proxies (shared from a "
                         "study run before proxy logging existed): their AUC and first hold count, their proxies do "
                         "not.")
        share = ", ".join(f"N={n} at {round(s * d['points'])}" for n, s in zip(HORIZONS, d["share_C_prime"]) if s > 0)
        ones = round(d["share_C"][0] * d["points"])
        lines += ["", f"- argmin of equ15 as printed: **N = {d['argmin_C']}** (N = 1 at {ones} of the {d['points']} "
                      "points)",
                  f"- argmin of the Thm 4.3 form: **N = {d['argmin_C_prime']}** (per point: {share} of them)"]
    else:
        lines.append("No proxy points (no done run logged a defined eps_pi).")
    if _all_shut(d):
        lines.append(f"- **the model gate stayed shut in all {d['runs']} runs** (the model never passed the gate's "
                     "eps_m): every N trained the baseline's one-step target, so N changed nothing (same returns at "
                     "every N) and no best N is measured on this env at this preset")
    elif d.get("gate_shut"):
        lines.append(f"- the model gate stayed shut in {d['gate_shut']} of the {d['runs']} runs (they trained the "
                     "baseline's one-step target whatever their N)")
    if d.get("best_auc") is not None and not _all_shut(d):
        m, lo, hi = d["iqm"][d["best_auc"]]
        text = f"- measured best N by AUC (IQM): **N = {d['best_auc']}**, {_num(m, 4)} [{_num(lo, 4)}, {_num(hi, 4)}]"
        if "p_best_vs_next" in d:
            nxt, (p, plo, phi) = d["p_best_vs_next"]
            v = verdict(plo, phi, 0.5)
            beats = {"agrees": "beats the runner-up", "inconclusive": "inconclusive against the runner-up",
                     "disagrees": "does not beat the runner-up"}[v]
            text += f"; P(N={d['best_auc']} > N={nxt}) = {p:.2f} [{plo:.2f}, {phi:.2f}] ({beats}"
            text += _settle(d["auc"][d["best_auc"]], d["auc"][nxt], v) + _interim(d, d["best_auc"], nxt) + ")"
        lines.append(text)
    bh = d.get("best_hold")
    if _all_shut(d):
        pass
    elif bh is not None:
        h = d["holds"][bh]
        lines.append(f"- measured best N by first hold (median): **N = {bh}**, {_num(h['median'], 5)} steps "
                     f"(range {_num(h['min'], 5)}-{_num(h['max'], 5)}, {h['n_never']}/{h['n']} never)")
    else:
        lines.append("- measured best N by first hold: none (no N holds the threshold at a median seed, or the env "
                     "has no threshold)")
    if "auto" in d["iqm"]:
        m, lo, hi = d["iqm"]["auto"]
        h = d["holds"].get("auto", {})
        used = d.get("auto_used")
        from mpc_bridge.envs import find_env_spec

        spec = find_env_spec(env)
        hold = ("no threshold" if spec is None or spec.threshold is None
                else f"first hold median {_num(h.get('median'), 5)}")
        text = f"- horizon='auto': AUC IQM {_num(m, 4)} [{_num(lo, 4)}, {_num(hi, 4)}], {hold}"
        if used is not None:
            text += "; N chosen at its proxy points: " + ", ".join(f"N={i + 1} {s:.0%}" for i, s in enumerate(used)
                                                                    if s > 0)
            mean_n = float(np.dot(np.arange(1, len(used) + 1), used))
            text += f" (mean N {mean_n:.1f}: the MPC target's cost grows with N, whatever the machine)"
        if "p_auto_vs_best" in d and not _all_shut(d):
            p, plo, phi = d["p_auto_vs_best"]
            text += f"; P(auto > best fixed N={d['best_auc']}) = {p:.2f} [{plo:.2f}, {phi:.2f}]"
            v = verdict(plo, phi, 0.5)
            text += (f" ({v}{_settle(d['auc']['auto'], d['auc'][d['best_auc']], v)}"
                     f"{_interim(d, 'auto', d['best_auc'])})")
        fixed_walls = [w for k, w in d["wall"].items() if k != "auto" and math.isfinite(w)]
        if fixed_walls and math.isfinite(d["wall"].get("auto", math.nan)):
            # the like-for-like cost: auto against the fixed N it chose most often (a median over every fixed N
            # mixes the cheap short horizons in)
            modal = str(int(np.argmax(used)) + 1) if used is not None else str(d.get("best_auc", ""))
            ref = d["wall"].get(modal, math.nan)
            if math.isfinite(ref):
                text += (f"; median wall time {d['wall']['auto']:.0f} s against {ref:.0f} s for the fixed N={modal} "
                         f"it chose most ({d['wall']['auto'] / ref:.2f}x; {np.median(fixed_walls):.0f} s the median "
                         "over every fixed N)")
            else:
                text += (f"; median wall time {d['wall']['auto']:.0f} s against {np.median(fixed_walls):.0f} s over "
                         "every fixed N")
            text += (" (medians over seeds, each run on the machine it ran on: runs made in different sessions may "
                     "have run at different speeds)")
        lines.append(text)
    lines += _verdicts(env, d)
    return "\n".join(lines) + "\n"


def report(rows: list[dict[str, Any]], runs: list[dict[str, Any]], folder: Path) -> str:
    """The study's extra report: ``bound.csv``, ``proxies.csv``, ``bound_<env>.png`` and the summary section.

    Parameters
    ----------
    rows : list of dict
        ``results.csv`` rows (unused: the metrics come per run).
    runs : list of dict
        One dict per run (tags, ``status``, ``folder``, metrics).
    folder : pathlib.Path
        The study folder.

    Returns
    -------
    str
        Markdown appended to ``summary.md``.
    """
    from mpc_bridge.io import write_csv

    folder = Path(folder)
    points = _proxy_points(runs)
    write_csv(folder / "proxies.csv", points, PROXY_TABLE_COLUMNS)
    table, digest = bound_table(runs, points)
    write_csv(folder / "bound.csv", table, BOUND_COLUMNS)
    parts = ["## The horizon bound against the measured best N", "",
             "Bounds with r_max = 1 from the proxies each run logged while it trained (`learned_mpc.proxies`: "
             "eps_m = held-out model error over the state scale, eps_pi = greedy-policy shift between successive "
             "evaluation points over the action range on fixed probe states, eps_m' = eps_m + eps_pi max(slope, 0) "
             "with the slope fitted from the model's error on buffer data of older policies; on Cliff Walking "
             "eps_m = share of the greedy path's state-action pairs the table has not visited, eps_pi = share of "
             "states whose greedy action changed, slope 0: a deterministic table is exact on all its data). "
             "Curves in `bound_<env>.png`, numbers in `bound.csv`.", ""]
    for env, d in digest.items():
        _plot(env, d, folder / f"bound_{env.replace('/', '_')}.png")
        parts.append(_env_text(env, d))
    note = chance_note(_comparisons(digest), "comparisons")
    if note:
        parts += ["### Chance and power", "", note, ""]
    pending = sorted({r["env"] for r in runs if r.get("status") != "done"})
    if pending:
        n = sum(r.get("status") != "done" for r in runs)
        parts.append(f"**Pending:** {n} runs not finished, on {', '.join(pending)}; no number above comes from them. "
                     "The full study: `mpc-bridge study horizon-bound --workers 2 --out results` (finished runs in "
                     "the store are reused). " + INTERIM_RULE + "\n")
    return "\n".join(parts)


STUDY = register_study(Study(
    name="horizon-bound",
    description="The horizon bound (equ15 as printed and MBPO's Thm 4.3 form) from proxies logged during training, "
                "N=1..6 and horizon='auto', against the measured best N on Pendulum, CartPole, the UAV and Cliff "
                "Walking.",
    build=build,
    x_axis="step",
    report=report,
    cpu_hours="Cliff Walking: 60 runs, 1925 s of run time (33 min wall, 1 worker, on the shared 2-core machine at "
              "load ~12); CartPole: 35 runs, 25 new ones 1.27 h of summed run wall time (98-265 s each, 2 "
              "workers), the other 10 sample-efficiency's; the UAV: 35 runs, 1.64 h of summed run wall time "
              "(84-248 s each, 2 workers, on a machine measured ~4x slower than the CartPole one, with a test "
              "suite beside it); Pendulum: 35 runs, 10 sample-efficiency's (200-500 s each there), the 25 new ones "
              "7.62 h of summed run wall time: seed 100's fixed N 239-522 s each on the first machine, seed 100's "
              "auto and N = 1 seeds 101-102, N = 4-6 seed 101 1401-3608 s each on the ~5x slower machines of the "
              "morning of 2026-12-22, the 15 finished later that day 315-963 s each (reference workload 2.5-4.6 ms; "
              "some resumed from the morning's checkpoints, their wall time summed over both; 1-2 workers)"))
