"""Study ``classical-vs-learned`` (SPEC 8, study 6): MPC on a known or identified model against MPC-based RL.

Envs: ``Pendulum-v1``, ``CartPole-v1`` (bang-bang), ``mpc_bridge/CartPoleContinuous-v0`` and
``mpc_bridge/UAVObstacle-v0`` (velocity mode for the classical side, the paper's IFDS mode for the learners).
Every controller runs through the one harness (:func:`mpc_bridge.evaluation.evaluate`), with the env registry's
success rule and constraint count (``env_spec(id).success``, ``.constraints``). Controllers:

- **true model** (0 samples): LinearMPC on the true linearisation, successive-linearisation MPC and NMPC on the
  known model (:mod:`studies.baselines`; the UAV has its keep-out LinearMPC only: no nonlinear UAV MPC exists);
- **identified** from the transitions a learner sees first at each budget: LinearMPC on a least-squares affine
  model and NMPC on a pysindy model (:mod:`linear_mpc.identification`; UAV: least squares only, on positions);
- **learned** (from ``"train"`` runs of the run store, the paper studies' identities at the nominal setting):
  ``LearnedMPC`` over the learned model and critic of the MPC agent, that agent's greedy policy, and the
  model-free baseline's policy. A committed store has no weights (``*.pt`` are never committed): a training run
  done elsewhere is recomputed once for its ``agent.pt`` and checked byte for byte against its stored CSVs
  (:meth:`studies.store.RunStore.restore_output`).

Mismatch: each setting scales the true env's physical parameters (``env_spec(id).scale``) or adds process noise
(:class:`ProcessNoise`); true-model controllers keep the nominal model, identifiers collect their data in the
mismatched env, and learners train in it (job kind ``"train-in-setting"``: the same training on the env id
``cvl/<name>``, which builds the mismatched env; nominal runs stay kind ``"train"``, shared with other studies).

**What "the transitions a learner had seen" means here.** Training runs keep no replay buffer on disk, so the
identifiers cannot read the learner's transitions. They collect the same number of transitions with the same
protocol as the learner's first steps: episode ``e`` resets with ``SeedSequence([seed, 0, e])`` and actions are
drawn uniformly from the run's generator ``SeedSequence([seed, 4])``, as :mod:`learned_mpc.training` does before
``learning_starts`` (1000 steps). Up to ``learning_starts`` these are exactly the learner's transitions; after
it the learner acts with its own policy, which cannot be replayed without retraining, so the identifiers keep
drawing uniform actions (each summary records ``exact_prefix``). The UAV identifiers fly velocity mode, which
the learners (IFDS mode) never see: their data is the same protocol in the classical action space.

**"+ safety filter" rows** (SPEC 13, issue 28): each learned controller again, the same stored agent behind
the :class:`linear_mpc.SafetyFilter` of the env's declaration (:func:`studies.safety.safety_monitor`:
``SafetyFilter.from_plant`` on the nominal model, DAQP, the stored plan as backup; for a discrete env the closest
safe action; for the UAV the keep-out filter its declaration names, :class:`studies.safety.UAVKeepOutFilter`, in
the learners' IFDS action mode): an evaluation-time filter, no retraining. They report return, violations and the
filter's intervention rate beside the unfiltered row; an env whose declaration cannot support the filter (no plant, no
state bounds, learners in another action space) has none, with the reason in the report (:func:`filter_reason`).

Job kinds registered here: ``"evaluate-controller-mismatch"``, ``"identify-and-evaluate"``, ``"evaluate-learned"``,
``"evaluate-learned-filtered"`` and ``"train-in-setting"``. Results: ``results.csv`` with one row per run
(``study, env, method, mismatch, samples_used, seed, return, success, violations, compute_ms_median,
compute_ms_p95`` and more; SPEC 11), ``episodes.csv`` with one row per episode, three figures, an answer table
and the safety-filter table in ``summary.md``.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mpc_bridge.action_filter import FilteredController
from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.envs import env_spec, make_env
from mpc_bridge.envs.registry import register_env_spec
from mpc_bridge.io import atomic_write, atomic_write_text, read_csv, read_json, write_csv
from studies.jobs import EVAL_COLUMNS, register_job
from studies.plant_controllers import (
    ROLES,
    HoldOnFailure,
    ProcessNoise,
    identified_controller,
    is_discrete,
    learned_controller,
    learner_transitions,
    learners,
    make_setting_env,
    methods,
    plant_of,
    true_controller,
)
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, dqn_exploration, register_study

__all__ = [
    "STUDY", "build", "FULL", "QUICK", "SETTINGS", "QUICK_SETTINGS", "Setting", "ProcessNoise", "make_setting_env",
    "setting_env_id", "register_setting_env", "learner_transitions", "true_controller", "identified_controller",
    "learned_controller", "RESULT_COLUMNS", "main_command", "evaluate_in_setting", "HoldOnFailure", "train_options",
    "report", "grid",
]

STUDY_NAME = "classical-vs-learned"
PENDULUM, CARTPOLE, CARTPOLE_C, UAV = ("Pendulum-v1", "CartPole-v1", "mpc_bridge/CartPoleContinuous-v0",
                                       "mpc_bridge/UAVObstacle-v0")
ENVS = (PENDULUM, CARTPOLE, CARTPOLE_C, UAV)
RESULT_COLUMNS = ("study", "env", "method", "kind", "mismatch", "samples_used", "seed", "episodes", "return",
                  "return_std", "success", "violations", "compute_ms_median", "compute_ms_p95", "reference_ms",
                  "compute_ref_median", "intervention_rate", "uncertified", "notes")
"""Columns of ``results.csv`` (one row per done run; ``return`` and ``success`` are means over its episodes,
``violations`` the total; ``reference_ms`` the machine's speed unit timed right after the run's episodes
(:func:`mpc_bridge.runs.reference_workload_ms`, timed as the run finished; empty for runs made before it was
recorded) and
``compute_ref_median`` = ``compute_ms_median / reference_ms``, compute per step in that unit; ``intervention_rate``
(the share of steps the filter changed) and ``uncertified`` (steps it could not certify) only in the
"+ safety filter" rows)."""
EPISODE_COLUMNS = ("env", "method", "kind", "mismatch", "samples_used", "seed", "episode", "return", "success",
                   "violations", "compute_ms_median", "compute_ms_p95", "reference_ms", "intervention_rate",
                   "uncertified")
"""Columns of ``episodes.csv``: one row per evaluation episode; ``reference_ms`` is its run's speed unit."""
LEARNING_STARTS = 1000
"""The tuned and paper presets' ``learning_starts`` for every env here: the learner's first 1000 actions are uniform."""


# ------------------------------------------------------------------------------------------------ settings
@dataclasses.dataclass(frozen=True)
class Setting:
    """One mismatch level: physical factors for ``env_spec(id).scale`` and a process-noise std."""

    name: str
    """Label in tables and figures, e.g. ``"length x4"``."""
    factors: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """Scale factors by name (``env_spec(id).scale_factors``)."""
    noise: float = 0.0
    """Std of the Gaussian process noise added to the velocity states every step (:class:`ProcessNoise`)."""

    def options(self) -> dict[str, Any]:
        """The JSON-able form that enters a run's options (``mismatch``, ``factors``, ``noise``)."""
        return {"mismatch": self.name, "factors": {k: float(v) for k, v in sorted(self.factors.items())},
                "noise": float(self.noise)}


