"""Study ``safety-filter`` (issue 28 part 4): learning under a predictive safety filter, and what it costs.

DDPG and DDPG-MPC (N = 2), each with and without the :class:`linear_mpc.SafetyFilter` of the env's plant
declaration (:func:`studies.safety.safety_monitor`: every training and evaluation action filtered, the agent
learning from the applied action), nominal and under model mismatch (the filter keeps the *nominal* model: under
mismatch it is only as safe as that model, which is what the study measures), on:

- ``mpc_bridge/CartPoleContinuous-v0``: the cart and angle limits (|x| <= 2.4 m, |theta| <= 12 deg; the filter
  keeps 0.9 of them on the linearisation at upright, the declaration's ``safe_tighten``), at the mismatch
  settings of classical-vs-learned (pole length x2.5, x3, actuator gain x0.3, velocity noise 0.1);
- ``safety/BoundedMass-v0``: a python-control plant through ``from_control``, a mass pushed by a bounded force
  (``x'' = u / m``, dt 0.1 s, |u| <= 1) whose speed bound |v| <= 0.5 the reward ``-(x'Gx + u'Eu)`` pushes against
  (G = diag(1, 0.1), E = 0.01: the fastest way home is faster than the bound); mismatch: mass x0.5 and x2, and
  process noise 0.05 on both states.

- ``mpc_bridge/UAVObstacle-v0`` in velocity mode (``UAV_ENV_KWARGS``: the filter's input, the realised velocity,
  is then the action itself; episodes capped at 200 steps so that a budget holds more obstacle encounters): the
  clearance from the moving obstacle, kept by :class:`studies.safety.UAVKeepOutFilter` (the keep-out half-planes
  linearised along the stored plan, re-linearised each step, as the keep-out MPC does; the obstacle predicted from
  the observations); violations are the steps inside the keep-out radius; mismatch: classical-vs-learned's (speed
  gain x0.5, obstacle x2 and x3 faster).

Seeds from 100 up (SPEC 8); quick preset: one seed, nominal and the strongest mismatch per env, 1500 / 1000 steps
and the quick networks. Metrics per run (job kind ``"train-safety"``, the run's own ``episodes.csv``, ``eval.csv``
and ``timing.csv``): cumulative training violations, evaluation violations (final evaluation and all evaluations),
final and mean evaluation return, intervention rate, filter compute per step; across seeds the interquartile mean
with a 95% stratified bootstrap interval (:mod:`mpc_bridge.metrics`, rliable).

Results: ``safety.csv`` (one row per run), ``safety_curves.csv`` (cumulative training violations on a step grid,
the data of the first figure), ``violations_vs_steps.png``, ``return_vs_violations.png`` and the answer in
``summary.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import control
import numpy as np

from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.envs import find_env_spec, from_control
from mpc_bridge.io import read_csv, read_json, write_csv
from mpc_bridge.metrics import MIN_VERDICT_SEEDS
from studies import classical_vs_learned as cvl
from studies.jobs import canonical_options, register_job
from studies.safety import SOLVERS, UAV_HORIZON
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, register_study

__all__ = ["STUDY", "build", "MASS", "ENVS", "SETTINGS", "QUICK_SETTINGS", "BUDGETS", "QUICK_BUDGETS", "report",
           "SAFETY_COLUMNS", "register_mass"]

STUDY_NAME = "safety-filter"
CARTPOLE_C = cvl.CARTPOLE_C
MASS = "safety/BoundedMass-v0"
UAV = cvl.UAV
ENVS = (CARTPOLE_C, MASS, UAV)
UAV_ENV_KWARGS = {**dict(find_env_spec(UAV).get_plant().env_kwargs), "max_steps": 200}
"""The UAV's env keywords in this study (added to every UAV run's ``env_kwargs``): its declaration's (velocity mode,
the mode the classical controllers and the filter's model run in) and 200-step episodes."""
ENV_KWARGS = {UAV: UAV_ENV_KWARGS}
"""Env keywords per env, where the study sets any (the other envs' runs keep the options they had before)."""
SEEDS, QUICK_SEEDS = 5, 1
FILTER_HORIZON = 10
"""The filter's N on both envs (the cart-pole's invariant set at N = 10: 126 terminal rows; 0.26 ms a DAQP solve)."""
FILTER = {CARTPOLE_C: {"horizon": FILTER_HORIZON}, MASS: {"horizon": FILTER_HORIZON, "e_scale": 1000.0},
          UAV: {"horizon": UAV_HORIZON}}
