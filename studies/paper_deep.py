"""The paper's deep studies: ``paper-cartpole`` (Fig. 4b-c), ``paper-pendulum`` (4d-e), ``paper-humanoid``
(4f-g) and ``paper-uav`` (Fig. 6), each a grid of runs in the run store and one report (SPEC section 8).

Every grid crosses what the paper's comparisons confound: the model (``P/R`` separate, equ17, or ``PR``
joint, equ71), the horizon N, the replay buffer (the paper's ratio: half for CartPole / Pendulum, a tenth for
Humanoid / the UAV; and equal to the baseline's), and the preset (the paper's Table 1, ``"paper"``, and the
tuned one); the authors' released code is one row (``as-coded``: one-step targets per imagined step, unit
weights, rollout from the predicted state). The tuned rows of CartPole-v1 and Pendulum-v1 are the very runs
of the ``sample-efficiency`` study (same options, same identity: the run store computes them once).

Each run logs the model's training loss, its held-out error, the gate and the imagined terms' weight
(``episodes.csv``); the report adds to the runner's tables the model-loss curves (Fig. 4c, 4e, 6b), the
fraction of training each run spent with its gate open (a run whose gate never opened is flagged: it is its
baseline in disguise) and one verdict per paper claim, read off rliable's probability of improvement.

The UAV runs are job kind ``"uav-flights"``: the ``"train"`` run (kept in the store under its own identity, so
any study sharing it shares the compute; the runner runs it first, as a run it needs), then the greedy policy
flown on the 20 evaluation scenarios and the paper's test obstacle, at the end and at fixed training episodes
(the paper shows 7 and 23; those agents are the runs of the same options stopped after that many episodes,
which train bit for bit like the first episodes of the long run). The best constant action and the keep-out MPC
are job kind ``"uav-reference"``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.io import atomic_write, read_csv, read_json, write_csv
from mpc_bridge.metrics import MIN_VERDICT_SEEDS
from studies.jobs import EVAL_COLUMNS, register_job
from studies.report import gate_never_opened
from studies.spec import REPORT_SEED_MIN, RunSpec, Study, dqn_exploration, register_study

__all__ = ["Row", "PAPER_STUDIES", "UAV", "gate_fraction", "gate_never_opened", "deep_report", "build_study",
           "UAV_FLIGHT_COLUMNS", "BEST_CONSTANT_ACTION", "claims_of"]

UAV = "mpc_bridge/UAVObstacle-v0"
MAX_CURVES = 5
"""Curves per figure panel (SPEC section 8)."""
MIN_VERDICT_RUNS = MIN_VERDICT_SEEDS
"""Fewest runs a side for a verdict (:data:`mpc_bridge.metrics.MIN_VERDICT_SEEDS`): with fewer, a bootstrap interval
says nothing."""
BEST_CONSTANT_ACTION = [1.0, 1.0, 1.0]
"""The UAV's best constant action (``results/uav/constant_actions.md``: 20/20 evaluation scenarios, -31.36)."""
UAV_FLIGHT_COLUMNS = ("stage", "episode", "scenario", "success", "collisions", "return", "steps", "path_length",
                      "time_to_goal", "min_clearance")
"""Columns of a UAV run's ``flights.csv``: one row per flight (``stage`` ``final`` or ``episode E``)."""
PATH_COLUMNS = ("stage", "episode", "scenario", "t", "x", "y", "z")


# ------------------------------------------------------------------------------------------------ the grid
@dataclass(frozen=True)
class Row:
    """One method of a study's grid (a configuration; its seeds are its runs)."""

    label: str
    """Method label in the tables and legends, e.g. ``"DQN-MPC N=2 PR (paper)"``."""
    env: str
    """Gymnasium id."""
    algo: str
    """``dqn``, ``dqn-mpc``, ``ddpg`` or ``ddpg-mpc``."""
    preset: str = "paper"
    """``"paper"`` or ``"tuned"``."""
    horizon: int | None = None
    """N (MPC variants only)."""
    model: str = "separate"
    """``"separate"`` (P/R) or ``"joint"`` (PR)."""
    buffer_size: int | None = None
    """Replay capacity (``None``: the preset's)."""
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """Config overrides (``env_kwargs`` for env fields)."""
    budget: Mapping[str, int] = field(default_factory=dict)
    """``steps`` or ``episodes``, ``eval_every``, ``eval_episodes``."""
    claim: str = ""
    """Role in the paper's claims: ``base``, ``ratio``, ``equal``, ``joint``, ``as-coded``, ``ablation``, ..."""

    def options(self, seed: int, quick: bool) -> dict[str, Any]:
        """The ``"train"`` options of this row's run with ``seed`` (spelled as :mod:`studies.sample_efficiency`
        spells its runs, so equal runs have equal identities)."""
        opts: dict[str, Any] = {"env_id": self.env, "algo": self.algo}
        if self.horizon is not None:
            opts["horizon"] = self.horizon
        if self.buffer_size is not None:
            opts["buffer_size"] = self.buffer_size
        opts.update(dict(self.budget))
        opts.update({"seed": seed, "quick": quick, "overrides": dict(self.overrides)})
        if self.preset != "tuned":
            opts["preset"] = self.preset
        if self.model != "separate":
            opts["model"] = self.model
        return opts


AS_CODED = {"target_mode": "as-coded", "rollout_start": "predicted"}
"""The authors' released code (SPEC section 5): one-step targets per imagined step, unit weights, predicted start."""


def _model_grid(env: str, mpc: str, preset: str, horizons: Sequence[int], ratio_buffer: int, equal_buffer: int,
                budget: Mapping[str, int], suffix: str, overrides: Mapping[str, Any] | None = None,
                models: Sequence[str] = ("separate", "joint")) -> list[Row]:
    rows = []
    name = mpc.upper()
    for model in models:
        tag = "P/R" if model == "separate" else "PR"
        for n in horizons:
            for claim, buf in (("ratio", ratio_buffer), ("equal", equal_buffer)):
                if claim == "equal" and buf == ratio_buffer:
                    continue
                extra = "" if claim == "ratio" else " equal buffer"
                rows.append(Row(f"{name} N={n} {tag}{extra}{suffix}", env, mpc, preset, n, model, buf,
                                dict(overrides or {}), budget, f"{claim} {model}"))
    return rows


# CartPole and Pendulum: the paper preset on the paper's env (CartPole-v0: 200-step cap, threshold 195), the
# tuned preset on the runs of sample-efficiency (CartPole-v1 / Pendulum-v1).
def _cartpole_rows(quick: bool) -> list[Row]:
    if quick:
        b = {"steps": 400, "eval_every": 200, "eval_episodes": 2}
        fast = {"learning_starts": 100, "gate_every": 50}
        return [Row("DQN (paper)", "CartPole-v0", "dqn", "paper", None, "separate", 10_000, fast, b, "base"),
                Row("DQN-MPC N=2 P/R (paper)", "CartPole-v0", "dqn-mpc", "paper", 2, "separate", 5000, fast, b,
                    "ratio separate"),
                Row("DQN-MPC N=2 PR (paper)", "CartPole-v0", "dqn-mpc", "paper", 2, "joint", 5000, fast, b,
                    "ratio joint"),
                Row("DQN-MPC N=2 as-coded (paper)", "CartPole-v0", "dqn-mpc", "paper", 2, "separate", 5000,
                    {**fast, **AS_CODED}, b, "as-coded")]
    paper = {"episodes": 500, "eval_every": 2000, "eval_episodes": 10}
    rows = [Row("DQN (paper)", "CartPole-v0", "dqn", "paper", None, "separate", 10_000, {}, paper, "base")]
    rows += _model_grid("CartPole-v0", "dqn-mpc", "paper", (2, 3), 5000, 10_000, paper, " (paper)")
    rows.append(Row("DQN-MPC N=2 as-coded (paper)", "CartPole-v0", "dqn-mpc", "paper", 2, "separate", 5000, AS_CODED,
                    paper, "as-coded"))
    rows += _tuned_rows("CartPole-v1", "dqn", "dqn-mpc", 50_000, 2000)
    return rows


def _tuned_rows(env: str, base: str, mpc: str, steps: int, every: int) -> list[Row]:
    """The tuned rows: ``sample-efficiency``'s runs (preset buffer and 5k) plus the joint model."""
    b = {"steps": steps, "eval_every": every, "eval_episodes": 10}
    over = dqn_exploration(steps) if base == "dqn" else {}
    rows = []
    for buf, what in ((None, ""), (5000, " buffer 5k")):
        rows.append(Row(f"{base.upper()}{what} (tuned)", env, base, "tuned", None, "separate", buf, over, b,
                        "base" if buf is None else "base small"))
        for model in ("separate", "joint"):
            for n in (2, 3):
                tag = "P/R" if model == "separate" else "PR"
                rows.append(Row(f"{mpc.upper()} N={n} {tag}{what} (tuned)", env, mpc, "tuned", n, model, buf, over, b,
                                f"{'equal' if buf is None else 'small'} {model}"))
    return rows