# Levels chosen where nominal control degrades, measured with the true-model controllers (3 episodes, seed 100;
# results/classical-vs-learned/mismatch_range.md): CartPole-v1's bang-bang LinearMPC holds 500 at pole length x3,
# pole mass x20 and force gain x0.15, fails at length x4 (43) and under velocity noise 0.2 (38; 0.1: 383); on the
# continuous variant it holds at length x2.5 and gain x0.5, fails at length x3 (254) and gain x0.3 (362). Pendulum's
# SL-MPC swing-up holds at m x1.3 and gain x0.8, fails at m x1.5 (-943) and gain x0.7 (-855), noise 0.1 halves its
# success. The UAV keep-out MPC flies gain x0.5 cleanly (slower) and collides on 2 of 5 flights at obstacle x2.
SETTINGS: dict[str, tuple[Setting, ...]] = {
    PENDULUM: (Setting("nominal"), Setting("m x1.3", {"m": 1.3}), Setting("m x1.5", {"m": 1.5}),
               Setting("gain x0.7", {"gain": 0.7}), Setting("noise 0.1", noise=0.1)),
    CARTPOLE: (Setting("nominal"), Setting("length x3", {"length": 3.0}), Setting("length x4", {"length": 4.0}),
               Setting("noise 0.1", noise=0.1), Setting("noise 0.2", noise=0.2)),
    CARTPOLE_C: (Setting("nominal"), Setting("length x2.5", {"length": 2.5}), Setting("length x3", {"length": 3.0}),
                 Setting("gain x0.3", {"gain": 0.3}), Setting("noise 0.1", noise=0.1)),
    UAV: (Setting("nominal"), Setting("gain x0.5", {"gain": 0.5}), Setting("obstacle x2", {"obstacle_speed": 2.0}),
          Setting("obstacle x3", {"obstacle_speed": 3.0})),
}
"""The full preset's mismatch levels per env (the first is nominal)."""
QUICK_SETTINGS: dict[str, tuple[Setting, ...]] = {
    PENDULUM: (Setting("nominal"), Setting("m x1.5", {"m": 1.5})),
    CARTPOLE: (Setting("nominal"), Setting("length x4", {"length": 4.0})),
}
"""The ``--quick`` preset's levels: nominal and the strongest."""

def setting_env_id(env_id: str) -> str:
    """The gymnasium id ``cvl/<name>`` that builds ``env_id`` at a setting (``base_id``, ``factors``, ``noise``
    kwargs): what the learners of a mismatched setting train on. Registered on import of this module for the
    built-in envs, and for any other env with a plant when a setting of it is first used
    (:func:`register_setting_env`).

    Parameters
    ----------
    env_id : str
        An env with a plant (``module:Id`` spellings give ``cvl/Id``).

    Returns
    -------
    str
    """
    return "cvl/" + env_id.split(":")[-1].split("/")[-1]


def _make_in_setting(base_id: str, factors: Mapping[str, float] | None = None, noise: float = 0.0,
                     **kwargs: Any) -> gym.Env:
    return make_setting_env(base_id, factors, noise, **kwargs)


def register_setting_env(env_id: str) -> str:
    """Register :func:`setting_env_id` of ``env_id`` (its spec the base env's, plant included); idempotent.

    Parameters
    ----------
    env_id : str
        An env with a spec.

    Returns
    -------
    str
        The setting env id.
    """
    new = setting_env_id(env_id)
    spec = dataclasses.replace(env_spec(env_id), id=new,
                               notes=f"{env_id} at a mismatch setting (classical-vs-learned): gymnasium.make("
                                     f"'{new}', base_id='{env_id}', factors=..., noise=...)")
    register_env_spec(spec, entry_point=_make_in_setting, replace=True, check_plant=False)
    return new


for _env in ENVS:
    register_setting_env(_env)


# ------------------------------------------------------------------------------------------------- the jobs
def evaluate_in_setting(env_id: str, build: Callable[[gym.Env], Any], setting: Mapping[str, Any], episodes: int,
                        seed: int, *, classical: bool, label: str) -> tuple[Any, Any]:
    """Make the env, build the controller on it (still nominal), apply the setting, and run the harness.

    Parameters
    ----------
    env_id : str
        One of the study's envs.
    build : callable
        ``build(env) -> Controller``, called before the env is scaled (so a controller that reads the env's
        configuration, the UAV's keep-out MPC, keeps the nominal one).
    setting : mapping
        ``{"factors": {...}, "noise": float}`` (:meth:`Setting.options`).
    episodes : int
        Episodes (the UAV flies the fixed evaluation scenarios ``0 .. episodes-1``).
    seed : int
        Evaluation seed of :func:`mpc_bridge.evaluation.evaluate`.
    classical : bool
        The classical side: the UAV in velocity mode, and the controller wrapped in :class:`HoldOnFailure`.
    label : str
        Row label.

    Returns
    -------
    result : mpc_bridge.evaluation.EvaluationResult
        With the registry's success rule and constraint count.
    controller : Controller
        The controller that ran (``.failures`` on the classical side).
    """
    from mpc_bridge.evaluation import evaluate

    plant = env_spec(env_id).get_plant()
    kwargs = dict(plant.env_kwargs) if classical and plant is not None else {}
    env = make_env(env_id, **kwargs)
    ctrl = HoldOnFailure(build(env), env.action_space) if classical else build(env)
    if setting["factors"]:
        env = env_spec(env_id).scale(env, **setting["factors"])
    if setting["noise"]:
        env = ProcessNoise(env, setting["noise"])
    spec = env_spec(env_id)
    try:
        options = plant.episode_options(episodes) if plant is not None and plant.episode_options else None
        res = evaluate(ctrl, env, episodes=episodes, seed=seed, success_fn=spec.success, violation_fn=spec.constraints,
                       options=options, label=label)
    finally:
        env.close()
    return res, ctrl


def _write_eval(folder: Path, res: Any, meta: Mapping[str, Any],
                per_episode: Sequence[Mapping[str, Any]] | None = None) -> dict[str, Any]:
    rows = [{**meta, **r} for r in res.to_rows()]
    if per_episode is not None:  # the filter's counts, one per episode in the harness's order
        if len(per_episode) != len(rows):
            raise RuntimeError(f"{len(per_episode)} filter episode counts for {len(rows)} episodes")
        rows = [{**r, **c} for r, c in zip(rows, per_episode)]
    write_csv(Path(folder) / "episodes.csv", rows)
    s = res.summary()  # the run's lifecycle adds reference_ms, the machine's speed unit, right after the episodes
    write_csv(Path(folder) / "eval.csv", [{"step": int(meta.get("samples_used", 0)), "episode": 0,
                                            "eval_return_mean": s["return_mean"], "eval_return_std": s["return_std"]}],
              EVAL_COLUMNS)
    return {**meta, **s}


def _setting_fields(options: Mapping[str, Any]) -> dict[str, Any]:
    factors = options.get("factors", {}) or {}
    if not isinstance(factors, Mapping):
        raise ValueError(f"factors must be a mapping of scale factors, got {factors!r}")
    noise = float(options.get("noise", 0.0))
    if noise < 0 or not math.isfinite(noise):
        raise ValueError(f"noise must be a finite number >= 0, got {noise!r}")
    return {"mismatch": str(options.get("mismatch", "nominal")),
            "factors": {str(k): float(v) for k, v in sorted(factors.items())}, "noise": noise}


def _common(kind: str, options: Mapping[str, Any], allowed: set[str], required: set[str]) -> dict[str, Any]:
    unknown = sorted(set(options) - allowed - {"progress", "resume", "out"})
    if unknown:
        raise ValueError(f"options of job kind {kind!r} have unknown field(s) {unknown}; valid: {sorted(allowed)}")
    missing = sorted(required - set(options))
    if missing:
        raise ValueError(f"options of job kind {kind!r} miss required field(s) {missing}")
    env_id = str(options["env_id"])
    env_spec(env_id)  # an unknown id is refused here (an env without a plant has learners only: see methods)
    out = {"env_id": env_id, **_setting_fields(options),
           "episodes": int(check_positive("episodes", options.get("episodes", 10), integer=True)),
           "seed": int(check_positive("seed", options.get("seed", REPORT_SEED_MIN), strict=False, integer=True))}
    return out


_SETTING_KEYS = {"mismatch", "factors", "noise", "episodes", "seed", "env_id"}


def _tags(options: dict[str, Any], method: str, samples: int) -> dict[str, Any]:
    return {"env": options["env_id"], "method": method, "horizon": "", "model": options["mismatch"],
            "buffer_size": samples, "seed": options["seed"]}


# evaluate-controller-mismatch
def _ctrl_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    out = _common("evaluate-controller-mismatch", options, _SETTING_KEYS | {"controller"}, {"env_id", "controller"})
    out["controller"] = check_choice(f"controller of {out['env_id']}", options["controller"],
                                     methods(out["env_id"])[0])
    return out


