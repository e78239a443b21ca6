"""Job kinds: what a run of the runner can be.

A job kind is a function ``run(options, folder) -> summary`` of JSON-able options that writes its outputs into
``folder`` (an ``eval.csv`` with ``step, episode, eval_return_mean, eval_return_std`` for anything a study
tabulates), plus how to make its options canonical (defaults filled in, validated) and which tag columns the
options give. The run store (:mod:`studies.store`) keys a run by the hash of its kind and canonical options.

Built-in kinds:

- ``"train"``: :func:`learned_mpc.run.train` on :class:`learned_mpc.run.TrainOptions` fields (``out``, ``progress``
  and ``resume`` are set by the runner and are no part of the identity);
- ``"evaluate-controller"``: a classical controller of :mod:`studies.baselines`, by name (:data:`CONTROLLERS`),
  run through :func:`mpc_bridge.evaluation.evaluate` on an env: ``{"controller", "env_id", "episodes", "seed"}``;
- ``"train-sb3"`` (when stable-baselines3 is installed): a Stable-Baselines3 peer (``dqn``, ``ddpg``, ``td3``)
  evaluated by the same harness every ``eval_every`` steps.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpc_bridge.checks import check_choice, check_positive
from mpc_bridge.io import write_csv
from studies.spec import RunSpec, check_jsonable

__all__ = ["JobKind", "JOBS", "PRESENTATION_FIELDS", "register_job", "job_kind", "CONTROLLERS", "EVAL_COLUMNS"]

PRESENTATION_FIELDS = ("progress", "resume", "out")
"""Option fields that change how a run is shown or where it lives, never what it computes: not in its identity."""

EVAL_COLUMNS = ("step", "episode", "eval_return_mean", "eval_return_std")
"""Columns of the ``eval.csv`` every tabulated job writes."""


def _jsonable(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


@dataclass(frozen=True)
class JobKind:
    """A registered job kind."""

    name: str
    """The kind, e.g. ``"train"``."""
    run: Callable[[dict[str, Any], Path], Mapping[str, Any] | None]
    """``run(options, folder)``: does the work, writes into ``folder``, returns the summary (or None)."""
    normalise: Callable[[Mapping[str, Any]], dict[str, Any]]
    """Canonical options: defaults filled in, validated (``ValueError``), presentation fields dropped."""
    tags: Callable[[dict[str, Any]], dict[str, Any]]
    """Tag columns the canonical options give (``env``, ``method``, ``horizon``, ``model``, ``buffer_size``,
    ``seed``)."""
    version: int = 1
    """Results version of the kind's code: bump it when a code change changes what a run with the same options
    produces, so stored runs of the old code are never taken for the new ones (it enters the identity)."""
    needs: Callable[[dict[str, Any]], list[tuple[RunSpec, tuple[str, ...]]]] | None = None
    """``needs(canonical options) -> [(spec, outputs), ...]``: the runs this one reads, each with the files of it
    that it opens. The runner starts a run only once each of them is done, and first recomputes a done one's
    files that are missing (weights that are never committed: :meth:`studies.store.RunStore.restore_output`).
    ``None``: the run reads no other run."""

    def required(self, options: dict[str, Any]) -> list[tuple[RunSpec, tuple[str, ...]]]:
        """The runs (and their files) a run of this kind with canonical ``options`` needs (see :attr:`needs`).

        Parameters
        ----------
        options : dict
            Canonical options of the run.

        Returns
        -------
        list of (RunSpec, tuple of str)
            Empty when the kind declares no needs.
        """
        if self.needs is None:
            return []
        out = []
        for item in self.needs(options):
            spec, outputs = item
            if not isinstance(spec, RunSpec):
                raise ValueError(f"needs of job kind {self.name!r} must give (RunSpec, outputs) pairs, got "
                                 f"{type(spec).__name__}")
            out.append((spec, tuple(str(o) for o in outputs)))
        return out


JOBS: dict[str, JobKind] = {}


def _identity_options(options: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in dict(options).items() if k not in PRESENTATION_FIELDS}


def _default_tags(options: dict[str, Any]) -> dict[str, Any]:
    return {k: options[k] for k in ("env", "seed") if k in options}


def register_job(
    kind: str,
    fn: Callable[[dict[str, Any], Path], Mapping[str, Any] | None],
    *,
    normalise: Callable[[Mapping[str, Any]], dict[str, Any]] | None = None,
    tags: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
    version: int = 1,
    needs: Callable[[dict[str, Any]], list[tuple[RunSpec, tuple[str, ...]]]] | None = None,
) -> JobKind:
    """Register a job kind (a later registration of the same kind replaces it).

    Parameters
    ----------
    kind : str
        Name of the kind (letters, digits, ``-``), used in the run folder's name.
    fn : callable
        ``fn(options, folder) -> summary or None``; module-level (picklable) so that pool and Ray workers can
        run it. It writes its outputs into ``folder``; the runner writes ``summary.json`` (the done marker)
        from its return value unless ``fn`` wrote it itself.
    normalise : callable, optional
        ``normalise(options) -> dict``: the canonical options (raise ``ValueError`` on bad input). Default: the
        options as given, minus :data:`PRESENTATION_FIELDS`.
    tags : callable, optional
        ``tags(canonical options) -> dict`` of tag columns. Default: ``env`` and ``seed`` if present.
    version : int, default 1
        Results version of ``fn``'s code (see :attr:`JobKind.version`); part of every run's identity.
    needs : callable, optional
        ``needs(canonical options) -> [(RunSpec, outputs), ...]``: the other runs a run reads and the files of
        each it opens (see :attr:`JobKind.needs`); the runner orders runs by it. Not part of the identity.

    Returns
    -------
    JobKind
        The registered kind.
    """
    if not isinstance(kind, str) or not kind or not all(c.isalnum() or c == "-" for c in kind):
        raise ValueError(f"kind must be letters, digits or '-', got {kind!r}")
    if not callable(fn):
        raise ValueError(f"fn of job kind {kind!r} must be callable as fn(options, folder)")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"version of job kind {kind!r} must be an integer >= 1, got {version!r}")
    if needs is not None and not callable(needs):
        raise ValueError(f"needs of job kind {kind!r} must be callable as needs(options) -> [(RunSpec, outputs)]")
    job = JobKind(kind, fn, normalise or _identity_options, tags or _default_tags, version, needs)
    JOBS[kind] = job
    return job


def job_kind(kind: str) -> JobKind:
    """The registered job kind ``kind``.

    Parameters
    ----------
    kind : str
        The kind's name.

    Returns
    -------
    JobKind
        The kind; an unknown name raises ``ValueError`` listing the registered kinds.
    """
    if kind not in JOBS:
        raise ValueError(f"kind must be a registered job kind, one of {sorted(JOBS)}, got {kind!r} "
                         "(register one with studies.jobs.register_job)")
    return JOBS[kind]


def canonical_options(kind: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The canonical, JSON-able options of a run of ``kind`` (what its identity hashes).

    Parameters
    ----------
    kind : str
        A registered job kind.
    options : mapping
        The options as a study gives them.

    Returns
    -------
    dict
        Defaults filled in, presentation fields dropped.
    """
    opts = _jsonable(job_kind(kind).normalise(options))
    opts = {k: v for k, v in opts.items() if k not in PRESENTATION_FIELDS}
    check_jsonable(f"options of job kind {kind!r}", opts)
    return opts