def _pendulum_rows(quick: bool) -> list[Row]:
    env = "Pendulum-v1"
    if quick:
        b = {"steps": 400, "eval_every": 200, "eval_episodes": 2}
        fast = {"learning_starts": 100, "gate_every": 50}
        return [Row("DDPG (paper)", env, "ddpg", "paper", None, "separate", 10_000, fast, b, "base"),
                Row("DDPG-MPC N=2 P/R (paper)", env, "ddpg-mpc", "paper", 2, "separate", 5000, fast, b,
                    "ratio separate"),
                Row("DDPG-MPC N=2 PR (paper)", env, "ddpg-mpc", "paper", 2, "joint", 5000, fast, b, "ratio joint"),
                Row("DDPG-MPC N=2 as-coded (paper)", env, "ddpg-mpc", "paper", 2, "separate", 5000,
                    {**fast, **AS_CODED}, b, "as-coded")]
    paper = {"episodes": 200, "eval_every": 1000, "eval_episodes": 10}
    rows = [Row("DDPG (paper)", env, "ddpg", "paper", None, "separate", 10_000, {}, paper, "base")]
    rows += _model_grid(env, "ddpg-mpc", "paper", (2, 3), 5000, 10_000, paper, " (paper)")
    rows.append(Row("DDPG-MPC N=2 as-coded (paper)", env, "ddpg-mpc", "paper", 2, "separate", 5000, AS_CODED, paper,
                    "as-coded"))
    rows += _tuned_rows(env, "ddpg", "ddpg-mpc", 20_000, 500)
    return rows


HUMANOID = "Humanoid-v5"
HUMANOID_CUT = {"steps": 1_000_000, "seeds": 5, "buffer": "1e6 (DDPG) / 1e5 (DDPG-MPC, a tenth) and 1e6 (equal)"}
"""The full preset against the paper: the paper trains ~520 episodes over 4 trials (SPEC 9: buffer 1e6 / 1e5,
N = 3); here 1M env steps on 5 seeds from 100, evaluation every 10k steps over 10 episodes."""
HUMANOID_2CORE = {"steps": 50_000, "eval_every": 5000, "seeds": 3}
"""``paper-humanoid-2core``: the paper preset and buffers, cut to what a shared 2-core machine trains in half an hour
(measured by its runs: 340-390 s per DDPG run and about 630 s per DDPG-MPC N=3 run of 50k steps, 40k updates, so
about 9 and 15 ms an update; one 1M-step run of the full preset is then 2.3-4.4 CPU h and its 30 runs about 120 CPU
h). The paper's headline pair, DDPG against DDPG-MPC N=3 P/R at the paper's tenth buffer, plus that row with its gate
opened (:data:`HUMANOID_GATE_FIX`), on 3 seeds, 5% of the full preset's steps, which is more than the paper's ~520
episodes (falling Humanoid episodes are short: episode 520 comes at about 13k steps here); dropped: the PR (joint)
rows, the equal-buffer rows (at 50k steps the 1e5 buffer never fills: the same experiment) and the as-coded row."""


HUMANOID_GATE_FIX = {"eps_m": 0.5}
"""A gate bound Humanoid's model meets. At eps_m = 0.05 the gate of the three paper-preset runs never opened: the
held-out error (mean over the outputs of the squared error over the output's variance) fell to about 0.3 by 15k
steps and stayed at 0.2-0.35 up to 50k; 0.5 opens the gate at 11k-16k steps (a row, like the UAV's fix)."""


def _humanoid_rows(quick: bool) -> list[Row]:
    if quick:
        b = {"steps": 300, "eval_every": 150, "eval_episodes": 1}
        fast = {"learning_starts": 100, "gate_every": 50}
        return [Row("DDPG (paper)", HUMANOID, "ddpg", "paper", None, "separate", 1_000_000, fast, b, "base"),
                Row("DDPG-MPC N=3 PR (paper)", HUMANOID, "ddpg-mpc", "paper", 3, "joint", 100_000, fast, b,
                    "ratio joint")]
    b = {"steps": HUMANOID_CUT["steps"], "eval_every": 10_000, "eval_episodes": 10}
    rows = [Row("DDPG (paper)", HUMANOID, "ddpg", "paper", None, "separate", 1_000_000, {}, b, "base")]
    rows += _model_grid(HUMANOID, "ddpg-mpc", "paper", (3,), 100_000, 1_000_000, b, " (paper)")
    rows.append(Row("DDPG-MPC N=3 as-coded (paper)", HUMANOID, "ddpg-mpc", "paper", 3, "separate", 100_000, AS_CODED,
                    b, "as-coded"))
    return rows


def _humanoid_2core_rows(quick: bool) -> list[Row]:
    """The 2-core cut of :func:`_humanoid_rows` (:data:`HUMANOID_2CORE`); its quick preset is the full study's."""
    if quick:
        return _humanoid_rows(True)
    b = {"steps": HUMANOID_2CORE["steps"], "eval_every": HUMANOID_2CORE["eval_every"], "eval_episodes": 10}
    full = {r.label: r for r in _humanoid_rows(False)}
    base, mpc = full["DDPG (paper)"], full["DDPG-MPC N=3 P/R (paper)"]
    return [replace(base, budget=b), replace(mpc, budget=b),
            replace(mpc, label="DDPG-MPC N=3 P/R eps_m=0.5", overrides=HUMANOID_GATE_FIX, budget=b,
                    claim="ratio separate gate")]


# The UAV. The paper preset trains 30 episodes; the study trains 150 (about 6.8k env steps; the evaluation
# return had flattened near -18 by then on dev seed 0) and evaluates every 500 env steps on 10 training resets.
UAV_EPISODES = 150
UAV_SNAPSHOTS = (7, 23)
UAV_HEADING = {"env_kwargs": {"heading_in_obs": True}}
"""The 12-D state (the unit previous displacement appended): the kinematic limits' missing input."""
UAV_GATE_FIX = {"eps_m": 0.2}
"""The gate bound the UAV's model can meet. The held-out error is the mean over the outputs of the squared error
of each state change divided by its variance (like 1 - R^2). On dev seed 0 (150 episodes, DDPG-MPC N=2 P/R, 9-D)
it ended at 0.108; per output, on 1500 fresh transitions of that policy: the obstacle velocity's change 0.32 and
0.20 (a circling obstacle's angular rate is in no state: irreducible), the goal offset's 0.21, 0.19, 0.11 (the
heading the kinematic limits act on is not in the 9-D state), the reward 0.61 (the arrival bonus). The two
obstacle-velocity outputs alone contribute 0.05 to the mean: eps_m = 0.05 cannot be met by construction. With
the joint model (the paper's for the UAV) the held-out error sat at 0.13-0.16 from episode 60 on, so eps_m = 0.15
flickered (gate open for 49% of the updates, each reopening restarting the ramp); 0.2 is met from about episode
35 on."""


def _uav_rows(quick: bool) -> list[Row]:
    if quick:
        b = {"episodes": 6, "eval_every": 120, "eval_episodes": 1}
        fast = {"learning_starts": 60, "train_freq": 10, "gradient_steps": 10, "gate_every": 20,
                "validation_fraction": 0.25, "env_kwargs": {"max_steps": 40}}
        return [Row("DDPG (paper)", UAV, "ddpg", "paper", None, "separate", 1_000_000, fast, b, "base"),
                Row("DDPG-MPC N=2 PR (paper)", UAV, "ddpg-mpc", "paper", 2, "joint", 100_000, fast, b, "ratio joint"),
                Row("DDPG-MPC N=2 PR eps_m=1e9", UAV, "ddpg-mpc", "paper", 2, "joint", 100_000,
                    {**fast, "eps_m": 1e9}, b, "ablation")]
    b = {"episodes": UAV_EPISODES, "eval_every": 500, "eval_episodes": 10}
    # In priority order: the headline pair and the gate fix (seeds outermost), then the rest (rows outermost).
    return [
        Row("DDPG (paper)", UAV, "ddpg", "paper", None, "separate", 1_000_000, {}, b, "base"),
        Row("DDPG-MPC N=2 PR (paper)", UAV, "ddpg-mpc", "paper", 2, "joint", 100_000, {}, b, "ratio joint"),
        Row("DDPG-MPC N=2 PR eps_m=0.2", UAV, "ddpg-mpc", "paper", 2, "joint", 100_000, UAV_GATE_FIX, b,
            "ratio joint gate"),
        Row("DDPG-MPC N=2 P/R (paper)", UAV, "ddpg-mpc", "paper", 2, "separate", 100_000, {}, b, "ratio separate"),
        Row("DDPG-MPC N=2 as-coded (paper)", UAV, "ddpg-mpc", "paper", 2, "joint", 100_000, AS_CODED, b, "as-coded"),
        Row("DDPG-MPC N=2 PR equal buffer (paper)", UAV, "ddpg-mpc", "paper", 2, "joint", 1_000_000, {}, b,
            "equal joint"),
        Row("DDPG heading_in_obs", UAV, "ddpg", "paper", None, "separate", 1_000_000, UAV_HEADING, b, "tuned base"),
        Row("DDPG-MPC N=2 PR heading_in_obs eps_m=0.2", UAV, "ddpg-mpc", "paper", 2, "joint", 100_000,
            {**UAV_HEADING, **UAV_GATE_FIX}, b, "tuned ratio joint gate"),
    ]