def _run_ctrl(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """Job ``"evaluate-controller-mismatch"``: a true-model controller in the env at a setting."""
    import torch

    torch.set_num_threads(1)
    env_id, name = options["env_id"], options["controller"]
    res, ctrl = evaluate_in_setting(env_id, lambda env: true_controller(env_id, name, env), options,
                                    options["episodes"], options["seed"], classical=True, label=name)
    meta = {"env": env_id, "method": name, "kind": "true model", "mismatch": options["mismatch"], "samples_used": 0,
            "seed_run": options["seed"], "solver_failures": ctrl.failures,
            "notes": f"{ctrl.failures} failed solves (last action held)" if ctrl.failures else ""}
    return _write_eval(folder, res, meta)


# identify-and-evaluate
def _id_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    out = _common("identify-and-evaluate", options, _SETTING_KEYS | {"method", "samples", "data_seed"},
                  {"env_id", "method", "samples"})
    out["method"] = check_choice(f"method of {out['env_id']}", options["method"], methods(out["env_id"])[1])
    out["samples"] = int(check_positive("samples", options["samples"], integer=True))
    out["data_seed"] = int(check_positive("data_seed", options.get("data_seed", out["seed"]), strict=False,
                                          integer=True))
    return out


def _run_id(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """Job ``"identify-and-evaluate"``: collect the learner-protocol transitions, identify, evaluate."""
    import torch

    from mpc_bridge.io import write_json

    torch.set_num_threads(1)
    env_id, method = options["env_id"], options["method"]
    data = learner_transitions(env_id, options["samples"], options["data_seed"], options["factors"], options["noise"])
    info: dict[str, Any] = {}

    def build(env: gym.Env) -> Any:
        ctrl, found = identified_controller(env_id, method, data, env)
        info.update(found)
        return ctrl

    res, ctrl = evaluate_in_setting(env_id, build, options, options["episodes"], options["seed"], classical=True,
                                    label=method)
    # the learner's own first transitions, unless the classical side flies another action space (the UAV)
    exact = min(options["samples"], LEARNING_STARTS) if not plant_of(env_id).env_kwargs else 0
    write_json(Path(folder) / "model.json", info)
    meta = {"env": env_id, "method": method, "kind": "identified", "mismatch": options["mismatch"],
            "samples_used": options["samples"], "seed_run": options["seed"], "exact_prefix": exact,
            "solver_failures": ctrl.failures, "terminal": info.get("terminal", ""),
            "notes": f"identified from {options['samples']} learner-protocol transitions (first {exact} the "
                     "learner's own)" + (f"; {ctrl.failures} failed solves (held)" if ctrl.failures else "")}
    return _write_eval(folder, res, meta)


# train-in-setting
def _train_in_setting_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    from studies.jobs import JOBS

    return JOBS["train"].normalise(options)


def _train_in_setting_tags(options: dict[str, Any]) -> dict[str, Any]:
    """The ``"train"`` tags with ``env`` the base env (not ``cvl/<name>``), so ``--envs`` selects a setting's
    training runs with the rest of its env's runs."""
    from studies.jobs import JOBS

    base = (options.get("overrides") or {}).get("env_kwargs", {}).get("base_id", options["env_id"])
    return {**JOBS["train"].tags(options), "env": base}


def _run_train_in_setting(options: dict[str, Any], folder: Path) -> Any:
    """Job ``"train-in-setting"``: the ``"train"`` job on a ``cvl/`` env id (registered here for its base env)."""
    from studies.jobs import JOBS

    base = (options.get("overrides") or {}).get("env_kwargs", {}).get("base_id")
    if base is not None:
        register_setting_env(base)
    return JOBS["train"].run(options, folder)


# evaluate-learned
def train_options(env_id: str, algo: str, steps: int, seed: int, setting: Setting | Mapping[str, Any],
                  *, quick: bool = False) -> tuple[str, dict[str, Any]]:
    """The training run of a learner at a budget and setting: ``(kind, TrainOptions fields)``.

    Nominal settings give kind ``"train"`` on the env itself with the paper studies' options (so the run store
    shares them: Pendulum at 20k steps is the sample-efficiency study's run); mismatched settings give kind
    ``"train-in-setting"`` on :func:`setting_env_id` with the setting in ``overrides["env_kwargs"]``.

    Parameters
    ----------
    env_id : str
        Env id.
    algo : str
        Algorithm (see :func:`studies.plant_controllers.learners`).
    steps : int
        Budget in env steps.
    seed : int
        Run seed.
    setting : Setting or mapping
        The mismatch setting (its :meth:`Setting.options` form).
    quick : bool, default False
        The quick networks, and learning from step 100 (budgets of a few hundred steps).

    Returns
    -------
    tuple
        ``(kind, options)``.
    """
    s = setting.options() if isinstance(setting, Setting) else dict(setting)
    mpc_algo, _, horizon, preset = learners(env_id)
    overrides: dict[str, Any] = {}
    if algo in ("dqn", "dqn-mpc") and not quick:  # the sample-efficiency study's exploration rule for the tuned DQN
        overrides.update(dqn_exploration(steps))
    if quick:
        overrides["learning_starts"] = 100
    opts: dict[str, Any] = {"env_id": env_id, "algo": algo, "steps": int(steps), "seed": int(seed),
                            "eval_every": 500 if not quick else max(100, steps // 2),
                            "eval_episodes": 10 if not quick else 2, "quick": quick}
    if preset != "tuned":
        opts["preset"] = preset
    if algo == mpc_algo:
        opts["horizon"] = horizon
    nominal = not s["factors"] and not s["noise"]
    if nominal:
        if overrides:
            opts["overrides"] = overrides
        return "train", opts
    env_kwargs = {"base_id": env_id, "factors": s["factors"], "noise": s["noise"]}
    opts["env_id"] = register_setting_env(env_id)
    opts["overrides"] = {**overrides, "env_kwargs": env_kwargs}
    return "train-in-setting", opts


def _learned_normalise(options: Mapping[str, Any], kind: str = "evaluate-learned",
                       extra: frozenset[str] = frozenset()) -> dict[str, Any]:
    from studies.jobs import canonical_options

    out = _common(kind, options, _SETTING_KEYS | {"train_kind", "train", "role", "method", "planner"} | extra,
                  {"env_id", "train", "role", "method"})
    planner = dict(options.get("planner", {}) or {})
    from learned_mpc.planner import PlannerConfig

    PlannerConfig(**planner)  # validates the names and values
    out["planner"] = {k: planner[k] for k in sorted(planner)}
    out["role"] = check_choice("role", options["role"], ROLES)
    out["train_kind"] = check_choice("train_kind", options.get("train_kind", "train"), ("train", "train-in-setting"))
    out["train"] = canonical_options(out["train_kind"], options["train"])
    out["method"] = str(options["method"])
    return out


def _run_learned(options: dict[str, Any], folder: Path, safety: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Job ``"evaluate-learned"``: load the training run from the same run store and evaluate a controller of it
    (with ``safety``, the filter options of ``"evaluate-learned-filtered"``: the controller behind the env's safety
    filter, :func:`studies.safety.safety_monitor`)."""
    import torch

    from learned_mpc.training import load_agent
    from studies.store import RunStore

    torch.set_num_threads(1)
    store = RunStore(Path(folder).parent)
    run = store.needed(RunSpec(options["train_kind"], options["train"]), "agent.pt")  # declared in register_job
    agent = load_agent(run.folder)
    env_id, method = options["env_id"], options["method"]
    guards: list[EpisodeCounts] = []

    def build(env: gym.Env) -> Any:
        ctrl = learned_controller(agent, options["role"], seed=options["seed"], **options["planner"])
        if safety is None:
            return ctrl
        guards.append(guarded(env_id, ctrl, **safety))
        return guards[-1]

    res, _ = evaluate_in_setting(env_id, build, options, options["episodes"], options["seed"], classical=False,
                                 label=method)
    summary = read_json(run.folder / "summary.json")
    meta = {"env": env_id, "method": method, "kind": "learned" if safety is None else FILTER_KIND,
            "mismatch": options["mismatch"], "samples_used": int(summary.get("steps", options["train"]["steps"])),
            "seed_run": options["seed"], "train_run": run.folder.name, "notes": f"agent of {run.folder.name}"}
    if safety is None:
        return _write_eval(folder, res, meta)
    counts = guards[0].episode_counts()
    steps = sum(c["steps"] for c in counts)
    meta.update(interventions=sum(c["interventions"] for c in counts),
                uncertified=sum(c["uncertified"] for c in counts), filter=guards[0].identity)
    meta["intervention_rate"] = meta["interventions"] / steps if steps else 0.0
    f = guards[0].identity["filter"]
    what = (f"SafetyFilter.from_plant (N={f['horizon']}, {f['solver']}, bounds x{f['tighten']:g})" if "tighten" in f
            else f"{f.get('kind', 'its declared filter')} (N={f['horizon']}, {f['solver']})")
    meta["notes"] += (f"; behind {what}: changed {meta['interventions']} of {steps} actions"
                      + (f", {meta['uncertified']} uncertified (no safe plan: its backup controller acted)"
                         if meta["uncertified"] else ""))
    return _write_eval(folder, res, meta, counts)


# evaluate-learned-filtered
FILTER_KIND = "learned + safety filter"
"""``kind`` of the "+ safety filter" rows: a learned controller guarded at evaluation time (no retraining)."""
FILTERED = " + safety filter"
"""Suffix of a learned controller's label (``method``) in its "+ safety filter" row."""
FILTER_DEFAULTS: dict[str, Any] = {"solver": "daqp", "horizon": None, "fallback": "backup", "tighten": None}
"""The "+ safety filter" rows' :func:`studies.safety.safety_monitor` options (``None``: the plant's horizon, the
env's tightening): DAQP, the fastest backend on the filter's QP (benchmarks/RESULTS.md, section safety_filter), and
the stored plan as backup."""
_REASONS: dict[str, str | None] = {}


def filter_reason(env_id: str) -> str | None:
    """Why an env's learned controllers get no "+ safety filter" row (``None``: they get one).

    The filter is :func:`studies.safety.safety_monitor`'s. A declaration that names its own ``safety_monitor`` (the
    UAV's keep-out filter, which takes the learners' action mode itself) always gets one. Otherwise it is
    ``SafetyFilter.from_plant`` of the declaration and its stated bounds (:func:`studies.safety.stated_bounds`),
    which needs the equilibrium at the origin, a discrete env's ``action_inputs``, and learners that act in the
    declaration's own action space (not the case where the classical side runs the env with other arguments,
    ``plant.env_kwargs``). Checked without building the filter (its invariant set takes seconds on the cart-pole).

    Parameters
    ----------
    env_id : str
        Env id.

    Returns
    -------
    str or None
    """
    if env_id not in _REASONS:
        from studies.safety import stated_bounds

        why: str | None = None
        declared = env_spec(env_id).get_plant()
        if declared is not None and declared.safety_monitor:  # its own filter, built for the learners' actions
            _REASONS[env_id] = None
            return None
        try:
            stated_bounds(env_id)  # a plant with state bounds, generic controllers allowed
        except ValueError as exc:
            why = re.sub(r"[;,] (or )?train (it )?without --safety-filter$", "", str(exc)).replace(
                "--safety-filter", "the safety filter")
        plant = env_spec(env_id).get_plant()
        if why is not None or plant is None:
            pass
        elif plant.env_kwargs:
            why = (f"the learners act in another action space than the declaration's inputs (the classical side "
                   f"runs the env with {dict(plant.env_kwargs)})")
        elif np.any(plant.x_eq != 0) or np.any(plant.u_eq != 0):
            why = "the declared equilibrium is not the origin (SafetyFilter.from_plant filters x and u themselves)"
        elif is_discrete(env_id) and plant.action_inputs is None:
            why = "discrete actions without their inputs (declare action_inputs=)"
        _REASONS[env_id] = why
    return _REASONS[env_id]


def left_out_controllers(env_id: str) -> dict[str, str]:
    """The controllers of ``env_id`` that its grid leaves out, with the reason: the classical ones of
    :func:`studies.plant_controllers.methods` and the "+ safety filter" rows (:func:`filter_reason`).

    Parameters
    ----------
    env_id : str
        Env id.

    Returns
    -------
    dict
        Label -> reason.
    """
    out = dict(methods(env_id)[2])
    why = filter_reason(env_id)
    if why is not None:
        out[f"learned controllers{FILTERED}"] = why
    return out


class EpisodeCounts(FilteredController):
    """:class:`mpc_bridge.action_filter.FilteredController` that keeps each finished episode's counts.

    Parameters
    ----------
    controller : Controller
        The proposing controller.
    action_filter : ActionFilter
        The filter.
    identity : mapping
        The filter's description (:attr:`mpc_bridge.action_filter.SafetyMonitor.identity`).
    """

    def __init__(self, controller: Any, action_filter: Any, identity: Mapping[str, Any]) -> None:
        super().__init__(controller, action_filter)
        self.identity = dict(identity)
        self._episodes: list[dict[str, int]] = []

    def _close(self) -> None:
        if self.episode_steps:
            self._episodes.append({"steps": self.episode_steps, "interventions": self.episode_interventions,
                                   "uncertified": self.episode_uncertified})
            self.episode_steps = 0

    def reset(self, seed: int | None = None) -> None:
        """Close the last episode's counts, then reset the controller, the filter and the episode counts.

        Parameters
        ----------
        seed : int, optional
            Passed to both.
        """
        self._close()
        super().reset(seed)

    def episode_counts(self) -> list[dict[str, Any]]:
        """Per episode so far: ``steps``, ``interventions``, ``intervention_rate``, ``uncertified``.

        Returns
        -------
        list of dict
        """
        self._close()
        return [{**c, "intervention_rate": c["interventions"] / c["steps"]} for c in self._episodes]


def guarded(env_id: str, controller: Any, **options: Any) -> EpisodeCounts:
    """``controller`` behind the safety filter of ``env_id`` (:func:`studies.safety.safety_monitor` with
    ``options``), counting per episode: what a "+ safety filter" row evaluates.

    Parameters
    ----------
    env_id : str
        An env whose :func:`filter_reason` is None.
    controller : Controller
        The proposing controller (env actions).
    **options
        ``horizon``, ``solver``, ``fallback``, ``tighten`` (:data:`FILTER_DEFAULTS`).

    Returns
    -------
    EpisodeCounts
    """
    from studies.safety import safety_monitor

    why = filter_reason(env_id)
    if why is not None:
        raise ValueError(f"no safety filter for {env_id}: {why}")
    monitor = safety_monitor(env_id, **options)
    return EpisodeCounts(controller, monitor.new_filter(), monitor.identity)


def _filtered_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    from studies.safety import SOLVERS

    out = _learned_normalise(options, "evaluate-learned-filtered", frozenset({"filter"}))
    why = filter_reason(out["env_id"])
    if why is not None:
        raise ValueError(f"no '{FILTERED.strip()}' row for {out['env_id']}: {why}")
    given = dict(options.get("filter", {}) or {})
    unknown = sorted(set(given) - set(FILTER_DEFAULTS))
    if unknown:
        raise ValueError(f"filter options {unknown} unknown; valid: {sorted(FILTER_DEFAULTS)}")
    spec = {**FILTER_DEFAULTS, **given}
    spec["solver"] = check_choice("filter solver", spec["solver"], SOLVERS)
    spec["fallback"] = check_choice("filter fallback", spec["fallback"], ("backup", None))
    if spec["horizon"] is not None:
        spec["horizon"] = int(check_positive("filter horizon", spec["horizon"], integer=True))
    if spec["tighten"] is not None:
        spec["tighten"] = float(check_positive("filter tighten", spec["tighten"]))
    out["filter"] = spec
    return out


def _run_filtered(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """Job ``"evaluate-learned-filtered"``: ``"evaluate-learned"`` with the controller behind the safety filter of the
    env's declaration (an evaluation-time filter: the stored agent, no retraining); ``episodes.csv`` gains
    ``interventions``, ``intervention_rate`` and ``uncertified``."""
    return _run_learned(options, folder, safety=options["filter"])


register_job("evaluate-controller-mismatch", _run_ctrl, normalise=_ctrl_normalise,
             tags=lambda o: _tags(o, o["controller"], 0))
register_job("identify-and-evaluate", _run_id, normalise=_id_normalise,
             tags=lambda o: _tags(o, o["method"], o["samples"]))
register_job("evaluate-learned", _run_learned, normalise=_learned_normalise,
             tags=lambda o: _tags(o, o["method"], o["train"]["steps"]),
             needs=lambda o: [(RunSpec(o["train_kind"], o["train"]), ("agent.pt",))])
register_job("evaluate-learned-filtered", _run_filtered, normalise=_filtered_normalise,
             tags=lambda o: _tags(o, o["method"], o["train"]["steps"]),
             needs=lambda o: [(RunSpec(o["train_kind"], o["train"]), ("agent.pt",))])
register_job("train-in-setting", _run_train_in_setting, normalise=_train_in_setting_normalise,
             tags=_train_in_setting_tags)


# ------------------------------------------------------------------------------------------------ the grid
FULL = {"envs": ENVS, "seeds": 3, "budgets": (1000, 5000, 20_000), "episodes": 10, "settings": SETTINGS,
        "mismatch_budgets": (20_000,), "quick": False, "safety_filter": True}
"""The full preset: every env and level, 3 seeds from 100, budgets 1k / 5k / 20k (learners at mismatched levels at
20k only), 10 evaluation episodes per run, and every learned controller also behind the safety filter where the
env's declaration supports it (CartPole-v1 and the continuous CartPole, 126 "+ safety filter" evaluations; the UAV's
54, behind the keep-out filter its declaration names)."""
QUICK = {"envs": (CARTPOLE, PENDULUM), "seeds": 1, "budgets": (300, 600), "episodes": 2, "settings": QUICK_SETTINGS,
         "mismatch_budgets": (600,), "id_budgets": (600,), "quick": True,
         "skip": {(PENDULUM, "NMPC (true)"), (PENDULUM, "NMPC (SINDy id.)"), (CARTPOLE, "NMPC (true)"),
                  (CARTPOLE, "NMPC (SINDy id.)")},
         "planner": {"iterations": 2, "grad_steps": 0}, "safety_filter": False}
"""The ``--quick`` preset (minutes): CartPole-v1 and Pendulum-v1, nominal and the strongest level, budgets of 300 and
600 steps with the quick networks (the identifiers at 600 only), 2 episodes, one seed; the slow NMPCs on the true
and on the SINDy models are left out (a third of the preset's time; ``tests/test_plant.py`` runs a SINDy NMPC through
the same plant-declaration path), the planner runs 2 CEM iterations without the gradient refinement, and
no "+ safety filter" row is run (``tests/test_safety_rows.py`` runs them on a 2-state plant)."""


def _learned_methods(env_id: str) -> list[tuple[str, str, str]]:
    mpc_algo, base_algo, horizon, _ = learners(env_id)
    return [(mpc_algo, "planner", f"LearnedMPC ({mpc_algo.upper()} N={horizon})"),
            (mpc_algo, "policy", f"policy ({mpc_algo.upper()} N={horizon})"),
            (base_algo, "policy", f"model-free ({base_algo.upper()})")]


def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
    """The study's runs: training runs first (the evaluations of learned controllers need them done), then the rest.

    Parameters
    ----------
    quick : bool
        The :data:`QUICK` preset instead of :data:`FULL`.
    seeds : int, optional
        Number of seeds (default the preset's).
    first_seed : int, optional
        First seed (default 100).

    Returns
    -------
    list of RunSpec
    """
    return grid(QUICK if quick else FULL, seeds, first_seed)


def grid(preset: Mapping[str, Any], seeds: int | None = None, first_seed: int | None = None) -> list[RunSpec]:
    """The runs of a classical-vs-learned grid on any envs with a plant declaration (``compare`` builds its own).

    Parameters
    ----------
    preset : mapping
        ``envs``, ``seeds``, ``budgets``, ``episodes``, ``settings`` (env -> tuple of :class:`Setting`, the first
        nominal), ``mismatch_budgets``, ``quick``; optional ``id_budgets``, ``skip`` (a set of ``(env, label)``, any
        controller's), ``planner`` (:class:`learned_mpc.planner.PlannerConfig` fields), as :data:`FULL` and
        :data:`QUICK`, and ``safety_filter`` (default True: a "+ safety filter" evaluation of every learned
        controller, job kind ``"evaluate-learned-filtered"``, where :func:`filter_reason` allows it).
    seeds : int, optional
        Number of seeds (default the preset's).
    first_seed : int, optional
        First seed (default 100).

    Returns
    -------
    list of RunSpec
        Training runs first, then the evaluations; every controller the plants' declarations support, each learned
        one also behind the plant's safety filter where the declaration allows it.
    """
    start = REPORT_SEED_MIN if first_seed is None else first_seed
    skip = preset.get("skip", set())
    train: list[RunSpec] = []
    rest: list[RunSpec] = []
    for seed in range(start, start + (seeds or preset["seeds"])):
        for env_id in preset["envs"]:
            for k, setting in enumerate(preset["settings"][env_id]):
                s = setting.options()
                base = {"env_id": env_id, **s, "episodes": preset["episodes"], "seed": seed}
                true, identified, _ = methods(env_id)
                guarded = preset.get("safety_filter", True) and filter_reason(env_id) is None
                for name in true:
                    if (env_id, name) not in skip:
                        rest.append(RunSpec("evaluate-controller-mismatch", {**base, "controller": name}))
                budgets = preset["budgets"] if k == 0 else preset["mismatch_budgets"]
                for budget in preset.get("id_budgets", preset["budgets"]):
                    for method in identified:
                        if (env_id, method) not in skip:
                            rest.append(RunSpec("identify-and-evaluate", {**base, "method": method, "samples": budget,
                                                                          "data_seed": seed}))
                for budget in budgets:
                    for algo, role, label in _learned_methods(env_id):
                        if (env_id, label) in skip:
                            continue
                        kind, opts = train_options(env_id, algo, budget, seed, setting, quick=preset["quick"])
                        spec = RunSpec(kind, opts)
                        if spec not in train:
                            train.append(spec)
                        extra = {"planner": preset["planner"]} if role == "planner" and preset.get("planner") else {}
                        rest.append(RunSpec("evaluate-learned", {**base, "train_kind": kind, "train": opts,
                                                                 "role": role, "method": label, **extra}))
                        if guarded:  # the same stored agent, filtered at evaluation time
                            rest.append(RunSpec("evaluate-learned-filtered", {
                                **base, "train_kind": kind, "train": opts, "role": role, "method": label + FILTERED,
                                **extra}))
    return train + rest


# ------------------------------------------------------------------------------------------------ the report
def _interval(values: Sequence[float]) -> tuple[float, float, float]:
    from mpc_bridge.metrics import current_reps, iqm_interval

    v = np.asarray(values, dtype=float)
    if v.size < 2:
        x = float(v.mean()) if v.size else float("nan")
        return x, x, x
    return iqm_interval({"x": v}, reps=min(500, current_reps()))["x"]


def _rows(runs: list[dict[str, Any]]) -> tuple[list[dict], list[dict]]:
    table, episodes = [], []
    for r in runs:
        if r.get("status") != "done":
            continue
        folder = Path(r["folder"])
        summ = read_json(folder / "summary.json")
        if "seed_run" not in summ:  # a training run: no evaluation rows of its own
            continue
        eps = read_csv(folder / "episodes.csv")
        for e in eps:
            episodes.append({"env": summ["env"], "method": summ["method"], "kind": summ["kind"],
                             "mismatch": summ["mismatch"], "samples_used": summ["samples_used"],
                             "seed": summ["seed_run"], "episode": e["episode"], "return": float(e["return"]),
                             "success": e["success"], "violations": e["violations"],
                             "compute_ms_median": e["compute_ms_median"], "compute_ms_p95": e["compute_ms_p95"],
                             "reference_ms": summ.get("reference_ms", ""),
                             "intervention_rate": e.get("intervention_rate", ""),
                             "uncertified": e.get("uncertified", "")})
        table.append({"study": STUDY_NAME, "env": summ["env"], "method": summ["method"], "kind": summ["kind"],
                      "mismatch": summ["mismatch"], "samples_used": summ["samples_used"], "seed": summ["seed_run"],
                      "episodes": summ["episodes"], "return": summ["return_mean"], "return_std": summ["return_std"],
                      "success": summ["success_rate"], "violations": summ["violations"],
                      "compute_ms_median": summ["compute_ms_median"], "compute_ms_p95": summ["compute_ms_p95"],
                      "reference_ms": summ.get("reference_ms", ""),
                      "compute_ref_median": (summ["compute_ms_median"] / summ["reference_ms"]
                                             if summ.get("reference_ms") else ""),
                      "intervention_rate": summ.get("intervention_rate", ""),
                      "uncertified": summ.get("uncertified", ""), "notes": summ.get("notes", "")})
    return table, episodes


def _group(episodes: list[dict]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for e in episodes:
        out.setdefault((e["env"], e["kind"], e["method"], e["mismatch"], int(e["samples_used"])), []).append(e)
    return out


def _by_seed(eps: Sequence[Mapping[str, Any]]) -> dict[Any, list[Mapping[str, Any]]]:
    out: dict[Any, list[Mapping[str, Any]]] = {}
    for e in eps:
        out.setdefault(e.get("seed"), []).append(e)
    return out


def _per_seed(eps: Sequence[Mapping[str, Any]], key: str) -> list[float]:
    """Each seed's mean of ``key`` over its evaluation episodes (the unit every interval is taken over)."""
    return [float(np.mean([float(e[key]) for e in v])) for v in _by_seed(eps).values()]


def _stats(eps: list[dict]) -> dict[str, float]:
    """Return, success and compute of one configuration: the unit is the seed (SPEC 8), each seed's value the mean
    over its evaluation episodes; IQM and its 95% interval over those per-seed values (rliable), never over the
    episodes pooled across seeds (a point, not an interval, with one seed)."""
    by_seed = _by_seed(eps)
    per_seed = _per_seed(eps, "return")
    iqm, lo, hi = _interval(per_seed)
    succ = [np.mean([str(e["success"]) in ("True", "1", "1.0") for e in v if str(e["success"]) != ""])
            for v in by_seed.values() if any(str(e["success"]) != "" for e in v)]
    comp = [float(e["compute_ms_median"]) for e in eps]
    # in the machine's speed unit only when every episode's run timed it (runs of different sessions ran on
    # machines up to 5x apart in speed)
    ref = [float(e["compute_ms_median"]) / float(e["reference_ms"]) for e in eps
           if e.get("reference_ms") not in ("", None)]
    return {"mean": float(np.mean(per_seed)), "iqm": iqm, "lo": lo, "hi": hi, "n": len(per_seed), "values": per_seed,
            "episodes": len(eps), "success": float(np.mean(succ)) if succ else float("nan"),
            "compute": float(np.median(comp)) if comp else float("nan"),
            "compute_ref": float(np.median(ref)) if ref and len(ref) == len(eps) else float("nan")}


_STYLE = {"true model": "--", "identified": "-", "learned": "-"}


_FAMILY_STYLE = (("(true lin.)", 0, "o"), ("keep-out (true)", 0, "o"), ("SL-MPC (true)", 1, "o"),
                 ("NMPC (true)", 2, "o"), ("(LS id.)", 3, "o"), ("(SINDy id.)", 4, "s"), ("LearnedMPC", 5, "^"),
                 ("policy", 6, "v"), ("model-free", 9, "D"))
"""Method label fragment -> (tab10 colour, marker): one style per kind of controller in every panel and figure."""


def _style(name: str) -> tuple[Any, str]:
    import matplotlib.pyplot as plt

    for frag, k, marker in _FAMILY_STYLE:
        if frag in name:
            return plt.get_cmap("tab10")(k), marker
    return plt.get_cmap("tab10")(7), "x"


def _colors(names: Sequence[str]) -> dict[str, Any]:
    """One colour per method name, the same in every panel and figure (by kind of controller)."""
    return {n: _style(n)[0] for n in set(names)}


def _plot_panels(path: Path, panels: list[tuple[str, list[tuple[str, Any, Any, str]], list[tuple[str, float]]]],
                 xlabel: str, xlog: bool = False, xticks: list[str] | None = None, plain_ticks: bool = False,
                 caption: str = "") -> None:
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    cols = 2
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.9 * rows), squeeze=False)
    names = sorted({c[0].split(" @ ")[0] for _, curves, refs in panels for c in curves} |
                   {r[0] for _, _, refs in panels for r in refs})
    color = _colors(names)
    for ax, (title, curves, refs) in zip(axes.ravel(), panels):
        ticks: set[float] = set()
        for label, xs, ys, _marker in curves[:5]:
            xs, ys = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
            lo, hi = ys[:, 1], ys[:, 2]
            name = label.split(" @ ")[0]
            mk = _style(name)[1]
            ax.errorbar(xs, ys[:, 0], yerr=[ys[:, 0] - lo, hi - ys[:, 0]], color=color[name], marker=mk,
                        ms=7 if mk == "s" else 5, mfc="none" if mk == "s" else color[name], lw=1.4, capsize=3,
                        label=label, ls="-" if len(xs) > 1 else "none")
            ticks.update(xs.tolist())
        best = sorted(refs, key=lambda r: -r[1])  # the strongest references first
        for k, (label, y) in enumerate(best[: max(0, 5 - len(curves[:5]))]):
            ax.axhline(y, color=color[label], ls=(0, (4, 2 + k)), lw=1.2, label=f"{label} (0 samples)")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("return (IQM over seeds, 95% CI)")
        if xlog:
            ax.set_xscale("log")
            if plain_ticks and ticks:
                ax.set_xticks(sorted(ticks))
                ax.set_xticklabels([f"{t:g}" for t in sorted(ticks)], fontsize=7)
                ax.minorticks_off()
        if xticks is not None:
            ax.set_xticks(range(len(xticks)))
            ax.set_xticklabels(xticks, fontsize=7, rotation=20)
        ax.legend(fontsize=6.5)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    _share_per_env(axes.ravel()[: len(panels)], [p[0] for p in panels], share_x=xticks is None and not plain_ticks)
    if xlog and not plain_ticks:
        from matplotlib.ticker import FuncFormatter, NullFormatter

        for ax in axes.ravel()[: len(panels)]:
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(NullFormatter())
    if caption:
        fig.text(0.5, 0.005, caption, ha="center", va="bottom", fontsize=7.5, wrap=True)
    fig.tight_layout(rect=(0, 0.035 if caption else 0, 1, 1))
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)


def _share_per_env(axes: Sequence[Any], titles: Sequence[str], *, share_x: bool) -> None:
    """The panels of one env (titles start with the env id) get one y range (and one x range), so they compare."""
    groups: dict[str, list[Any]] = {}
    for ax, title in zip(axes, titles):
        groups.setdefault(title.split(",")[0].split(":")[0], []).append(ax)
    for group in groups.values():
        lo = min(ax.get_ylim()[0] for ax in group)
        hi = max(ax.get_ylim()[1] for ax in group)
        for ax in group:
            ax.set_ylim(lo, hi)
        if share_x:
            xlo = min(ax.get_xlim()[0] for ax in group)
            xhi = max(ax.get_xlim()[1] for ax in group)
            for ax in group:
                ax.set_xlim(xlo, xhi)


def _figures(folder: Path, groups: dict[tuple, list[dict]]) -> list[str]:
    envs = sorted({k[0] for k in groups})
    stats = {k: _stats(v) for k, v in groups.items()}
    made = []
    # 1. return vs samples (nominal): identified panel and learned panel per env, true-model references.
    panels = []
    for env in envs:
        refs = [(k[2], s["iqm"]) for k, s in stats.items()
                if k[0] == env and k[1] == "true model" and k[3] == "nominal"]
        for kind in ("identified", "learned", FILTER_KIND):
            methods = sorted({k[2] for k in stats if k[0] == env and k[1] == kind and k[3] == "nominal"})
            curves = []
            for m in methods:
                pts = sorted((k[4], s) for k, s in stats.items() if k[0] == env and k[2] == m and k[3] == "nominal")
                curves.append((m, [p[0] for p in pts], [(p[1]["iqm"], p[1]["lo"], p[1]["hi"]) for p in pts], "o"))
            if curves:
                panels.append((f"{env}, nominal: {kind}", curves, refs))
    if panels:
        _plot_panels(folder / "return_vs_samples.png", panels, "samples used (env steps)", xlog=True,
                     plain_ticks=True)
        made.append("return_vs_samples.png")
    # 2. return vs compute per step (nominal, largest budget of each method), in ms; the machines' speed unit (the
    # reference workload each run timed) in the caption, so a reader can tell a slow machine from a slow method
    speed = [float(e["reference_ms"]) for k, v in groups.items() if k[3] == "nominal" for e in v
             if e.get("reference_ms") not in ("", None)]
    caption = ("Compute in ms on the machine each run ran on (loaded shared 2-core x86 machines); their speed "
               f"unit, the reference workload timed right after each run: median {np.median(speed):.3g} ms, range "
               f"{min(speed):.3g}-{max(speed):.3g} ms over the nominal episodes (`reference_ms` in episodes.csv; "
               "results.csv's compute_ref_median is compute in that unit)." if speed else
               "Compute in ms on the machine each run ran on (no run timed the reference workload).")
    panels = []
    for env in envs:
        for kinds in (("true model", "identified"), ("learned",), (FILTER_KIND,)):
            curves = []
            for m in sorted({k[2] for k in stats if k[0] == env and k[1] in kinds and k[3] == "nominal"}):
                keys = sorted((k for k in stats if k[0] == env and k[2] == m and k[3] == "nominal"), key=lambda k: k[4])
                s = stats[keys[-1]]
                curves.append((f"{m} @ {keys[-1][4]}", [max(s["compute"], 1e-5)], [(s["iqm"], s["lo"], s["hi"])], "s"))
            if curves:
                panels.append((f"{env}, nominal: {' + '.join(kinds)}", curves[:5], []))
    if panels:
        _plot_panels(folder / "return_vs_compute.png", panels, "compute per control step, median (ms)", xlog=True,
                     caption=caption)
        made.append("return_vs_compute.png")
    # 3. return vs mismatch (largest budget available at every level)
    panels = []
    for env in envs:
        levels = [lv for lv in _level_order(env) if any(k[0] == env and k[3] == lv for k in stats)]
        for kinds in (("true model", "identified"), ("learned",), (FILTER_KIND,)):
            curves = []
            for m in sorted({k[2] for k in stats if k[0] == env and k[1] in kinds}):
                xs, ys = [], []
                for i, lv in enumerate(levels):
                    keys = sorted((k for k in stats if k[0] == env and k[2] == m and k[3] == lv), key=lambda k: k[4])
                    if keys:
                        s = stats[keys[-1]]
                        xs.append(i)
                        ys.append((s["iqm"], s["lo"], s["hi"]))
                if xs:
                    curves.append((m, xs, ys, "o"))
            if curves:
                panels.append((f"{env}: {' + '.join(kinds)} (largest budget)", curves[:5], []))
    if panels:
        levels_all = {env: [lv for lv in _level_order(env) if any(k[0] == env and k[3] == lv for k in stats)]
                      for env in envs}
        _plot_mismatch(folder / "return_vs_mismatch.png", panels, levels_all)
        made.append("return_vs_mismatch.png")
    return made


def _plot_mismatch(path: Path, panels: list, levels: dict[str, list[str]]) -> None:
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    cols = 2
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.9 * rows), squeeze=False)
    color = _colors([c[0] for _, curves, _ in panels for c in curves])
    for ax, (title, curves, _) in zip(axes.ravel(), panels):
        env = title.split(":")[0]
        for j, (label, xs, ys, _marker) in enumerate(curves):
            ys = np.asarray(ys, dtype=float)
            mk = _style(label)[1]
            # each setting its own point and interval: no line joins settings that are not a scale (nominal, noise,
            # mass x1.5 ...); the methods side by side within a setting
            ax.errorbar(np.asarray(xs) + 0.09 * (j - (len(curves) - 1) / 2), ys[:, 0],
                        yerr=[ys[:, 0] - ys[:, 1], ys[:, 2] - ys[:, 0]], color=color[label], marker=mk,
                        ms=7 if mk == "s" else 5, mfc="none" if mk == "s" else color[label], ls="none", elinewidth=1.2,
                        capsize=3, label=label)
        ax.set_xticks(range(len(levels[env])))
        ax.set_xticklabels(levels[env], fontsize=7, rotation=15)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("mismatch setting of the true env")
        ax.set_ylabel("return (IQM over seeds, 95% CI)")
        ax.legend(fontsize=6.5)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    _share_per_env(axes.ravel()[: len(panels)], [p[0] for p in panels], share_x=False)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)