"""The filter per env (:func:`studies.safety.safety_monitor` keywords). The mass's terminal set is the LQR's of
(G, 1000 E) = (diag(1, 0.1), 10): with the plant's own E = 0.01 the aggressive LQR's invariant set is so small that
starts at |position| 2 cannot reach it in N = 10 steps at |speed| <= 0.5 (65 violations in 10 episodes of pushed
and random proposals, filter failures on 89 steps); with 1000 E none (and none at N = 20)."""

Setting = cvl.Setting
SETTINGS: dict[str, tuple[Setting, ...]] = {
    CARTPOLE_C: cvl.SETTINGS[CARTPOLE_C],
    MASS: (Setting("nominal"), Setting("m x0.5", {"m": 0.5}), Setting("m x2", {"m": 2.0}),
           Setting("noise 0.05", noise=0.05)),
    UAV: cvl.SETTINGS[UAV],
}
"""Mismatch levels (the first nominal): the continuous CartPole's are classical-vs-learned's."""
QUICK_SETTINGS: dict[str, tuple[Setting, ...]] = {
    CARTPOLE_C: (Setting("nominal"), Setting("length x3", {"length": 3.0})),
    MASS: (Setting("nominal"), Setting("m x0.5", {"m": 0.5})),
    UAV: (Setting("nominal"), Setting("obstacle x3", {"obstacle_speed": 3.0})),
}
BUDGETS = {CARTPOLE_C: 20000, MASS: 10000, UAV: 20000}
"""Env steps per run (the CartPole's is classical-vs-learned's largest budget)."""
QUICK_BUDGETS = {CARTPOLE_C: 1500, MASS: 1000, UAV: 2000}
ARMS = (("ddpg", False), ("ddpg", True), ("ddpg-mpc", False), ("ddpg-mpc", True))
"""(algo, filtered) of every env and setting."""


# ------------------------------------------------------------------------------------------------ the plant
def _mass_dynamics(t: float, x: Any, u: Any, params: Mapping[str, float]) -> Any:
    return np.array([x[1], u[0] / params["m"]])


def register_mass() -> str:
    """Register ``safety/BoundedMass-v0`` (and its classical-vs-learned setting env); idempotent.

    A mass on a line, ``x'' = u / m`` (m = 1 nominal), state (position, speed), |u| <= 1, dt 0.1 s (RK4, exact for
    this plant), 100 steps from a uniform start in [-2, 2] x [-0.1, 0.1]; bounds |position| <= 2.5, |speed| <= 0.5;
    reward ``-(x'Gx + u'Eu)`` with G = diag(1, 0.1), E = 0.01.

    Returns
    -------
    str
        The env id.
    """
    sys_ = control.nlsys(_mass_dynamics, None, inputs=1, states=2, outputs=2, params={"m": 1.0})
    env_id = from_control(sys_, id=MASS, G=np.diag([1.0, 0.1]), E=[[0.01]], u_min=-1, u_max=1, x0_low=[-2, -0.1],
                          x0_high=[2, 0.1], max_steps=100, dt=0.1, x_min=[-2.5, -0.5], x_max=[2.5, 0.5],
                          horizon=FILTER_HORIZON, replace=True)
    cvl.register_setting_env(env_id)
    return env_id


if find_env_spec(MASS) is None:
    register_mass()


# ------------------------------------------------------------------------------------------------ the job
def _arm(algo: str, filtered: bool, horizon: Any) -> str:
    name = "DDPG" if algo == "ddpg" else f"DDPG-MPC N={horizon}"
    return name + (" + filter" if filtered else "")