UAV_NOTES = f"""## Cuts and notes (paper-uav)

- Budget: {UAV_EPISODES} episodes a run (about 7k env steps); the paper trains 30 (SPEC 9). The paper preset otherwise
  (256-256 nets, Adam 1e-3, gamma 0.99, tau 0.005, batch 128, 50 updates every 50 steps, noise 0.3 decaying to 0.05
  over 10k steps). Evaluation every 500 env steps on 10 training resets (x axis: env steps, so that seeds align).
- Buffers: 1e6 (DDPG) and 1e5 (DDPG-MPC, the paper's tenth) and 1e6 (equal). At 7k steps neither buffer ever fills,
  so the paper's ratio and the equal buffer are the same experiment at this budget (the equal-buffer row is run
  late, as a check, not as evidence).
- The gate: at the repository's default eps_m = 0.05 the UAV model's gate cannot open (see
  `gate_investigation.md`: the obstacle-velocity outputs of a circling obstacle are unpredictable from the state
  and alone put 0.05 into the gate's mean). The row `eps_m=0.2` is the fix; its gate-open fraction is in the gate
  table above.
- Flown paths at training episodes {", ".join(map(str, UAV_SNAPSHOTS))}: the agents of the same options stopped
  after that many episodes (their `episodes.csv` equals the long run's first rows, checked on seed 100).
- The obvious fixes, each a named row on 5 seeds (2 until 2026-12-24), last in the order:
  `collision_terminates`, exploration `noise 0.1`, `eps_m=0.1` (and `heading_in_obs` above, on 5). A reward-scale
  row is not in the grid: neither the env's config nor the agents' has a reward-scale setting (adding one is
  another work stream's file).
- With the gate shut (eps_m = 0.05), the P/R, PR, as-coded and equal-buffer rows give the same numbers in every
  table on all 5 seeds (the model never enters the critic's target): one experiment, DDPG-MPC's baseline in
  disguise; only the eps_m=0.2 rows use their model.
- Resume / finish: `mpc-bridge study paper-uav --workers 1 --out results` (done runs are skipped).
"""


def _uav_ablation_rows() -> list[Row]:
    """The obvious fixes, each a named row (fewer seeds: see the study's ``build``)."""
    b = {"episodes": UAV_EPISODES, "eval_every": 500, "eval_episodes": 10}
    out = []
    for name, over in (("collision_terminates", {"env_kwargs": {"collision_terminates": True}}),
                       ("noise 0.1", {"exploration_noise": 0.1, "noise_final": 0.05}),
                       ("eps_m=0.1", {"eps_m": 0.1})):
        out.append(Row(f"DDPG-MPC N=2 PR {name}", UAV, "ddpg-mpc", "paper", 2, "joint", 100_000, over, b,
                       "ablation"))
    return out


# ------------------------------------------------------------------------------------------ job kinds (UAV)
def _fly(controller: Any, env: Any, labels: Sequence[Any]) -> tuple[list[dict], list[dict]]:
    """Fly ``controller`` on the scenarios ``labels``: one metrics row per flight, and the flown paths."""
    from mpc_bridge.envs.uav import obstacle_state
    from mpc_bridge.evaluation import evaluate
    from studies.baselines.uav import path_metrics

    rows, paths = [], []
    cfg = env.unwrapped.config
    for label in labels:
        res = evaluate(controller, env, episodes=1, options={"scenario": label})
        ep = res.episodes[0]
        path = np.asarray(env.unwrapped.path, dtype=float)
        t = cfg.dt * np.arange(len(path))
        obst, _ = obstacle_state(env.unwrapped.scenario, t)
        clear = np.linalg.norm(path[:, :2] - obst[:, :2], axis=1) - cfg.collision_radius
        m = path_metrics(path, clear, cfg.dt, bool(ep.last_info.get("reached_goal", False)))
        rows.append({"scenario": label, "success": int(bool(ep.success)), "collisions": int(ep.collisions),
                     "return": float(ep.ret), "steps": int(ep.length), **m})
        if label == "test":
            paths += [{"scenario": label, "t": float(ti), "x": p[0], "y": p[1], "z": p[2]} for ti, p in zip(t, path)]
    return rows, paths


def _uav_labels(n: int) -> list[Any]:
    return [*range(n), "test"]


def _flights_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    from studies.jobs import canonical_options

    unknown = sorted(set(options) - {"train", "scenarios", "snapshots"})
    if unknown:
        raise ValueError(f"options of job kind 'uav-flights' have unknown field(s) {unknown}; valid: "
                         "['scenarios', 'snapshots', 'train']")
    if "train" not in options or not isinstance(options["train"], Mapping):
        raise ValueError("options of job kind 'uav-flights' need 'train': the options of a 'train' run on the UAV")
    train = canonical_options("train", options["train"])
    if train["env_id"] != UAV:
        raise ValueError(f"train.env_id of a 'uav-flights' run must be {UAV!r}, got {train['env_id']!r}")
    scenarios = int(check_positive("scenarios", options.get("scenarios", 20), integer=True))
    snaps = options.get("snapshots", [])
    if not isinstance(snaps, (list, tuple)):
        raise ValueError(f"snapshots must be a list of episode counts, got {snaps!r}")
    snaps = sorted({int(check_positive("snapshots[i]", s, integer=True)) for s in snaps})
    if train["episodes"] is None or any(s >= train["episodes"] for s in snaps):
        raise ValueError(f"snapshots must be episode counts below the run's episodes ({train['episodes']}), got "
                         f"{snaps}; give train.episodes")
    return {"train": train, "scenarios": scenarios, "snapshots": snaps}


def _flights_tags(options: dict[str, Any]) -> dict[str, Any]:
    from studies.jobs import job_kind

    return job_kind("train").tags(options["train"])


def _flight_stages(options: Mapping[str, Any]) -> list[tuple[str, int, dict[str, Any]]]:
    """``(stage, episodes, train options)``: the final agent, then each snapshot (the run stopped after that many
    episodes)."""
    train = dict(options["train"])
    return [("final", train["episodes"], train),
            *((f"episode {e}", e, {**train, "episodes": e}) for e in options["snapshots"])]


def _flight_needs(options: dict[str, Any]) -> list[tuple[RunSpec, tuple[str, ...]]]:
    """The ``"train"`` runs a ``"uav-flights"`` run flies (each its own run in the store, shared)."""
    return [(RunSpec("train", opts), ("agent.pt",)) for _, _, opts in _flight_stages(options)]