_LEVELS: dict[str, list[str]] = {}
"""Mismatch levels per env in the grid's order, set by :func:`report` from its runs (figures and answer table)."""


def _level_order(env: str) -> list[str]:
    return _LEVELS.get(env, [])


def _answer(groups: dict[tuple, list[dict]]) -> str:
    """Per env and mismatch level: the controller to deploy at each budget (the best IQM return among the
    true-model controllers and those that used at most that many samples), with its interval and the runner-up."""
    stats = {k: _stats(v) for k, v in groups.items()}
    lines = []
    read: list[tuple[list[float], list[float], bool]] = []  # per cell with a runner-up: both arms, "ahead of"?
    for env in sorted({k[0] for k in stats}):
        budgets = sorted({k[4] for k in stats if k[0] == env and k[4] > 0})
        levels = [lv for lv in _level_order(env) if any(k[0] == env and k[3] == lv for k in stats)]
        lines += [f"### {env}", "", "| mismatch | " + " | ".join(f"at {b} samples" for b in budgets) + " |",
                  "|---|" + "---|" * len(budgets)]
        for lv in levels:
            cells = []
            for b in budgets:
                cands = {}
                for k, s in stats.items():
                    if k[0] != env or k[3] != lv or k[4] > b:
                        continue
                    if k[4] == 0 or k[4] == b or (k[1] in ("learned", FILTER_KIND) and k[4] <= b):
                        prev = cands.get(k[2])
                        if prev is None or k[4] > prev[0]:
                            cands[k[2]] = (k[4], s)
                if not cands:
                    cells.append("—")
                    continue
                ranked = sorted(cands.items(), key=lambda kv: -kv[1][1]["iqm"])
                (m1, (n1, s1)) = ranked[0]
                text = f"**{m1}** {s1['iqm']:.1f} [{s1['lo']:.1f}, {s1['hi']:.1f}]" + (
                    f", success {s1['success']:.2f}" if np.isfinite(s1["success"]) else "")
                if len(ranked) > 1:
                    m2, (n2, s2) = ranked[1]
                    tie = s2["hi"] >= s1["lo"]
                    if s1["n"] > 1 and s2["n"] > 1:
                        read.append((s1["values"], s2["values"], not tie))
                    text += (f"; {'tie with' if tie else 'ahead of'} {m2} {s2['iqm']:.1f} "
                             f"[{s2['lo']:.1f}, {s2['hi']:.1f}]")
                cells.append(text)
            lines.append(f"| {lv} | " + " | ".join(cells) + " |")
        lines.append("")
    if read:
        from mpc_bridge.metrics import overlap_false_positive_rate

        rates: dict[tuple[int, int], list[float]] = {}
        for x, y, _ in read:
            rates.setdefault((len(x), len(y)), []).append(overlap_false_positive_rate(x, y))
        parts = [f"{100 * float(np.mean(v)):.1f}% at {a}/{b} seeds ({len(v)} cells)"
                 for (a, b), v in sorted(rates.items())]
        lines += [f"Chance: with no difference at all, 'ahead of' (the two 95% intervals disjoint) reads in "
                  f"{'; '.join(parts)}, simulated on each cell's two per-seed value sets permuted between them (1000 "
                  "draws, `mpc_bridge.metrics.overlap_false_positive_rate`; with 3 seeds an interval is the seeds' "
                  "range, so by hand 2 of the 20 orderings, 10%). Among these "
                  f"{len(read)} cells that predicts {sum(sum(v) for v in rates.values()):.1f} chance 'ahead of' "
                  f"readings (more: the winner of a cell is the best of several); {sum(r[2] for r in read)} read "
                  "'ahead of'.", ""]
    return "\n".join(lines)