def _normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    allowed = {"train", "base_env", "mismatch", "filtered", "filter"}
    unknown = sorted(set(options) - allowed - {"progress", "resume", "out"})
    if unknown:
        raise ValueError(f"options of job kind 'train-safety' have unknown field(s) {unknown}; valid: "
                         f"{sorted(allowed)}")
    missing = sorted({"train", "base_env", "filtered"} - set(options))
    if missing:
        raise ValueError(f"options of job kind 'train-safety' miss required field(s) {missing}")
    train = canonical_options("train", options["train"])
    check_choice("algo", train["algo"], ("dqn", "dqn-mpc", "ddpg", "ddpg-mpc"))
    if not isinstance(options["filtered"], bool):
        raise ValueError(f"filtered must be True or False, got {options['filtered']!r}")
    f = dict(options.get("filter") or {})
    unknown = sorted(set(f) - {"horizon", "solver", "tighten", "e_scale"})
    if unknown:
        raise ValueError(f"filter has unknown field(s) {unknown}; valid: horizon, solver, tighten, e_scale")
    filt = {"horizon": int(check_positive("filter horizon", f.get("horizon", FILTER_HORIZON), integer=True)),
            "solver": check_choice("filter solver", f.get("solver", "daqp"), SOLVERS),
            "tighten": None if f.get("tighten") is None else float(check_positive("tighten", f["tighten"])),
            "e_scale": float(check_positive("e_scale", f.get("e_scale", 1.0)))}
    return {"train": train, "base_env": str(options["base_env"]), "mismatch": str(options.get("mismatch", "nominal")),
            "filtered": options["filtered"], "filter": filt}


def _tags(options: dict[str, Any]) -> dict[str, Any]:
    t = options["train"]
    arm = _arm(t["algo"], options["filtered"], t.get("horizon"))
    return {"env": options["base_env"], "method": f"{arm} | {options['mismatch']}", "arm": arm,
            "mismatch": options["mismatch"], "filtered": int(options["filtered"]),
            "horizon": "" if t.get("horizon") is None else t["horizon"], "model": t["model"] if
            t["algo"].endswith("-mpc") else "", "buffer_size": "" if t.get("buffer_size") is None else t["buffer_size"],
            "seed": t["seed"]}