def _run_flights(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The ``"uav-flights"`` job: the greedy flights of its train run and snapshot runs (done first by the
    runner: :func:`_flight_needs`)."""
    import torch

    from learned_mpc.training import greedy_controller, load_agent, make_env
    from studies.store import RunStore

    torch.set_num_threads(1)
    folder = Path(folder)
    store = RunStore(folder.parent)
    flights, paths, idents = [], [], {}
    main = None
    for stage, episodes, opts in _flight_stages(options):
        run = store.needed(RunSpec("train", opts), "agent.pt")
        idents[stage] = run.identity
        if stage == "final":
            main = run.folder
        agent = load_agent(run.folder)
        env = make_env(UAV, read_json(run.folder / "config.json")["run"].get("env_kwargs"))
        try:
            rows, pts = _fly(greedy_controller(agent), env, _uav_labels(options["scenarios"]))
        finally:
            env.close()
        flights += [{"stage": stage, "episode": episodes, **r} for r in rows]
        paths += [{"stage": stage, "episode": episodes, **p} for p in pts]
    for name in ("eval.csv", "episodes.csv", "timing.csv"):
        if (main / name).is_file():
            atomic_write(folder / name, lambda fh, src=main / name: fh.write(src.read_bytes()))
    write_csv(folder / "flights.csv", flights, UAV_FLIGHT_COLUMNS)
    write_csv(folder / "paths.csv", paths, PATH_COLUMNS)
    final = [r for r in flights if r["stage"] == "final"]
    summary = dict(read_json(main / "summary.json"))
    summary = {k: v for k, v in summary.items() if not k.endswith(("_csv", "_json")) and k not in ("agent", "files",
                                                                                                   "out")}
    return {**summary, "train_runs": idents, **_flight_summary(final)}


def _flight_summary(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    ev = [r for r in rows if str(r["scenario"]) != "test"]
    test = [r for r in rows if str(r["scenario"]) == "test"]
    ok = [r for r in ev if int(r["success"])]
    return {"eval_success": int(sum(int(r["success"]) for r in ev)), "eval_scenarios": len(ev),
            "eval_collision_flights": int(sum(int(r["collisions"]) > 0 for r in ev)),
            "eval_return_mean": float(np.mean([float(r["return"]) for r in ev])) if ev else math.nan,
            "test_success": int(test[0]["success"]) if test else 0,
            "test_collisions": int(test[0]["collisions"]) if test else 0,
            "path_length_mean": float(np.mean([float(r["path_length"]) for r in ok])) if ok else math.nan,
            "time_to_goal_mean": float(np.mean([float(r["time_to_goal"]) for r in ok])) if ok else math.nan}


REFERENCES = ("constant", "keepout-mpc")


def _reference_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - {"controller", "action", "scenarios"})
    if unknown:
        raise ValueError(f"options of job kind 'uav-reference' have unknown field(s) {unknown}; valid: "
                         "['action', 'controller', 'scenarios']")
    ctrl = check_choice("controller", options.get("controller"), REFERENCES)
    out: dict[str, Any] = {"controller": ctrl,
                           "scenarios": int(check_positive("scenarios", options.get("scenarios", 20), integer=True))}
    if ctrl == "constant":
        action = [float(a) for a in options.get("action", BEST_CONSTANT_ACTION)]
        if len(action) != 3 or any(abs(a) > 1 for a in action):
            raise ValueError(f"action must be 3 numbers in [-1, 1], got {options.get('action')!r}")
        out["action"] = action
    return out


def _reference_tags(options: dict[str, Any]) -> dict[str, Any]:
    label = (f"constant action {options['action']}" if options["controller"] == "constant" else "keep-out MPC")
    return {"env": UAV, "method": label, "horizon": "", "model": "", "buffer_size": ""}


def _run_reference(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The ``"uav-reference"`` job: the best constant action (ifds) or the keep-out MPC (velocity mode)."""
    import gymnasium as gym

    import mpc_bridge  # noqa: F401  (registers the env)
    from studies.baselines.uav import ConstantAction, UAVKeepOutMPC

    folder = Path(folder)
    if options["controller"] == "constant":
        env = gym.make(UAV)
        ctrl = ConstantAction(options["action"])
    else:
        env = gym.make(UAV, action_mode="velocity")
        ctrl = UAVKeepOutMPC(env=env)
    try:
        rows, pts = _fly(ctrl, env, _uav_labels(options["scenarios"]))
    finally:
        env.close()
    s = _flight_summary(rows)
    write_csv(folder / "flights.csv", [{"stage": "final", "episode": 0, **r} for r in rows], UAV_FLIGHT_COLUMNS)
    write_csv(folder / "paths.csv", [{"stage": "final", "episode": 0, **p} for p in pts], PATH_COLUMNS)
    ret = [float(r["return"]) for r in rows if str(r["scenario"]) != "test"]
    write_csv(folder / "eval.csv", [{"step": 0, "episode": 0, "eval_return_mean": float(np.mean(ret)),
                                     "eval_return_std": float(np.std(ret))}], EVAL_COLUMNS)
    return s


register_job("uav-flights", _run_flights, normalise=_flights_normalise, tags=_flights_tags, needs=_flight_needs)
register_job("uav-reference", _run_reference, normalise=_reference_normalise, tags=_reference_tags)


# ---------------------------------------------------------------------------------------------- the report
def _episodes(folder: str | Path) -> list[dict[str, Any]]:
    path = Path(folder) / "episodes.csv"
    return read_csv(path) if path.is_file() else []


def _f(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def gate_fraction(episodes: Sequence[Mapping[str, Any]]) -> float:
    """Fraction of a run's updates made with the model gate open (each episode's updates at its logged gate).

    Parameters
    ----------
    episodes : sequence of mapping
        Rows of ``episodes.csv`` (``gate`` 0/1 at the episode's end, ``updates`` in the episode).

    Returns
    -------
    float
        In [0, 1]; ``nan`` when the run made no update or logged no gate.
    """
    gates = np.array([_f(r.get("gate")) for r in episodes])
    upd = np.array([_f(r.get("updates")) for r in episodes])
    keep = np.isfinite(gates) & np.isfinite(upd)
    if not keep.any() or upd[keep].sum() <= 0:
        return math.nan
    return float((gates[keep] * upd[keep]).sum() / upd[keep].sum())


def _is_mpc(run: Mapping[str, Any]) -> bool:
    return str(run.get("method", "")).find("-MPC") >= 0 or str(run.get("method", "")).endswith("-mpc")


def _groups(runs: Sequence[Mapping[str, Any]], env: str | None = None) -> dict[str, list[Mapping[str, Any]]]:
    out: dict[str, list[Mapping[str, Any]]] = {}
    for r in runs:
        if r["status"] == "done" and (env is None or r["env"] == env):
            out.setdefault(str(r["method"]), []).append(r)
    return out


def _series(episodes: Sequence[Mapping[str, Any]], x: str, y: str) -> tuple[np.ndarray, np.ndarray]:
    xs = np.array([_f(r.get(x)) for r in episodes])
    ys = np.array([_f(r.get(y)) for r in episodes])
    keep = np.isfinite(xs) & np.isfinite(ys)
    return xs[keep], ys[keep]


def _band(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Median and interquartile band of curves on a common grid (each interpolated inside its own range)."""
    lo = min(c[0][0] for c in curves)
    hi = max(c[0][-1] for c in curves)
    grid = np.linspace(lo, hi, 60)
    m = np.array([np.where((grid >= c[0][0]) & (grid <= c[0][-1]), np.interp(grid, c[0], c[1]), np.nan)
                  for c in curves])
    with np.errstate(all="ignore"), _quiet():
        return grid, np.nanmedian(m, 0), np.nanpercentile(m, 25, 0), np.nanpercentile(m, 75, 0)


class _quiet:
    def __enter__(self) -> None:
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc: Any) -> None:
        self._w.__exit__(*exc)


def _plot_model_loss(runs: Sequence[Mapping[str, Any]], env: str, path: Path, x: str,
                     eps_m: Sequence[float], baselines: Mapping[str, str] | None = None) -> bool:
    """Model training loss and held-out error per MPC method (Fig. 4c, 4e, 6b): median and IQR over seeds, a row
    of panels per baseline (the methods compared against it, at most :data:`MAX_CURVES` a row), then the rest."""
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    xcol = "step" if x == "step" else "episode"
    groups = {m: rs for m, rs in _groups(runs, env).items() if any(_is_mpc(r) for r in rs)}
    data = {}
    for method, rs in groups.items():
        eps = [_episodes(r["folder"]) for r in rs]
        tr = [_series(e, xcol, "model_loss") for e in eps]
        va = [_series(e, xcol, "model_val_error") for e in eps]
        tr = [c for c in tr if c[0].size > 1]
        va = [c for c in va if c[0].size > 1]
        if tr or va:
            data[method] = (tr, va)
    if not data:
        return False
    keys = list(data)
    families: dict[str | None, list[str]] = {}
    for k in keys:
        families.setdefault((baselines or {}).get(k), []).append(k)
    panels = [fam[i:i + MAX_CURVES] for fam in families.values() for i in range(0, len(fam), MAX_CURVES)]
    fig, axes = plt.subplots(len(panels), 2, figsize=(11, 3.6 * len(panels)), squeeze=False)
    colors = plt.get_cmap("tab10")
    for row, panel in zip(axes, panels):
        for j, method in enumerate(panel):
            for ax, curves in zip(row, data[method]):
                if not curves:
                    continue
                g, med, q1, q3 = _band(curves)
                ax.plot(g, med, color=colors(j), lw=1.3, label=f"{method} (n={len(curves)})")
                ax.fill_between(g, q1, q3, color=colors(j), alpha=0.18, lw=0)
        base = (baselines or {}).get(panel[0])
        of = f"\nthe methods compared against {base}" if base else ""
        row[0].set_title("model training loss (minibatch; normalised squared errors summed over outputs)" + of,
                         fontsize=9)
        row[1].set_title("held-out gate error (mean over outputs); dashed: the gate bounds eps_m" + of, fontsize=9)
        for k, bound in enumerate(sorted(set(eps_m))):
            row[1].axhline(bound, color="0.3", ls=("--", ":")[k % 2], lw=0.8)
            row[1].annotate(f"eps_m = {bound:g}", (0.01, bound), xycoords=("axes fraction", "data"), fontsize=7,
                            va="bottom")
        for ax in row:
            ax.set_yscale("log")
            ax.set_xlabel("env steps" if xcol == "step" else "episodes")
            if ax.get_legend_handles_labels()[0]:  # a panel whose runs logged no such curve has no legend
                ax.legend(fontsize=7)
    fig.suptitle(f"{env}: learned model", fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)
    return True


def _fmt(v: Any, digits: int = 3) -> str:
    from studies.report import format_number

    return format_number(v, digits)


def _gate_table(runs: Sequence[Mapping[str, Any]]) -> tuple[str, list[str]]:
    lines = ["| env | method | buffer | runs | gate open (fraction of updates): median [min, max] | never opened |",
             "|---|---|---|---|---|---|"]
    flagged = []
    for (env, method), rs in _by_env_method(runs).items():
        if not any(_is_mpc(r) for r in rs):
            continue
        fr, never = [], 0
        for r in rs:
            e = _episodes(r["folder"])
            fr.append(gate_fraction(e))
            if gate_never_opened(e):
                never += 1
                flagged.append(f"{method} seed={r.get('seed')} ({Path(r['folder']).name}): gate never opened; "
                               "this run is its baseline in disguise")
        v = np.array([f for f in fr if math.isfinite(f)])
        cell = f"{np.median(v):.3f} [{v.min():.3f}, {v.max():.3f}]" if v.size else "no updates"
        buf = _fmt(rs[0].get("buffer_size"))
        lines.append(f"| {env} | {method} | {buf} | {len(rs)} | {cell} | {never}/{len(rs)} |")
    return "\n".join(lines) + "\n", flagged


def _state_table(runs: Sequence[Mapping[str, Any]]) -> str:
    """Per row of the grid: how many of its runs are done, not finished, failed (a partial study says so)."""
    counts: dict[tuple[str, str], dict[str, int]] = {}
    for r in runs:
        c = counts.setdefault((str(r["env"]), str(r["method"])), {"done": 0, "not finished": 0, "failed": 0})
        c[r["status"]] = c.get(r["status"], 0) + 1
    lines = ["## State of the grid", "", "| env | method | done | not finished | failed |", "|---|---|---|---|---|"]
    lines += [f"| {e} | {m} | {c['done']} | {c['not finished']} | {c['failed']} |" for (e, m), c in counts.items()]
    return "\n".join(lines) + "\n"


def _by_env_method(runs: Sequence[Mapping[str, Any]]) -> dict[tuple[str, str], list[Mapping[str, Any]]]:
    out: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in runs:
        if r["status"] == "done":
            out.setdefault((str(r["env"]), str(r["method"])), []).append(r)
    return out


def _threshold_table(runs: Sequence[Mapping[str, Any]], x: str) -> str:
    from mpc_bridge.metrics import seed_summary

    unit = "steps" if x == "step" else "episodes"
    lines = [f"| env | method | buffer | runs | first hold ({unit}): median [min, max] | never held | "
             "reached at the end (not held) | first reach: median [min, max] | never reached |",
             "|---|---|---|---|---|---|---|---|---|"]
    for (env, method), rs in _by_env_method(runs).items():
        h = seed_summary([_f(r.get("first_hold")) for r in rs])
        q = seed_summary([_f(r.get("first_reach")) for r in rs])
        if all(math.isnan(_f(r.get("threshold"))) for r in rs):
            continue

        def cell(s: dict) -> str:
            rng = "" if math.isnan(s["min"]) else f" [{_fmt(s['min'], 4)}, {_fmt(s['max'], 4)}]"
            return _fmt(s["median"], 4) + rng

        at_end = sum(_f(r.get("reached_end")) == 1.0 for r in rs)
        lines.append(f"| {env} | {method} | {_fmt(rs[0].get('buffer_size'))} | {len(rs)} | {cell(h)} | "
                     f"{h['n_never']}/{h['n']} | {at_end}/{h['n']} | {cell(q)} | {q['n_never']}/{q['n']} |")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Claim:
    """A claim of the paper, read as ``P(score of x > score of y)`` against 0.5."""

    text: str
    x: str
    y: str
    greater: bool = True
    """``True``: the claim is that x beats y; ``False``: that x does not beat y."""


def baselines_of(rows: Sequence[Row]) -> dict[str, str]:
    """``MPC row label -> its baseline's label``: the baseline row of the same env, preset, observation and
    buffer family (the paper's pairing; ablation rows have none). The claims and the figures' panels use it.

    Parameters
    ----------
    rows : sequence of Row
        The grid.

    Returns
    -------
    dict
    """
    def key(r: Row) -> tuple:
        heading = bool(r.overrides.get("env_kwargs", {}).get("heading_in_obs", False))
        return (r.env, r.preset, heading, "small" in r.claim)

    bases = {key(r): r for r in rows if r.claim.startswith(("base", "tuned base"))}
    return {r.label: bases[key(r)].label for r in rows
            if key(r) in bases and r.algo.endswith("-mpc") and r.claim != "ablation"}


def _study_baselines(rows_fn: Any) -> dict[str, str]:
    """A study's ``baselines`` map: :func:`baselines_of` over its quick and its full grid."""
    return {**baselines_of(rows_fn(True)), **baselines_of(rows_fn(False))}


def claims_of(rows: Sequence[Row]) -> list[Claim]:
    """The paper's claims over a grid: MPC at the paper's buffer beats the baseline; the same at an equal
    buffer (the confound removed); the joint model beats the separate one; an extra step does not help; the
    released code's targets match the equations' (as-coded vs the multistep row).

    Parameters
    ----------
    rows : sequence of Row
        The grid.

    Returns
    -------
    list of Claim
    """
    out: list[Claim] = []
    by = {r.label: r for r in rows}
    base_of = baselines_of(rows)
    for r in rows:
        if r.label not in base_of:
            continue
        base = by[base_of[r.label]]
        what = ("the paper's buffer" if "ratio" in r.claim else "an equal buffer" if "equal" in r.claim
                else "a 5k buffer, as the baseline's" if "small" in r.claim else "the released code's targets")
        out.append(Claim(f"{r.label} beats {base.label} ({what}; paper: the MPC variant needs fewer samples)",
                         r.label, base.label))
    for r in rows:
        if "eps_m" in r.overrides and r.claim != "ablation":
            rest = {k: v for k, v in r.overrides.items() if k != "eps_m"}
            same = (r.algo, r.env, r.model, r.horizon, r.buffer_size)
            twin = [t for t in rows if (t.algo, t.env, t.model, t.horizon, t.buffer_size) == same
                    and t.claim != "ablation" and dict(t.overrides) == rest]
            if twin:
                out.append(Claim(f"{r.label} beats {twin[0].label} (a check, not the paper's: the model used, gate "
                                 "open, against the same row with its gate shut)", r.label, twin[0].label))
        if r.model == "joint" and " PR" in r.label and r.label.replace(" PR", " P/R") in by:
            out.append(Claim(f"{r.label} beats {r.label.replace(' PR', ' P/R')} (paper: the joint model PR is better)",
                             r.label, r.label.replace(" PR", " P/R")))
        if r.horizon == 3 and r.label.replace("N=3", "N=2") in by and r.env.startswith("CartPole"):
            out.append(Claim(f"{r.label} does not beat {r.label.replace('N=3', 'N=2')} (paper: an extra step does "
                             "not reduce the samples further)", r.label, r.label.replace("N=3", "N=2"), greater=False))
    return out


def _auc_by_method(runs: Sequence[Mapping[str, Any]], env: str | None = None) -> dict[str, np.ndarray]:
    out = {}
    for m, rs in _groups(runs, env).items():
        v = np.array([_f(r.get("auc")) for r in rs])
        v = v[np.isfinite(v)]
        if v.size:
            out[m] = v
    return out


def _verdicts(runs: Sequence[Mapping[str, Any]], claims: Sequence[Claim], score: dict[str, np.ndarray],
              what: str) -> str:
    from mpc_bridge.metrics import probability_of_improvement, verdict
    from studies.report import chance_note, interim_line, interim_note, planned_counts, seeds_cell

    lines = [f"| claim | P({what} of x > y) [95% CI] | runs x / y | verdict | seeds to settle |",
             "|---|---|---|---|---|"]
    planned = planned_counts(runs)
    n = interim = 0
    tested: list[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]] = []
    for c in claims:
        if c.x not in score or c.y not in score:
            continue
        n += 1
        if min(score[c.x].size, score[c.y].size) < MIN_VERDICT_RUNS:
            lines.append(f"| {c.text} | — | {score[c.x].size} / {score[c.y].size} | too few runs for a verdict "
                         f"(needs {MIN_VERDICT_RUNS} a side) | — |")
            continue
        p = probability_of_improvement(score[c.x], score[c.y])
        tested.append((score[c.x], score[c.y], p))
        v = verdict(p[1], p[2], 0.5, greater=c.greater)
        need = seeds_cell(score[c.x], score[c.y], v != "inconclusive") or "—"
        done = (score[c.x].size, score[c.y].size)
        plan = (planned.get(c.x, done[0]), planned.get(c.y, done[1]))
        if done != plan:
            v += f" ({interim_note(done, plan)})"
            interim += 1
        lines.append(f"| {c.text} | {p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}] | {done[0]} / {done[1]} | {v} | {need} |")
    if not n:
        return "_no claim has finished runs on both sides yet_\n"
    if tested:  # many intervals at 95%: some land off 0.5 by chance alone, and more on few seeds
        lines += ["", chance_note(tested, "claims") + " A lone agreement is a lead, not a confirmation."]
    if interim:
        lines += ["", interim_line(interim, "claims", len(tested))]
    return "\n".join(lines) + "\n"


def deep_report(rows_: Sequence[Row], study_name: str, x: str, eps_m: float = 0.05
                ) -> Any:
    """The report hook of a deep study: model-loss figures, gate table and flags, threshold table, verdicts.

    Parameters
    ----------
    rows_ : sequence of Row
        The full grid (for the claims).
    study_name : str
        Study name (titles).
    x : {"step", "episode"}
        Axis of the curves.
    eps_m : float, default 0.05
        The gate bound drawn on the held-out error panel.

    Returns
    -------
    callable
        ``report(rows, runs, folder) -> markdown`` (:attr:`studies.spec.Study.report`).
    """

    def report(result_rows: list[dict], runs: list[dict], folder: Path) -> str:
        folder = Path(folder)
        text = [_state_table(runs)]
        table = _threshold_table(runs, x)
        if table.count("\n") > 2:  # rows beyond the header: the env has a registered threshold
            text += ["## Steps to threshold per method (from `runs.csv`)", "", table]
        gate, flagged = _gate_table(runs)
        text += ["## Model gate: fraction of training with the gate open", "",
                 "Per run: the updates of each episode counted at the gate state logged at its end "
                 "(`episodes.csv`).", "", gate]
        if flagged:
            text += ["**Gate never opened (baseline in disguise):**", ""] + [f"- {f}" for f in flagged] + [""]
        for env in sorted({r["env"] for r in runs if r["status"] == "done"}):
            name = f"{env.replace('/', '_')}_model_loss.png"
            bounds = [eps_m] + [float(r.overrides["eps_m"]) for r in rows_ if r.env == env and "eps_m" in r.overrides
                                and float(r.overrides["eps_m"]) < 1e3]
            if _plot_model_loss(runs, env, folder / name, x, bounds, baselines_of(rows_)):
                text += [f"Model-loss curves: `{name}`.", ""]
        if study_name == "paper-uav":
            text += [_uav_section(result_rows, runs, folder), UAV_NOTES]
        text += [_buffer_check(rows_, runs), _cpu_line(runs)]
        text += ["## Verdict per paper claim", "",
                 "Score: each run's area under its evaluation curve (mean evaluation return over the run); "
                 "P(improvement) with its 95% stratified bootstrap interval from rliable "
                 "(`mpc_bridge.metrics`); agrees / disagrees / inconclusive against 0.5.", "",
                 _verdicts(runs, claims_of(rows_), _auc_by_method(runs), "AUC")]
        return "\n".join(text)

    return report


# ------------------------------------------------------------------------------------------ the UAV report
def _flights(folder: str | Path) -> list[dict[str, Any]]:
    path = Path(folder) / "flights.csv"
    return read_csv(path) if path.is_file() else []


def _buffer_check(rows_: Sequence[Row], runs: Sequence[Mapping[str, Any]]) -> str:
    """Equal-buffer rows against their paper-ratio twins, seed by seed: byte-identical ``eval.csv`` and
    ``episodes.csv`` mean the smaller buffer never filled (nothing was evicted): the two rows are one experiment."""
    done = {(str(r["method"]), r.get("seed")): Path(r["folder"]) for r in runs if r["status"] == "done"}
    lines = []
    for r in rows_:
        if not r.claim.startswith("equal"):
            continue
        key = (r.algo, r.env, r.preset, r.model, r.horizon, dict(r.overrides))
        twin = [t for t in rows_ if "ratio" in t.claim and (t.algo, t.env, t.preset, t.model, t.horizon,
                                                            dict(t.overrides)) == key]
        if not twin:
            continue
        same = n = 0
        for (m, seed), folder in done.items():
            other = done.get((twin[0].label, seed))
            if m != r.label or other is None:
                continue
            n += 1
            same += all((folder / f).read_bytes() == (other / f).read_bytes() for f in ("eval.csv", "episodes.csv"))
        if n:
            lines.append(f"- {r.label} against {twin[0].label}: identical curves and losses on {same} of {n} seeds"
                         + (" (the smaller buffer never filled: one experiment at this budget)" if same == n else ""))
    return ("## Buffer check\n\n" + "\n".join(lines) + "\n") if lines else ""


def _cpu_line(runs: Sequence[Mapping[str, Any]]) -> str:
    """The compute of the done runs: the sum of their recorded wall times (one torch thread, one worker)."""
    total, n, seen = 0.0, 0, set()
    for r in runs:
        if r["status"] != "done":
            continue
        folder = Path(r["folder"])
        try:
            summ = read_json(folder / "summary.json")
        except (OSError, ValueError):
            continue
        folders = [folder]
        folders += [folder.parent / f"train-{i[:16]}" for k, i in summ.get("train_runs", {}).items() if k != "final"]
        for f in folders:
            if f in seen:
                continue
            seen.add(f)
            try:
                w = _f(read_json(f / "summary.json").get("wall_time_s"))
            except (OSError, ValueError):
                continue
            if math.isfinite(w):
                total, n = total + w, n + 1
    return (f"## Compute\n\nCPU time of the done runs: {total / 3600:.2f} h ({total:.0f} s wall over {n} training "
            "runs, the sum of their wall times, one torch thread each, on a shared 2-core machine; references not "
            "counted).\n")


def _uav_curves(result_rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[Any, np.ndarray]]:
    """Learned rows' training-evaluation curves: ``method -> seed -> (k, 3) array of step, episode, return``."""
    curves: dict[str, dict[Any, list]] = {}
    for r in result_rows:
        if str(r["method"]).startswith(("constant", "keep-out")):
            continue
        curves.setdefault(str(r["method"]), {}).setdefault(r["seed"], []).append(
            (float(r["step"]), float(r["episode"]), float(r["eval_return"])))
    return {m: {k: np.array(sorted(v)) for k, v in by.items()} for m, by in curves.items()}


def _uav_threshold(result_rows: Sequence[Mapping[str, Any]], bar: float) -> str:
    from mpc_bridge.metrics import curve_metrics, seed_summary

    lines = [f"Steps to the bar's return on the training evaluation (10 training resets, against {bar:.4g}); the "
             "episode counts of the same points in the last column:", "",
             "| method | runs | first hold (env steps): median [min, max] | never held | reached at the end (not held) "
             "| first reach (env steps): median [min, max] | never reached "
             "| first hold (episodes): median [min, max] |",
             "|---|---|---|---|---|---|---|---|"]
    for method, by_seed in _uav_curves(result_rows).items():
        ms = [curve_metrics(c[:, 0], c[:, 2], bar) for c in by_seed.values()]
        me = [curve_metrics(c[:, 1], c[:, 2], bar) for c in by_seed.values()]
        h = seed_summary([m["first_hold"] for m in ms])
        q = seed_summary([m["first_reach"] for m in ms])
        he = seed_summary([m["first_hold"] for m in me])

        def cell(d: dict) -> str:
            return _fmt(d["median"], 4) + ("" if math.isnan(d["min"]) else f" [{_fmt(d['min'], 4)}, "
                                                                          f"{_fmt(d['max'], 4)}]")

        at_end = sum(m["reached_end"] == 1.0 for m in ms)
        lines.append(f"| {method} | {len(ms)} | {cell(h)} | {h['n_never']}/{h['n']} | {at_end}/{h['n']} | {cell(q)} | "
                     f"{q['n_never']}/{q['n']} | {cell(he)} |")
    return "\n".join(lines) + "\n"


def _plot_uav_returns(result_rows: Sequence[Mapping[str, Any]], refs: Mapping[str, float], path: Path) -> bool:
    """Training-evaluation return per learned row (median, IQR over seeds), the reference rows as lines."""
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    curves = _uav_curves(result_rows)
    if not curves:
        return False
    keys = list(curves)
    panels = [keys[i:i + MAX_CURVES] for i in range(0, len(keys), MAX_CURVES)]
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.2), squeeze=False, sharey=True)
    for ax, panel in zip(axes[0], panels):
        for j, m in enumerate(panel):
            cs = [(c[:, 0], c[:, 2]) for c in curves[m].values() if len(c) > 1]
            if not cs:
                continue
            g, med, q1, q3 = _band(cs)
            ax.plot(g, med, color=_COLORS[j], lw=1.4, label=f"{m} (n={len(cs)})")
            ax.fill_between(g, q1, q3, color=_COLORS[j], alpha=0.18, lw=0)
        for k, (name, v) in enumerate(refs.items()):
            ax.axhline(v, color="0.25", ls=("--", ":")[k % 2], lw=0.9, label=f"{name} ({v:.1f}, 20 scenarios)")
        ax.set_xlabel("env steps")
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("evaluation return, 10 training resets (median, IQR)")
    fig.suptitle("mpc_bridge/UAVObstacle-v0: learning curves against the reference controllers", fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)
    return True


_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")
"""Curve colours (red is the obstacle's)."""


def _uav_section(result_rows: Sequence[Mapping[str, Any]], runs: Sequence[Mapping[str, Any]], folder: Path) -> str:
    from mpc_bridge.metrics import iqm_interval, verdict
    from studies.report import interim_line, planned_counts

    groups = _groups(runs)
    planned = planned_counts(runs)
    interim = 0
    const = [r for m, rs in groups.items() if m.startswith("constant action") for r in rs]
    bar = math.nan
    if const:
        f = [r for r in _flights(const[0]["folder"]) if r["stage"] == "final" and r["scenario"] != "test"]
        bar = float(np.mean([_f(r["return"]) for r in f])) if f else math.nan
    lines = ["## UAV: the greedy policy on the 20 evaluation scenarios and the test obstacle", "",
             f"The bar (SPEC 8): success >= 0.9 on the evaluation list and a mean evaluation return above the best "
             f"constant action's ({_fmt(bar, 4)}). Learned rows: medians over seeds [min, max] of the final policy.",
             "", "| method | runs | eval success /20 | flights with a collision | test obstacle ok | "
             "mean eval return | IQM [95% CI] | beats the constant action? | path length (m) | time to goal (s) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    scores: dict[str, np.ndarray] = {}
    for method, rs in groups.items():
        per = []
        for r in rs:
            f = [x for x in _flights(r["folder"]) if x["stage"] == "final"]
            if f:
                per.append(_flight_summary(f))
        if not per:
            continue

        def med(key: str, digits: int = 3, per: list = per) -> str:
            v = np.array([p[key] for p in per], dtype=float)
            v = v[np.isfinite(v)]
            if not v.size:
                return "—"
            return f"{_fmt(float(np.median(v)), digits)}" + (f" [{_fmt(float(v.min()), digits)}, "
                                                             f"{_fmt(float(v.max()), digits)}]" if v.size > 1 else "")

        ret = np.array([p["eval_return_mean"] for p in per])
        scores[method] = ret
        if ret.size >= MIN_VERDICT_RUNS and math.isfinite(bar):
            iq = iqm_interval({"m": ret})["m"]
            iqs = f"{iq[0]:.4g} [{iq[1]:.4g}, {iq[2]:.4g}]"
            beats = verdict(iq[1], iq[2], bar)
            if ret.size != planned.get(method, ret.size):
                beats += f" (interim: {ret.size} of {planned[method]} seeds)"
                interim += 1
        else:
            iqs, beats = "—", "—"
            if math.isfinite(bar):
                ref = method.startswith(("constant", "keep-out"))
                beats = ("yes" if ret.mean() > bar else "no") + ("" if ref else f" (n={ret.size}: no interval)")
        lines.append(f"| {method} | {len(per)} | {med('eval_success')} | {med('eval_collision_flights')} | "
                     f"{sum(p['test_success'] for p in per)}/{len(per)} | {med('eval_return_mean', 4)} | {iqs} | "
                     f"{beats} | {med('path_length_mean')} | {med('time_to_goal_mean')} |")
    if interim:
        lines += ["", interim_line(interim, "rows")]
    if math.isfinite(bar):
        lines += ["", _uav_threshold(result_rows, bar)]
    refs = {}
    for m, rs in groups.items():
        if m.startswith(("constant", "keep-out")):
            f = [r for r in _flights(rs[0]["folder"]) if r["stage"] == "final" and r["scenario"] != "test"]
            refs[m] = float(np.mean([_f(r["return"]) for r in f])) if f else math.nan
    if _plot_uav_returns(result_rows, {k: v for k, v in refs.items() if math.isfinite(v)},
                         folder / "uav_returns.png"):
        lines += ["", "Learning curves against the references: `uav_returns.png`."]
    name = "paths_test_obstacle.png"
    if _plot_paths(runs, folder / name):
        lines += ["", f"Flown paths on the test obstacle (first reporting seed, top view): `{name}`. The agents learn "
                  "from env step 1000 on (about episode 22): at episode 7 every learned row still flies its initial "
                  "actor, so DDPG and DDPG-MPC of one seed fly the same path there."]
    return "\n".join(lines) + "\n"


def _plot_paths(runs: Sequence[Mapping[str, Any]], path: Path) -> bool:
    """Top view of the test-obstacle flights: one panel per training stage, at most five methods a panel."""
    import matplotlib.pyplot as plt  # the caller\'s backend stays (a notebook keeps its inline figures)

    from mpc_bridge.envs.uav import UAVConfig, obstacle_state
    from mpc_bridge.envs.uav_scenarios import resolve_scenario

    groups = _groups(runs)
    picks: dict[str, dict[str, np.ndarray]] = {}
    refs: dict[str, np.ndarray] = {}
    for method, rs in groups.items():
        r = min(rs, key=lambda r: r["seed"] if isinstance(r.get("seed"), int) else -1)
        p = Path(r["folder"]) / "paths.csv"
        if not p.is_file():
            continue
        pts = read_csv(p)
        for stage in dict.fromkeys(x["stage"] for x in pts):
            xyz = np.array([[_f(x["x"]), _f(x["y"]), _f(x["z"])] for x in pts if x["stage"] == stage])
            if method.startswith(("constant", "keep-out")):
                refs[method] = xyz
            else:
                picks.setdefault(stage, {})[method] = xyz
    if not picks and not refs:
        return False
    stages = sorted(picks, key=lambda s: (s == "final", _f(s.split()[-1]) if s != "final" else 0)) or ["final"]
    fig, axes = plt.subplots(1, len(stages), figsize=(5.0 * len(stages), 4.2), squeeze=False)
    cfg = UAVConfig()
    scn = resolve_scenario("test", cfg)
    track, _ = obstacle_state(scn, np.linspace(0, 40, 400))
    for ax, stage in zip(axes[0], stages):
        curves = {**dict(list(picks.get(stage, {}).items())[: MAX_CURVES - min(2, len(refs))]),
                  **dict(list(refs.items())[:2])}
        ax.plot(track[:, 0], track[:, 1], "--", color="tab:red", lw=0.8, label="obstacle track (centre)")
        for k, (m, xyz) in enumerate(curves.items()):
            ax.plot(xyz[:, 0], xyz[:, 1], lw=1.4, color=_COLORS[k], label=m,
                    ls=":" if m in refs else "-")
            t_hit = np.arange(len(xyz)) * cfg.dt
            o, _ = obstacle_state(scn, t_hit)
            d = np.linalg.norm(xyz[:, :2] - o[:, :2], axis=1)
            i = int(np.argmin(d))
            ax.add_patch(plt.Circle(o[i, :2], cfg.obstacle_radius, color=_COLORS[k], alpha=0.15))
        ax.plot(*cfg.start[:2], "o", color="tab:green")
        ax.plot(*cfg.goal[:2], "*", color="black", ms=10)
        ax.set_aspect("equal")
        ax.set_title(f"test obstacle, policy after {stage}" if stage != "final" else "test obstacle, final policy",
                     fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=6, loc="lower left")
    fig.suptitle("UAV flights on the paper's test obstacle (shaded: the obstacle at closest approach)", fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)
    return True


# ----------------------------------------------------------------------------------------------- the studies
def build_study(rows_fn: Any, *, seeds_full: int, seeds_quick: int = 1, extra: Any = None,
                rows_outermost: int = 0) -> Any:
    """A ``Study.build`` over a grid of :class:`Row`: seeds outermost (an interrupted study has whole seeds done),
    or rows outermost (the grid's first rows get all their seeds first: the headline comparison before the rest).

    Parameters
    ----------
    rows_fn : callable
        ``rows_fn(quick) -> list of Row``.
    seeds_full, seeds_quick : int
        Default seed counts of the presets.
    extra : callable, optional
        ``extra(quick, seeds, start) -> list of RunSpec`` (reference rows first, ablations last).
    rows_outermost : int, default 0
        Loop order: 0 puts seeds outermost for the whole grid; k > 0 runs the first k rows seeds outermost (the
        headline block: every seed of it comparable as soon as it is done), then the other rows rows outermost.

    Returns
    -------
    callable
        ``build(quick, seeds, first_seed) -> list of RunSpec``.
    """

    def build(quick: bool, seeds: int | None, first_seed: int | None = None) -> list[RunSpec]:
        start = REPORT_SEED_MIN if first_seed is None else int(first_seed)
        n = int(seeds or (seeds_quick if quick else seeds_full))
        seeds_ = range(start, start + n)
        rows = rows_fn(quick)
        k = rows_outermost or len(rows)
        pairs = [(r, s) for s in seeds_ for r in rows[:k]] + [(r, s) for r in rows[k:] for s in seeds_]
        specs = [_spec(row, seed, quick) for row, seed in pairs]
        if extra is not None:
            more = extra(quick, n, start)
            refs = [s for s in more if s.kind == "uav-reference"]
            specs = refs + specs + [s for s in more if s.kind != "uav-reference"]
        return specs

    return build


def _spec(row: Row, seed: int, quick: bool) -> RunSpec:
    opts = row.options(seed, quick)
    if row.env == UAV:
        return RunSpec("uav-flights", {"train": opts, "scenarios": 2 if quick else 20,
                                       "snapshots": [3] if quick else list(UAV_SNAPSHOTS)}, {"method": row.label})
    return RunSpec("train", opts, {"method": row.label})


UAV_ABLATION_SEEDS = 5
"""Seeds of the UAV ablation rows (the cheap fixes tried; the headline rows use the preset's seed count)."""


def _uav_extra(quick: bool, seeds: int, start: int) -> list[RunSpec]:
    refs = [RunSpec("uav-reference", {"controller": "constant", "action": BEST_CONSTANT_ACTION,
                                      "scenarios": 2 if quick else 20}),
            RunSpec("uav-reference", {"controller": "keepout-mpc", "scenarios": 2 if quick else 20})]
    if quick:
        return refs
    abl = [_spec(row, seed, False) for seed in range(start, start + min(seeds, UAV_ABLATION_SEEDS))
           for row in _uav_ablation_rows()]
    return refs + abl


def _all_rows(rows_fn: Any, *more: Any) -> Any:
    def rows(quick: bool) -> list[Row]:
        out = list(rows_fn(quick))
        for m in more:
            out += list(m()) if not quick else []
        return out

    return rows


_CP = register_study(Study(
    name="paper-cartpole",
    description="Fig. 4b-c: DQN vs DQN-MPC N=2,3 (P/R and PR models, the paper's half buffer and equal, paper "
                "preset on CartPole-v0 and tuned on CartPole-v1, the as-coded row): returns, model loss, gate.",
    build=build_study(_cartpole_rows, seeds_full=5),
    x_axis="step",
    baselines=_study_baselines(_cartpole_rows),
    report=deep_report(_cartpole_rows(False), "paper-cartpole", "step"),
    cpu_hours="4.51 h, the sum of the 100 runs' wall times (two at a time on the shared 2-core machine, one torch "
              "thread each; 30 of them are sample-efficiency's runs, timed there): 20 runs a seed, 10 of the paper "
              "preset (CartPole-v0, 500 episodes, 2.91 h, 78-342 s each) and 10 tuned (CartPole-v1, 50k steps, 1.60 h, "
              "56-166 s each)",
))

_PD = register_study(Study(
    name="paper-pendulum",
    description="Fig. 4d-e: DDPG vs DDPG-MPC N=2,3 (P/R and PR models, the paper's half buffer and equal, paper and "
                "tuned presets on Pendulum-v1, the as-coded row): returns, model loss, gate.",
    build=build_study(_pendulum_rows, seeds_full=5),
    x_axis="step",
    baselines=_study_baselines(_pendulum_rows),
    report=deep_report(_pendulum_rows(False), "paper-pendulum", "step"),
    cpu_hours="8.20 h, the sum of the 100 runs' wall times (two at a time on the shared 2-core machine, one torch "
              "thread each; 30 of them are sample-efficiency's runs, timed there, 6 of those recomputed on "
              "2026-12-22): 20 runs a seed, 10 of the paper preset (200 episodes = 40k steps, 80-180 s each) and 10 "
              "tuned (20k steps, 200-500 s each)",
))

_HO = register_study(Study(
    name="paper-humanoid",
    description="Fig. 4f-g: DDPG vs DDPG-MPC N=3 on Humanoid-v5 (a tenth of the buffer and equal, P/R and PR, the "
                "as-coded row); 1M steps x 5 seeds: a cluster job (--backend ray).",
    build=build_study(_humanoid_rows, seeds_full=5),
    x_axis="step",
    baselines=_study_baselines(_humanoid_rows),
    report=deep_report(_humanoid_rows(False), "paper-humanoid", "step"),
    cpu_hours="not run here; about 120 CPU h estimated from paper-humanoid-2core's measured cost per update (9 ms "
              "DDPG, 15 ms DDPG-MPC N=3): 6 rows x 5 seeds = 30 runs of 1M env steps with one update per step; run it "
              "with --backend ray on a cluster",
))

_H2 = register_study(Study(
    name="paper-humanoid-2core",
    description="Fig. 4f-g cut to a 2-core machine: DDPG vs DDPG-MPC N=3 P/R (the paper's tenth buffer; and with "
                "its gate opened, eps_m=0.5) on Humanoid-v5, paper preset, 50k steps x 3 seeds (5% of "
                "paper-humanoid's steps).",
    build=build_study(_humanoid_2core_rows, seeds_full=HUMANOID_2CORE["seeds"]),
    x_axis="step",
    baselines=_study_baselines(_humanoid_2core_rows),
    report=deep_report(_humanoid_2core_rows(False), "paper-humanoid-2core", "step"),
    cpu_hours="see the Compute section below (the sum of the runs' wall times)",
))

_UAV_ROWS = _all_rows(_uav_rows, _uav_ablation_rows)
_UV = register_study(Study(
    name="paper-uav",
    description="Fig. 6: DDPG vs DDPG-MPC N=2 on mpc_bridge/UAVObstacle-v0 (a tenth of the buffer and equal, PR and "
                "P/R, as-coded, heading_in_obs, the fixes as ablations), the best constant action and keep-out MPC.",
    build=build_study(_uav_rows, seeds_full=5, extra=_uav_extra, rows_outermost=3),
    x_axis="step",
    baselines=_study_baselines(_UAV_ROWS),
    report=deep_report(_UAV_ROWS(False), "paper-uav", "step"),
    cpu_hours="see the CPU time line below (sum of the runs' wall times on one worker)",
))

PAPER_STUDIES = ("paper-cartpole", "paper-pendulum", "paper-humanoid", "paper-humanoid-2core", "paper-uav")
"""The studies this module registers."""



# --------------------------------------------------------------------------------------- the gate, per output
def model_error_by_output(run_dir: str | Path, *, episodes: int = 40, noise: float = 0.3, seed: int = 7
                          ) -> dict[str, Any]:
    """Held-out normalised squared error of a trained UAV model, per output (what the gate averages).

    Fresh transitions come from the run's greedy policy with Gaussian action noise on training resets
    ``1000 + i``; each output's squared error is divided by the model's own output variance, so the mean over
    the outputs is the gate's measure (:meth:`learned_mpc.models.DynamicsModel.validation_error`).

    Parameters
    ----------
    run_dir : str or path-like
        A finished ``ddpg-mpc`` run folder on the UAV (``agent.pt`` and ``config.json``).
    episodes : int, default 40
        Episodes of fresh transitions.
    noise : float, default 0.3
        Standard deviation of the action noise (actions in [-1, 1]).
    seed : int, default 7
        Seed of the noise.

    Returns
    -------
    dict
        ``per_output`` (list: the state changes in observation order, then the reward), ``mean``,
        ``transitions``.
    """
    import torch

    from learned_mpc.training import load_agent, make_env

    check_positive("episodes", episodes, integer=True)
    check_positive("noise", noise, strict=False)
    run_dir = Path(run_dir)
    agent = load_agent(run_dir)
    if agent.model is None:
        raise ValueError(f"run_dir {run_dir} holds a baseline (no learned model); give a ddpg-mpc run")
    env = make_env(UAV, read_json(run_dir / "config.json")["run"].get("env_kwargs"))
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {"obs": [], "actions": [], "rewards": [], "next_obs": []}
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=1000 + i)
            done = False
            while not done:
                a = np.clip(agent.act(obs) + rng.normal(0.0, noise, 3), -1.0, 1.0)
                nxt, r, term, trunc, _ = env.step(a)
                for k, v in zip(cols, (obs, a, r, nxt)):
                    cols[k].append(v)
                obs, done = nxt, term or trunc
    finally:
        env.close()
    batch = {k: torch.as_tensor(np.array(v), dtype=torch.float32) for k, v in cols.items()}
    with torch.no_grad():
        e = agent.model.normalized_errors(batch).square().mean(0).numpy()
    return {"per_output": [float(x) for x in e], "mean": float(e.mean()), "transitions": len(cols["obs"])}