def _report(rows: list[dict[str, Any]], runs: list[dict[str, Any]], folder: Path) -> str:
    return report(rows, runs, folder)


def report(rows: list[dict[str, Any]], runs: list[dict[str, Any]], folder: Path, *, name: str = STUDY_NAME,
           command: str | None = None, cost: str | None = None, left_out: Mapping[str, Mapping[str, str]] | None = None
           ) -> str:
    """The classical-vs-learned report of a grid's runs: ``results.csv``, ``episodes.csv``, three figures and the
    answer table (``answer.md``, returned for ``summary.md``).

    Parameters
    ----------
    rows : list of dict
        The runner's generic rows (unused: this report reads the runs' own files).
    runs : list of dict
        The runs (tags, ``status``, ``folder``), in the grid's order (which orders the mismatch levels).
    folder : path-like
        The report's folder.
    name : str, default "classical-vs-learned"
        The study's name (heading and ``results.csv``'s ``study`` column).
    command : str, optional
        The command of the full run (default the study's).
    cost : str, optional
        Its cost, in words (default the study's measured one).
    left_out : mapping, optional
        Env -> controller label -> the reason the declaration cannot support it (listed in the report).

    Returns
    -------
    str
        The answer's markdown.
    """
    folder = Path(folder)
    table, episodes = _rows(runs)
    _LEVELS.clear()
    for e in episodes:  # the grid's order of the levels: the runs come in it
        if e["mismatch"] not in _LEVELS.setdefault(e["env"], []):
            _LEVELS[e["env"]].append(e["mismatch"])
    if left_out is None:
        left_out = {env: left_out_controllers(env) for env in _LEVELS}
    for row in table:
        row["study"] = name
    write_csv(folder / "results.csv", table, RESULT_COLUMNS)
    write_csv(folder / "episodes.csv", episodes, EPISODE_COLUMNS)
    # the runner's generic learning-curve figures do not fit this study (one point per run): replaced below
    for png in folder.glob("*.png"):
        if png.name not in ("return_vs_samples.png", "return_vs_compute.png", "return_vs_mismatch.png"):
            png.unlink()
    groups = _group(episodes)
    made = _figures(folder, groups) if groups else []
    study_json = folder / "study.json"
    quick = bool(read_json(study_json).get("quick")) if study_json.is_file() else False
    out = [f"## {name}: the answer", ""]
    if quick:
        out += ["**QUICK PRESET: a smoke test of the pipeline (tiny budgets, quick networks, a few episodes, one "
                "seed). These are not the study's results.**", ""]
    out += ["Which controller to deploy, per env, mismatch level and sample budget: the highest interquartile-mean "
            "return among the true-model controllers (0 samples) and the identified / learned ones that used at most "
            "that budget. The unit is the seed: each seed's value is its mean return over its evaluation episodes, and "
            "the IQM and its 95% stratified-bootstrap interval (rliable via `mpc_bridge.metrics`) are over those "
            "per-seed values, never over episodes pooled across seeds (one seed: a point, no interval); 'tie with' "
            "when the runner-up's interval reaches the winner's.", "",
            _answer(groups), "", *_filter_table(groups),
            "Notes: the `results.csv` of this study is one row per run with the SPEC 11 columns (the runner's generic "
            "table above reads `model` as the mismatch level and `buffer` as the samples used). Identifiers use the "
            "learner's first-step protocol (exact up to 1000 steps, uniform actions after; see the study module's "
            "docstring). " + _compute_note(table),
            "", "Figures: " + ", ".join(f"`{m}`" for m in made), "",
            f"Full preset: `{command or main_command(False)}` (one worker; {cost or FULL_CPU_HOURS})." + (
                " **The full run is pending: only this quick preset has been run.**" if quick else ""), ""]
    if any(left_out.values()):
        out += ["### Controllers left out", "", "| env | controllers | why |", "|---|---|---|"]
        for env, items in left_out.items():
            by_reason: dict[str, list[str]] = {}
            for label, why in items.items():
                by_reason.setdefault(why, []).append(label)
            out += [f"| {env} | {', '.join(labels)} | {why} |" for why, labels in by_reason.items()]
        out += [""]
    text = "\n".join(out)
    atomic_write_text(folder / "answer.md", text)
    return text


