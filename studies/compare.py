"""``mpc-bridge compare --env ID``: the classical-vs-learned grid (SPEC 8, study 6) on any plant with a declaration
(SPEC 12), through the runner and run store.

The env is a registered id with a :class:`mpc_bridge.plant.Plant` (a built-in, one from
:func:`mpc_bridge.envs.from_control`, or a hand-written env whose ``EnvSpec`` declares one), or ``module:Id``
(importing ``module`` registers it). The grid: every true-model and identified controller the declaration supports
(:func:`studies.plant_controllers.methods`; the rest are listed with the reason in ``summary.md``), DQN or DDPG, its
MPC variant (N = 2) and ``LearnedMPC`` at each budget, at the nominal setting and at each ``--mismatch NAME=FACTOR``
and ``--noise SIGMA`` setting, and each learned controller again behind the plant's safety filter ("+ safety filter"
rows: the same stored agent wrapped by ``SafetyFilter.from_plant(plant).wrap``, or by the filter the declaration
names in ``Plant.safety_monitor``, no retraining; left out with the reason where the declaration cannot support the
filter). The runs are the jobs of ``classical-vs-learned``, so a
compare on a built-in env shares its runs with that study, and a stopped compare resumes where it stopped.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mpc_bridge.checks import check_positive
from mpc_bridge.envs import env_spec
from studies import classical_vs_learned as cvl
from studies.spec import Study, register_study

__all__ = ["compare", "compare_study", "parse_mismatch", "DEFAULT_BUDGETS", "QUICK_BUDGETS"]

DEFAULT_BUDGETS = (1000, 5000, 20_000)
"""Sample budgets of the learners and identifiers (classical-vs-learned's)."""
QUICK_BUDGETS = (300, 600)
"""Budgets of ``--quick`` (the quick networks; the identifiers at the larger one)."""


def parse_mismatch(text: str) -> tuple[str, float]:
    """``"NAME=FACTOR"`` to ``(name, factor)``.

    Parameters
    ----------
    text : str
        E.g. ``"l=1.5"``.

    Returns
    -------
    tuple
    """
    name, sep, raw = str(text).partition("=")
    try:
        factor = float(raw)
    except ValueError:
        factor = float("nan")
    if not sep or not name.strip() or not factor > 0:
        raise ValueError(f"--mismatch expects NAME=FACTOR with a positive FACTOR (e.g. l=1.5), got {text!r}")
    return name.strip(), factor


def _slug(env_id: str) -> str:
    base = env_id.split(":")[-1]
    return "".join(c if c.isalnum() else "-" for c in base).strip("-").lower()


def _settings(env_id: str, mismatch: Sequence[tuple[str, float] | str], noise: Sequence[float]) -> tuple[Any, ...]:
    spec = env_spec(env_id)
    plant = spec.get_plant()
    out = [cvl.Setting("nominal")]
    for item in mismatch:
        name, factor = parse_mismatch(item) if isinstance(item, str) else (str(item[0]), float(item[1]))
        if name not in spec.scale_factors:
            raise ValueError(f"unknown --mismatch parameter {name!r} of {env_id}; declared: "
                             f"{', '.join(spec.scale_factors) or 'none (the plant declares no parameters)'}")
        check_positive(f"--mismatch {name}", factor)
        out.append(cvl.Setting(f"{name} x{factor:g}", {name: factor}))
    for sigma in noise:
        sigma = float(check_positive("--noise", sigma))
        if plant is None or not plant.noise_index:
            raise ValueError(f"--noise needs the plant of {env_id} to declare noise_index (the states it perturbs)")
        out.append(cvl.Setting(f"noise {sigma:g}", noise=sigma))
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        raise ValueError(f"settings repeat: {names}")
    return tuple(out)


def _check_visible(env_id: str, workers: int, backend: str) -> None:
    """An env registered only in this process (no ``module:`` prefix, no importable entry point) cannot be made by
    spawned workers or Ray: one line with the way out."""
    if workers <= 1 and backend == "local":
        return
    import gymnasium as gym

    entry = gym.registry[env_id.split(":")[-1]].entry_point if env_id.split(":")[-1] in gym.registry else None
    if ":" not in env_id and not isinstance(entry, str) and env_spec(env_id).family == "generic":
        raise ValueError(f"env {env_id!r} was registered in this process only; worker processes cannot make it. "
                         "Register it on import of a module and pass --env module:Id, or run with --workers 1")


def compare_study(env_id: str, *, budgets: Sequence[int] | None = None,
                  mismatch: Sequence[tuple[str, float] | str] = (), noise: Sequence[float] = (),
                  quick: bool = False, episodes: int | None = None, seeds: int | None = None) -> Study:
    """Register (and return) the study ``compare-<env>`` (its quick report goes to ``compare-<env>-quick``).

    Parameters
    ----------
    env_id : str
        An env with a plant declaration.
    budgets : sequence of int, optional
        Sample budgets (default :data:`DEFAULT_BUDGETS`, quick :data:`QUICK_BUDGETS`).
    mismatch : sequence, optional
        ``"NAME=FACTOR"`` strings or ``(name, factor)`` pairs: one setting each (learners at the largest budget).
    noise : sequence of float, optional
        Process-noise stds: one setting each.
    quick : bool, default False
        Quick networks, 2 episodes, one seed, a 2-iteration planner.
    episodes : int, optional
        Evaluation episodes per run (default 10, quick 2).
    seeds : int, optional
        Seeds (default 3, quick 1).

    Returns
    -------
    Study
    """
    env_spec(env_id)  # an unknown id: one line listing the registered ones (no plant: the learners only)
    budgets = tuple(int(check_positive("budget", b, integer=True)) for b in (budgets or (
        QUICK_BUDGETS if quick else DEFAULT_BUDGETS)))
    settings = _settings(env_id, mismatch, noise)
    preset: dict[str, Any] = {
        "envs": (env_id,), "seeds": int(seeds or (1 if quick else 3)), "budgets": budgets,
        "episodes": int(episodes or (2 if quick else 10)), "settings": {env_id: settings},
        "mismatch_budgets": (max(budgets),), "quick": quick}
    if quick:
        preset.update(id_budgets=(max(budgets),), planner={"iterations": 2, "grad_steps": 0})
    name = f"compare-{_slug(env_id)}"  # the runner writes a quick report to compare-<env>-quick
    left = cvl.left_out_controllers(env_id)  # with the "+ safety filter" rows' reason where the filter cannot run
    argv = " ".join([f"--env {env_id}", "--budgets " + " ".join(map(str, budgets)),
                     *(f"--mismatch {s.name.split(' x')[0]}={list(s.factors.values())[0]:g}"
                       for s in settings if s.factors),
                     *(f"--noise {s.noise:g}" for s in settings if s.noise)])
    command = f"mpc-bridge compare {argv} --workers 1 --out OUT"

    def build(q: bool, n_seeds: int | None, first_seed: int | None) -> list[Any]:
        return cvl.grid(preset, n_seeds, first_seed)

    def report(rows: list[dict[str, Any]], runs: list[dict[str, Any]], folder: Path) -> str:
        return cvl.report(rows, runs, folder, name=name, command=command,
                          cost="its cost is the sum of the runs' wall_time_s in results.csv's runs",
                          left_out={env_id: left})

    return register_study(Study(
        name=name,
        description=f"Classical MPC against MPC-RL on {env_id}: true-model, identified and learned controllers at "
                    "equal samples and under the stated mismatch.",
        build=build, x_axis="step", report=report,
        cpu_hours="see the runs' wall_time_s (compare grids are the user's)"))


def compare(env_id: str, *, out: str | os.PathLike, budgets: Sequence[int] | None = None,
            mismatch: Sequence[tuple[str, float] | str] = (), noise: Sequence[float] = (), seeds: int | None = None,
            first_seed: int | None = None, quick: bool = False, episodes: int | None = None,
            workers: int | None = None, backend: str = "local", address: str | None = None,
            log: Callable[[str], None] = print) -> Path:
    """Run (or resume) the comparison on ``env_id`` and write its report; returns the report folder.

    Parameters
    ----------
    env_id : str
        An env with a plant declaration (``module:Id`` imports ``module``).
    out : path-like
        Output root: the report in ``out/compare-<env>``, the runs in the store ``out/runs``.
    budgets, mismatch, noise, quick, episodes, seeds
        See :func:`compare_study`.
    first_seed : int, optional
        First seed (default 100).
    workers : int, optional
        Runs at a time (default: the number of CPUs; 1 runs in this process).
    backend : {"local", "ray"}
        Where runs execute.
    address : str, optional
        Ray cluster address.
    log : callable, default print
        Progress lines; the last one says where the report is.

    Returns
    -------
    pathlib.Path
        The report folder (``summary.md``, ``results.csv``, ``answer.md``, the figures).
    """
    from studies.runner import run_study

    study = compare_study(env_id, budgets=budgets, mismatch=mismatch, noise=noise, quick=quick, episodes=episodes,
                          seeds=seeds)
    n_workers = workers or os.cpu_count() or 1
    _check_visible(env_id, n_workers, backend)
    # the runner's last line says where the report is ("report written to ..."), failed runs or not
    return run_study(study.name, out=out, quick=quick, seeds=seeds, first_seed=first_seed, workers=n_workers,
                     backend=backend, address=address, log=log)