def _check_fields(kind: str, options: Mapping[str, Any], allowed: set[str], required: set[str] = frozenset()) -> None:
    unknown = sorted(set(options) - allowed - set(PRESENTATION_FIELDS))
    if unknown:
        raise ValueError(f"options of job kind {kind!r} have unknown field(s) {unknown}; valid: {sorted(allowed)}")
    missing = sorted(required - set(options))
    if missing:
        raise ValueError(f"options of job kind {kind!r} miss required field(s) {missing}")


# --------------------------------------------------------------------------------------------------- train
def _train_fields() -> tuple[set[str], set[str]]:
    from learned_mpc.run import TrainOptions

    fields = dataclasses.fields(TrainOptions)
    allowed = {f.name for f in fields if f.name not in PRESENTATION_FIELDS}
    required = {f.name for f in fields if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                and f.name not in PRESENTATION_FIELDS}
    return allowed, required


def _train_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    from learned_mpc.run import TrainOptions

    allowed, required = _train_fields()
    _check_fields("train", options, allowed, required)
    opts = TrainOptions(**{**_identity_options(options), "out": "."})
    return {name: getattr(opts, name) for name in sorted(allowed)}


def _train_tags(options: dict[str, Any]) -> dict[str, Any]:
    from learned_mpc.run import TABULAR_ALGOS

    algo = options["algo"]
    if algo in TABULAR_ALGOS:
        model = "tabular" if algo.startswith("dyna") else ""
    else:
        model = options["model"] if algo.endswith("-mpc") else ""
    horizon = options.get("horizon")
    buffer = options.get("buffer_size")
    return {"env": options["env_id"], "method": algo, "horizon": "" if horizon is None else horizon,
            "model": model, "buffer_size": "" if buffer is None else buffer, "seed": options["seed"]}