def _cell(eps: Sequence[Mapping[str, Any]], key: str, fmt: str = ".1f") -> str:
    """``IQM [lo, hi]`` over seeds of each seed's mean ``key`` (a point with one seed)."""
    iqm, lo, hi = _interval(_per_seed(eps, key))
    return f"{iqm:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]" if len(_by_seed(eps)) > 1 else f"{iqm:{fmt}}"


def _filter_table(groups: Mapping[tuple, list[dict]]) -> list[str]:
    """The "+ safety filter" rows beside their unfiltered rows: return, violations per episode, the filter's
    intervention rate and the uncertified steps (intervals over seeds, as the answer table)."""
    keys = sorted((k for k in groups if k[1] == FILTER_KIND), key=lambda k: (
        k[0], _level_order(k[0]).index(k[3]) if k[3] in _level_order(k[0]) else 0, k[4], k[2]))
    if not keys:
        return []
    out = ["### The safety filter rows", "",
           "Each learned controller again, the same stored agent with every action passed through the "
           "`SafetyFilter.from_plant` of the env's declaration, or the filter the declaration names (nominal model; "
           "an evaluation-time filter, no retraining). Violations are the env's stated constraints counted by the "
           "harness, per episode; the "
           "intervention rate is the share of steps whose action the filter changed; 'uncertified' counts the steps "
           "where it could not certify the action (no plan from the state met the constraints once its stored plan "
           "was used up, so its backup controller acted; or no safe discrete action). Under mismatch the filter "
           "keeps the nominal model, so it is only as safe as that model (SPEC 13). The CartPoles' filter keeps 0.9 "
           "of the track and angle limits (`studies.safety`). The UAV's is the keep-out filter its declaration names "
           "(`studies.safety.UAVKeepOutFilter`); its learners fly IFDS actions, which cannot stop the UAV, so in that "
           "mode the filter flies the proposal and a 5^3 grid of IFDS parameters, each held for its horizon, through "
           "the env's own transition against the obstacle predicted from observations: the proposal if it stays "
           "clear, else the nearest grid point that does, else the clearest (uncertified); no certificate beyond "
           "that horizon; it fits the UAV's speed scale to its last observed step (cvl's gain mismatch); its "
           "violations are collision steps. IQM over seeds [95% interval] of each seed's mean over its episodes.", "",
           "| env | mismatch | samples | controller | return | return + filter | violations / episode | "
           "+ filter | intervention rate | uncertified |", "|---|---|---|---|---|---|---|---|---|---|"]
    for k in keys:
        env, _, label, level, samples = k
        plain = groups.get((env, "learned", label[: -len(FILTERED)], level, samples), [])
        eps = groups[k]
        outside = sum(int(float(e["uncertified"] or 0)) for e in eps)
        out.append(f"| {env} | {level} | {samples} | {label[: -len(FILTERED)]} | "
                   f"{_cell(plain, 'return') if plain else '—'} | {_cell(eps, 'return')} | "
                   f"{_cell(plain, 'violations', '.2f') if plain else '—'} | {_cell(eps, 'violations', '.2f')} | "
                   f"{_cell(eps, 'intervention_rate', '.2f')} | {outside} steps |")
    return out + [""]