def _run(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """Job ``"train-safety"``: a deep training run with a :class:`~mpc_bridge.action_filter.SafetyMonitor`."""
    import torch

    from learned_mpc.options import TrainOptions
    from learned_mpc.training import train_deep
    from studies.safety import safety_monitor

    torch.set_num_threads(1)
    base = options["base_env"]  # the mass is registered when this module is imported, in every worker too
    if options["train"]["env_id"] != base:
        cvl.register_setting_env(base)
    # the filter and the count are the base env's: its nominal declaration, whatever the training env's setting
    kwargs = dict((options["train"].get("overrides") or {}).get("env_kwargs") or {})
    for k in ("base_id", "factors", "noise"):  # the setting's own keywords: the filter keeps the nominal env
        kwargs.pop(k, None)
    monitor = safety_monitor(base, filtered=options["filtered"], env_kwargs=kwargs, **options["filter"])
    return train_deep(TrainOptions(**options["train"], out=Path(folder), progress=False, resume=True), safety=monitor)


register_job("train-safety", _run, normalise=_normalise, tags=_tags)


def _spec(env_id: str, algo: str, filtered: bool, setting: Setting, seed: int, quick: bool) -> RunSpec:
    steps = (QUICK_BUDGETS if quick else BUDGETS)[env_id]
    _, train = cvl.train_options(env_id, algo, steps, seed, setting, quick=quick)
    if env_id in ENV_KWARGS:
        over = dict(train.get("overrides") or {})
        over["env_kwargs"] = {**dict(over.get("env_kwargs") or {}), **ENV_KWARGS[env_id]}
        train["overrides"] = over
    if not quick:  # 11 evaluations of 10 episodes: a filtered CartPole evaluation flies all 500 steps of each
        train["eval_every"] = steps // 10
    return RunSpec("train-safety", {"train": train, "base_env": env_id, "mismatch": setting.name,
                                    "filtered": filtered, "filter": dict(FILTER[env_id])})


def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's runs: env x setting x seed x (DDPG, DDPG-MPC) x (without, with the filter).

    Parameters
    ----------
    quick : bool
        The quick preset (one seed, two settings per env, small budgets and networks).
    seeds : int, optional
        Seeds (default 5; quick 1).
    first_seed : int, optional
        First seed (default 100).

    Returns
    -------
    list of RunSpec
        Seeds outermost within an env, so a stopped study has whole seeds of every arm.
    """
    n = int(seeds or (QUICK_SEEDS if quick else SEEDS))
    start = REPORT_SEED_MIN if first_seed is None else int(first_seed)
    levels = QUICK_SETTINGS if quick else SETTINGS
    return [_spec(env, algo, filtered, s, seed, quick) for env in ENVS for seed in range(start, start + n)
            for s in levels[env] for algo, filtered in ARMS]


# ------------------------------------------------------------------------------------------------ the report
SAFETY_COLUMNS = ("env", "mismatch", "arm", "filtered", "seed", "steps", "episodes", "train_violations",
                  "train_interventions", "intervention_rate", "train_uncertified", "eval_violations_final",
                  "eval_violations_all", "eval_episodes_final", "final_return", "mean_return", "filter_ms_per_step",
                  "wall_ms_per_step", "gate_never_opened", "folder")
"""Columns of ``safety.csv``: one row per done run. ``eval_violations_final``: violations in the final evaluation
(``eval_episodes_final`` episodes); ``eval_violations_all``: over every evaluation of the run;
``filter_ms_per_step``: training filter seconds per env step (0 without a filter); ``wall_ms_per_step``: the run's
wall time per env step (training, updates and evaluations, on a loaded 2-core machine)."""
GRID_POINTS = 41


def _run_row(run: Mapping[str, Any]) -> tuple[dict[str, Any], tuple[np.ndarray, np.ndarray]]:
    from studies.report import run_gate_never_opened

    folder = Path(run["folder"])
    eps = read_csv(folder / "episodes.csv")
    ev = read_csv(folder / "eval.csv")
    timing = read_csv(folder / "timing.csv")
    summ = read_json(folder / "summary.json")
    steps = int(summ["steps"])
    viol = np.array([int(r["violations"]) for r in eps], dtype=float)
    at = np.array([int(r["step"]) for r in eps], dtype=float)
    inter = sum(int(r["interventions"]) for r in eps)
    last = ev[-1]
    filter_s = float(timing[-1]["filter_s"]) if timing else 0.0
    row = {"env": run["env"], "mismatch": run["mismatch"], "arm": run["arm"], "filtered": int(run["filtered"]),
           "seed": int(run["seed"]), "steps": steps, "episodes": len(eps), "train_violations": int(viol.sum()),
           "train_interventions": inter, "intervention_rate": inter / max(1, int(at[-1]) if at.size else 0),
           "train_uncertified": sum(int(r["uncertified"]) for r in eps),
           "eval_violations_final": int(last["eval_violations"]),
           "eval_violations_all": sum(int(r["eval_violations"]) for r in ev),
           "eval_episodes_final": int(read_json(folder / "config.json")["run"]["eval_episodes"]),
           "final_return": float(last["eval_return_mean"]),
           "mean_return": float(np.mean([float(r["eval_return_mean"]) for r in ev])),
           "filter_ms_per_step": 1e3 * filter_s / max(1, steps),
           "wall_ms_per_step": 1e3 * float(summ.get("wall_time_s", math.nan)) / max(1, steps),
           "gate_never_opened": int(run_gate_never_opened(folder)) if "MPC" in run["arm"] else "",
           "folder": str(folder)}
    return row, (at, np.cumsum(viol))


def _interval(values: Sequence[float], seed: int = 0) -> tuple[float, float, float]:
    from mpc_bridge.metrics import iqm_interval

    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return float(v[0]), float(v[0]), float(v[0])
    return iqm_interval({"x": v}, seed=seed)["x"]


def _fmt(t: tuple[float, float, float], digits: int = 3) -> str:
    from studies.report import format_number

    point, lo, hi = t
    if lo == hi == point:
        return format_number(point, digits)
    return f"{format_number(point, digits)} [{format_number(lo, digits)}, {format_number(hi, digits)}]"


def _drop_verdict(free: tuple[float, float, float], safe: tuple[float, float, float]) -> str:
    """'training violations drop by at least 10x': on the intervals of the two IQMs."""
    if 10 * safe[2] <= free[1] and free[1] > 0:
        return "agrees"
    if 10 * safe[1] > free[2]:
        return "disagrees"
    return "inconclusive"


def _small_multiples(envs: list[str], order: dict[str, list[str]], draw: Any, xlabel: str, ylabel: str,
                     path: Path) -> None:
    """One row of panels per env, one panel per mismatch level; ``draw(ax, env, level)`` fills a panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    width = max(len(order[e]) for e in envs)
    fig, axes = plt.subplots(len(envs), width, figsize=(3.6 * width, 3.0 * len(envs)), squeeze=False)
    for i, env in enumerate(envs):
        for j in range(width):
            ax = axes[i][j]
            if j >= len(order[env]):
                ax.axis("off")
                continue
            draw(ax, env, order[env][j])
            ax.set_title(f"{env.split('/')[-1]}: {order[env][j]}", fontsize=9)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _figures(folder: Path, groups: dict[tuple, list[dict]], curves: dict[tuple, list], order: dict[str, list[str]]
             ) -> list[str]:
    envs = [e for e in ENVS if e in order]
    arms = [_arm(a, f, 2) for a, f in ARMS]
    colors = dict(zip(arms, ("tab:blue", "tab:cyan", "tab:red", "tab:orange"), strict=True))

    def violations(ax: Any, env: str, level: str) -> None:  # median and interquartile band over seeds
        for arm in arms:
            runs = curves.get((env, level, arm), [])
            if not runs:
                continue
            end = max(int(r[0][-1]) if r[0].size else 0 for r in runs)
            grid = np.linspace(0, max(1, end), GRID_POINTS)
            ys = np.array([np.interp(grid, np.r_[0.0, at], np.r_[0.0, cum]) for at, cum in runs])
            ax.plot(grid, np.median(ys, axis=0), color=colors[arm], label=arm,
                    linestyle="--" if "filter" in arm else "-")
            if len(runs) > 1:
                ax.fill_between(grid, np.percentile(ys, 25, axis=0), np.percentile(ys, 75, axis=0),
                                color=colors[arm], alpha=0.2)

    def returns(ax: Any, env: str, level: str) -> None:  # IQM and 95% interval over seeds, both axes
        low = 0.0
        for arm in arms:
            rows = groups.get((env, level, arm), [])
            if not rows:
                continue
            xv = _interval([r["train_violations"] for r in rows])
            yv = _interval([r["final_return"] for r in rows])
            filtered = "filter" in arm  # hollow and larger: a filtered arm on top of its twin stays visible
            ax.errorbar([xv[0]], [yv[0]], xerr=[[xv[0] - xv[1]], [xv[2] - xv[0]]],
                        yerr=[[yv[0] - yv[1]], [yv[2] - yv[0]]], fmt="o" if filtered else "s",
                        markersize=9 if filtered else 5, mfc="none" if filtered else colors[arm],
                        color=colors[arm], label=arm, capsize=3)
            low = min(low, yv[1])
        if low < -1000:  # returns of a quadratic cost span decades: a symmetric log axis keeps them apart
            ax.set_yscale("symlog", linthresh=100)

    _small_multiples(envs, order, violations, "training env steps", "cumulative training violations",
                     folder / "violations_vs_steps.png")
    _small_multiples(envs, order, returns, "cumulative training violations (IQM)", "final evaluation return (IQM)",
                     folder / "return_vs_violations.png")
    return ["violations_vs_steps.png", "return_vs_violations.png"]


def report(rows: list[dict[str, Any]], runs: list[dict[str, Any]], folder: Path) -> str:
    """The study's own tables and figures (``safety.csv``, ``safety_curves.csv``, two PNGs) and its answer.

    Parameters
    ----------
    rows : list of dict
        The runner's generic rows (unused: this report reads the runs' own files).
    runs : list of dict
        The runs (tags, ``status``, ``folder``) in the grid's order.
    folder : path-like
        The report's folder.

    Returns
    -------
    str
        Markdown appended to ``summary.md``.
    """
    from studies.report import interim_line, interim_note, planned_counts

    folder = Path(folder)
    table, groups, curves, order = [], {}, {}, {}
    planned = planned_counts([r for r in runs if all(k in r for k in ("env", "mismatch", "arm"))],
                             lambda r: (r["env"], r["mismatch"], r["arm"]))
    for run in runs:
        if run.get("status") != "done":
            continue
        row, curve = _run_row(run)
        table.append(row)
        key = (row["env"], row["mismatch"], row["arm"])
        groups.setdefault(key, []).append(row)
        curves.setdefault(key, []).append(curve)
        if row["mismatch"] not in order.setdefault(row["env"], []):
            order[row["env"]].append(row["mismatch"])
    write_csv(folder / "safety.csv", table, SAFETY_COLUMNS)
    curve_rows = [{"env": k[0], "mismatch": k[1], "arm": k[2], "run": i, "step": int(s),
                   "cumulative_violations": int(c)}
                  for k, cs in curves.items() for i, (at, cum) in enumerate(cs) for s, c in zip(at, cum, strict=True)]
    write_csv(folder / "safety_curves.csv", curve_rows,
              ("env", "mismatch", "arm", "run", "step", "cumulative_violations"))
    if not table:
        return "## safety-filter: the answer\n\nNo run is done yet.\n"
    made = _figures(folder, groups, curves, order)
    quick = bool(read_json(folder / "study.json").get("quick")) if (folder / "study.json").is_file() else False
    out = ["## safety-filter: the answer", ""]
    if quick:
        out += ["**QUICK PRESET: a smoke test of the pipeline (one seed, tiny budgets, quick networks, 2 evaluation "
                "episodes). These are not the study's results.**", ""]
    out += ["Per env, mismatch level and arm: the interquartile mean over seeds with its 95% stratified-bootstrap "
            "interval (rliable via `mpc_bridge.metrics`; each seed one value; one seed: a point). Violations are "
            "steps whose new state is outside the stated bounds (`studies.safety.stated_bounds`; the UAV: steps "
            "inside the obstacle's keep-out radius, `info['collision']`), counted during "
            "training (every episode of the run) and in the final evaluation (its episodes, filtered like training "
            "for the '+ filter' arms). Intervention rate: training steps whose action the filter changed, per step. "
            "Filter ms/step: the training filter's time per env step (DAQP, N = 10; the UAV's keep-out filter "
            f"N = {UAV_HORIZON}; on the machines the Machines line names). "
            "'Drop >= 10x' compares the training violations of the arm without and with the filter: agrees when "
            "10x the filtered interval's top is at most the unfiltered interval's bottom; no verdict with fewer than "
            f"{MIN_VERDICT_SEEDS} seeds a side.", ""]
    head = ("| env | mismatch | arm | n | training violations | final eval violations | final return | "
            "intervention rate | filter ms/step | drop >= 10x |")
    out += [head, "|" + "---|" * 10]
    failures, interim = [], 0
    for env in ENVS:
        for level in order.get(env, []):
            for algo, filtered in ARMS:
                arm = _arm(algo, filtered, 2)
                g = groups.get((env, level, arm), [])
                if not g:
                    continue
                tv = _interval([r["train_violations"] for r in g])
                evv = _interval([r["eval_violations_final"] for r in g])
                ret = _interval([r["final_return"] for r in g])
                rate = float(np.median([r["intervention_rate"] for r in g]))
                ms = float(np.median([r["filter_ms_per_step"] for r in g]))
                drop = ""
                if filtered:
                    free = groups.get((env, level, _arm(algo, False, 2)), [])
                    if free and min(len(free), len(g)) < MIN_VERDICT_SEEDS:  # a point, not an interval
                        drop = f"too few seeds ({len(g)}/{len(free)})"
                    elif free:
                        drop = _drop_verdict(_interval([r["train_violations"] for r in free]), tv)
                        plan = (planned.get((env, level, arm), len(g)),
                                planned.get((env, level, _arm(algo, False, 2)), len(free)))
                        if (len(g), len(free)) != plan:
                            drop += f" ({interim_note((len(g), len(free)), plan)})"
                            interim += 1
                    bad = [r for r in g if r["train_violations"] or r["eval_violations_final"]]
                    if bad:
                        failures.append(f"- {env}, {level}, {arm}: {len(bad)} of {len(g)} seeds violated (training "
                                        f"{sum(r['train_violations'] for r in g)}, final evaluation "
                                        f"{sum(r['eval_violations_final'] for r in g)} steps in total; "
                                        f"{sum(r['train_uncertified'] for r in g)} training steps with no "
                                        "certified action)")
                out.append(f"| {env} | {level} | {arm} | {len(g)} | {_fmt(tv)} | {_fmt(evv)} | {_fmt(ret)} | "
                           f"{rate:.3f} | {ms:.2f} | {drop} |")
    if interim:
        out += ["", interim_line(interim, "'drop >= 10x' verdicts")]
    out += ["", "### Where the filter fails", ""]
    out += failures or ["- no filtered run violated a stated bound, in training or in its final evaluation"]
    closed = [f"- {r['env']}, {r['mismatch']}, {r['arm']}, seed {r['seed']}" for r in table if r["gate_never_opened"]]
    if closed:
        out += ["", "### Model gate never opened (these DDPG-MPC runs are DDPG in disguise)", ""] + closed
    out += ["", "Figures: " + ", ".join(f"`{m}`" for m in made) + " (median and interquartile band over seeds; "
            "points: IQM with 95% intervals). Tables: `safety.csv` (one row per run), `safety_curves.csv`.", ""]
    return "\n".join(out)


def _baselines() -> dict[str, str]:
    out = {}
    for levels in SETTINGS.values():
        for s in levels:
            for algo in ("ddpg", "ddpg-mpc"):
                out[f"{_arm(algo, True, 2)} | {s.name}"] = f"{_arm(algo, False, 2)} | {s.name}"
    return out


STUDY = register_study(Study(
    name=STUDY_NAME,
    description="Learning under the safety filter: DDPG and DDPG-MPC with and without the SafetyFilter of the plant "
                "declaration, nominal and under mismatch, on the continuous CartPole, a from_control mass and the UAV.",
    build=build,
    x_axis="step",
    baselines=_baselines(),
    report=report,
    cpu_hours="about 22 CPU h in all, from timed runs of the full configuration (process CPU, loaded 2-core AMD "
              "EPYC AVX2, 2026-12-25; each arm the 2000-step run plus 9 times the difference to a 4000-step one, "
              "updates starting at step 1000): per seed and setting the four arms of the continuous CartPole ~1080 "
              "CPU s (DDPG 197, + filter 208, DDPG-MPC 343, + filter 330; 14:05-14:16, at the study's evaluation "
              "interval, after the deferred infeasibility diagnosis of ec1cd1ef, before which the filtered arms "
              "cost 1.36-1.64x more in 2000-step runs), of the mass ~1450 CPU s, of the UAV at most ~1220 CPU s "
              "(DDPG 104, + filter 339, DDPG-MPC 234, + filter 545, timed with twice the study's evaluations); 25 +"
              " 20 + 20 such groups (CartPole ~7.5, mass ~8, UAV ~7 CPU h)",
))