def _run_train(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The ``"train"`` job: :func:`learned_mpc.run.train` with ``out=folder`` (resumes its checkpoint)."""
    import torch

    from learned_mpc.run import TrainOptions, train

    torch.set_num_threads(1)
    return train(TrainOptions(**options, out=Path(folder), progress=False, resume=True))


# --------------------------------------------------------------------------------------- evaluate-controller
def _cartpole(env_id: str) -> tuple[Any, dict[str, Any]]:
    from studies.baselines.cartpole import balanced_full_episode, make_cartpole_mpc

    return make_cartpole_mpc(env_id=env_id), {"success_fn": balanced_full_episode}


def _pendulum(method: str) -> Callable[[str], tuple[Any, dict[str, Any]]]:
    def build(env_id: str) -> tuple[Any, dict[str, Any]]:
        from studies.baselines import pendulum as p

        if method == "linear-upright":
            return p.make_upright_mpc(horizon=20), {"options": p.near_upright_options(), "success_fn": p.upright_at_end}
        ctrl = p.make_swingup_slmpc() if method == "slmpc-swingup" else p.make_swingup_nmpc()
        return ctrl, {"success_fn": p.upright_at_end}

    return build


CONTROLLERS: dict[str, dict[str, Callable[[str], tuple[Any, dict[str, Any]]]]] = {
    "linear-mpc": {"CartPole-v1": _cartpole, "mpc_bridge/CartPoleContinuous-v0": _cartpole},
    "linear-mpc-upright": {"Pendulum-v1": _pendulum("linear-upright")},
    "slmpc-swingup": {"Pendulum-v1": _pendulum("slmpc-swingup")},
    "nmpc-swingup": {"Pendulum-v1": _pendulum("nmpc-swingup")},
}
"""Controller name -> env id -> ``build(env_id) -> (controller, evaluate keyword arguments)``; the controllers
are those of :mod:`studies.baselines` on the true model (``linear-mpc-upright`` starts near upright)."""


def _controller_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    _check_fields("evaluate-controller", options, {"controller", "env_id", "episodes", "seed"},
                  {"controller", "env_id"})
    name = check_choice("controller", options["controller"], sorted(CONTROLLERS))
    env_id = check_choice(f"env_id of controller {name!r}", options["env_id"], sorted(CONTROLLERS[name]))
    episodes = check_positive("episodes", options.get("episodes", 10), integer=True)
    seed = check_positive("seed", options.get("seed", 0), strict=False, integer=True)
    return {"controller": name, "env_id": env_id, "episodes": int(episodes), "seed": int(seed)}


def _controller_tags(options: dict[str, Any]) -> dict[str, Any]:
    return {"env": options["env_id"], "method": options["controller"], "horizon": "", "model": "true model",
            "buffer_size": "", "seed": options["seed"]}


def _run_controller(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The ``"evaluate-controller"`` job: ``episodes.csv`` (one row per episode) and a one-point ``eval.csv``."""
    import torch

    from mpc_bridge.evaluation import evaluate

    torch.set_num_threads(1)
    ctrl, kwargs = CONTROLLERS[options["controller"]][options["env_id"]](options["env_id"])
    res = evaluate(ctrl, options["env_id"], episodes=options["episodes"], seed=options["seed"],
                   label=options["controller"], **kwargs)
    folder = Path(folder)
    write_csv(folder / "episodes.csv", res.to_rows())
    s = res.summary()
    write_csv(folder / "eval.csv", [{"step": 0, "episode": 0, "eval_return_mean": s["return_mean"],
                                     "eval_return_std": s["return_std"]}], EVAL_COLUMNS)
    return s


# ------------------------------------------------------------------------------------------------ train-sb3
SB3_ALGOS = ("dqn", "ddpg", "td3")


def _sb3_normalise(options: Mapping[str, Any]) -> dict[str, Any]:
    _check_fields("train-sb3", options, {"env_id", "algo", "steps", "seed", "eval_every", "eval_episodes"},
                  {"env_id", "algo", "steps", "eval_every"})
    out = {"env_id": str(options["env_id"]), "algo": check_choice("algo", options["algo"], SB3_ALGOS)}
    for name, default in (("steps", None), ("eval_every", None), ("eval_episodes", 10)):
        out[name] = int(check_positive(name, options.get(name, default), integer=True))
    out["seed"] = int(check_positive("seed", options.get("seed", 0), strict=False, integer=True))
    if out["eval_every"] > out["steps"]:
        raise ValueError(f"eval_every ({out['eval_every']}) must be at most steps ({out['steps']})")
    return out


def _sb3_tags(options: dict[str, Any]) -> dict[str, Any]:
    return {"env": options["env_id"], "method": f"SB3 {options['algo'].upper()}", "horizon": "", "model": "",
            "buffer_size": "", "seed": options["seed"]}


class _SB3Controller:
    """A Stable-Baselines3 model's deterministic policy as a :class:`mpc_bridge.controller.Controller`."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def reset(self, seed: int | None = None) -> None:
        """Nothing to forget."""

    def act(self, obs: Any) -> Any:
        """The model's deterministic action."""
        return self.model.predict(obs, deterministic=True)[0]


def _run_sb3(options: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The ``"train-sb3"`` job: SB3 DQN (RL Zoo CartPole settings) or DDPG / TD3 (the Pendulum tuned settings)."""
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import DDPG, DQN, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    from mpc_bridge.evaluation import evaluate

    torch.set_num_threads(1)
    env_id, seed, every, n_eval = options["env_id"], options["seed"], options["eval_every"], options["eval_episodes"]
    eval_env = gym.make(env_id)
    rows: list[dict[str, Any]] = []

    def point(model: Any, step: int, episode: int) -> None:
        r = evaluate(_SB3Controller(model), eval_env, n_eval, seed).returns
        rows.append({"step": step, "episode": episode, "eval_return_mean": float(r.mean()),
                     "eval_return_std": float(r.std())})

    class _Eval(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                point(self.model, self.num_timesteps, int(self.model._episode_num))
            return True

    env = gym.make(env_id)
    if options["algo"] == "dqn":
        model = DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
                    gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                    exploration_fraction=0.16, exploration_final_eps=0.04, policy_kwargs={"net_arch": [256, 256]},
                    seed=seed, device="cpu", verbose=0)
    else:
        n = int(np.prod(env.action_space.shape))
        cls = DDPG if options["algo"] == "ddpg" else TD3
        model = cls("MlpPolicy", env, learning_rate=1e-3, buffer_size=200_000, learning_starts=1000, batch_size=256,
                    tau=0.005, gamma=0.98, train_freq=1, gradient_steps=1,
                    action_noise=NormalActionNoise(np.zeros(n), 0.1 * np.ones(n)),
                    policy_kwargs={"net_arch": [400, 300]}, seed=seed, device="cpu", verbose=0)
    point(model, 0, 0)
    model.learn(options["steps"], callback=_Eval())
    write_csv(Path(folder) / "eval.csv", rows, EVAL_COLUMNS)
    return {"final_eval_return": rows[-1]["eval_return_mean"], "steps": options["steps"], "evals": len(rows)}


register_job("train", _run_train, normalise=_train_normalise, tags=_train_tags)
register_job("evaluate-controller", _run_controller, normalise=_controller_normalise, tags=_controller_tags)
if importlib.util.find_spec("stable_baselines3") is not None:
    register_job("train-sb3", _run_sb3, normalise=_sb3_normalise, tags=_sb3_tags)