def _compute_note(table: Sequence[Mapping[str, Any]]) -> str:
    """What the compute column measures, and how far the machines of this report's runs differed in speed."""
    text = ("Compute is the median wall-clock time of `act` per control step, on the machine each run ran on; "
            "`results.csv` also gives it in the machine's speed unit (`compute_ref_median`, over `reference_ms`, "
            "a fixed workload timed in the same process after the episodes); `return_vs_compute.png` plots ms, with "
            "that unit's median and range over the nominal episodes in its caption.")
    refs = [float(r["reference_ms"]) for r in table if r.get("reference_ms") not in ("", None)]
    missing = sum(r.get("reference_ms") in ("", None) for r in table)
    if refs:
        text += (f" The reference took {min(refs):.3g}-{max(refs):.3g} ms over {len(refs)} runs"
                 + (f" (a {max(refs) / min(refs):.1f}x spread: compare compute across runs in the speed unit)"
                    if max(refs) > 1.5 * min(refs) else ""))
        text += f"; {missing} runs predate it." if missing else "."
    elif missing:
        text += f" No run here recorded it ({missing} runs predate it)."
    return text


def main_command(quick: bool = False) -> str:
    """The exact command of the full (or quick) study with one worker."""
    return ("mpc-bridge study classical-vs-learned " + ("--quick " if quick else "") + "--workers 1 --out results")


FULL_CPU_HOURS = (
    "162 training runs of up to 20k steps and 696 evaluation runs of 10 episodes, ~11 CPU hours on the machines of "
    "2026-12-22: CartPole-v1's 240 runs ~104 min on one worker (beside another study on 2 cores); the continuous "
    "CartPole's 240 runs ~3.5 CPU hours (its 42 training runs 2.3 h summed over their wall_time_s, its 198 "
    "evaluations ~37 min on 2 workers); Pendulum-v1's 240 runs ~4.6 CPU hours (its 42 training runs 2.99 h summed "
    "over their wall_time_s, its 198 evaluations ~1.6 worker-hours); the UAV's 138 runs 53 min on 2 workers (its 36 "
    "training runs 1.37 h summed over their wall_time_s); a clone also recomputes, once each, the weights of the "
    "committed training runs whose evaluations it still has to run (weights are never committed)")
"""The full preset's cost as stated in ``summary.md``."""

STUDY = register_study(Study(
    name=STUDY_NAME,
    description="Classical MPC (true, least-squares and SINDy models) against MPC-RL (LearnedMPC, policy, "
                "model-free) at equal samples and under model mismatch on Pendulum, CartPole and the UAV.",
    build=build,
    x_axis="step",
    report=_report,
    cpu_hours="measured so far: CartPole-v1's 240 runs (3 seeds) in ~104 min on one worker (seed 100 ~67 min, "
              "seeds 101-102 37 min, 2026-12-22, each beside another study on 2 cores); the continuous CartPole's "
              "240 runs in ~3.5 CPU hours, Pendulum-v1's 240 in ~4.6 CPU hours and the UAV's 138 in 53 min on 2 "
              "workers (2026-12-22)",
))
