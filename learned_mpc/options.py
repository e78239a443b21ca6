"""What a training run is: :class:`TrainOptions` and the algorithm lists (a leaf module).

Nothing here imports a trainer, so :mod:`learned_mpc.run` (the entry point), the deep loop
(:mod:`learned_mpc.training`), the tabular loop (:mod:`learned_mpc.tabular.training`) and the study runner
all import it without an import cycle.
"""

from __future__ import annotations

import copy
import dataclasses
import numbers
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpc_bridge.checks import check_choice, check_positive

__all__ = ["TrainOptions", "ALGOS", "TABULAR_ALGOS", "DEEP_ALGOS", "PRESENTATION_FIELDS", "NAMED_OPTIONS",
           "check_precision", "FORCE_BF16_ENV"]

TABULAR_ALGOS = ("q-learning", "n-step-td", "dyna-q", "dyna-mpc")
"""The tabular methods (Cliff Walking and other Discrete envs)."""
DEEP_ALGOS = ("dqn", "dqn-mpc", "ddpg", "ddpg-mpc")
"""The deep agents."""
ALGOS = TABULAR_ALGOS + DEEP_ALGOS
"""Every algorithm ``mpc-bridge train --algo`` accepts."""

PRESENTATION_FIELDS = ("out", "progress", "resume")
"""Fields of :class:`TrainOptions` that do not change a run's result (never part of its identity)."""

NAMED_OPTIONS = ("horizon", "model", "buffer_size", "steps", "episodes", "eval_every", "eval_episodes")
"""Options that have their own flag; giving one also in ``overrides`` with another value is an error."""

FORCE_BF16_ENV = "MPC_BRIDGE_FORCE_BF16"
"""Environment variable that, set to ``1``, runs ``precision="bf16-mixed"`` on a CPU without native bf16 anyway
(an environment variable, so that a study's worker processes and Ray tasks see it, and no run's identity changes)."""

_FLAG = {"buffer_size": "--buffer-size", "eval_every": "--eval-every", "eval_episodes": "--eval-episodes"}


@dataclass
class TrainOptions:
    """What a training run is: everything that determines its result, plus where and how to show it.

    Validated on construction: a bad value raises ``ValueError`` with one line naming the field.
    """

    env_id: str
    """Gymnasium id of the environment, e.g. ``"CartPole-v1"`` or ``"mpc_bridge/UAVObstacle-v0"``."""
    algo: str
    """One of :data:`ALGOS`."""
    out: Path
    """Run folder: ``eval.csv``, ``episodes.csv``, ``config.json`` and checkpoints are written here. Stored
    resolved (absolute), so a relative and an absolute spelling of one folder are the same run; never part of
    the run's identity."""
    horizon: int | str | None = None
    """Model horizon N of the multi-step target (equ12) or n of n-step TD; ``None``: the algorithm's default;
    ``"auto"`` (dqn-mpc, ddpg-mpc): chosen during training (:mod:`learned_mpc.proxies`)."""
    model: str = "separate"
    """Learned model kind: ``"separate"`` (P_θ and R_τ, equ17) or ``"joint"`` (PR_ψ, equ71)."""
    buffer_size: int | None = None
    """Replay buffer capacity; ``None``: the preset's."""
    steps: int | None = None
    """Budget in environment steps (exclusive with ``episodes``)."""
    episodes: int | None = None
    """Budget in episodes (exclusive with ``steps``)."""
    seed: int = 0
    """Seed of everything random in the run (>= 0): same seed, same CSVs."""
    preset: str = "tuned"
    """Hyper-parameter preset: ``"paper"`` (the paper's Table 1) or ``"tuned"``."""
    quick: bool = False
    """Use the small ``--quick`` budget and networks (minutes; used by tests)."""
    eval_every: int | None = None
    """Evaluate every this many env steps (deep agents) or episodes (tabular); ``None``: preset's."""
    eval_episodes: int | None = None
    """Deterministic evaluation episodes per evaluation point; ``None``: preset's."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config fields to override, by name (the agent's config dataclass validates them)."""
    progress: bool = True
    """Show a progress bar."""
    resume: bool = True
    """Resume from the folder's checkpoint if there is one (a finished run is not rerun)."""

    def __post_init__(self) -> None:
        if not isinstance(self.env_id, str) or not self.env_id:
            raise ValueError(f"env_id must be a non-empty gymnasium id string, got {self.env_id!r}")
        check_choice("algo", self.algo, ALGOS)
        check_choice("model", self.model, ("separate", "joint"))
        check_choice("preset", self.preset, ("paper", "tuned"))
        if not isinstance(self.out, (str, Path)) or str(self.out) == "":
            raise ValueError(f"out must be a folder path, got {self.out!r}")
        self.out = Path(self.out).expanduser().resolve()
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        self.seed = int(self.seed)
        if self.horizon == "auto" and self.algo not in ("dqn-mpc", "ddpg-mpc"):
            raise ValueError(f"horizon 'auto' needs algo dqn-mpc or ddpg-mpc, got {self.algo!r}; give an integer")
        if self.horizon is not None and self.horizon != "auto":
            check_positive("horizon", self.horizon, integer=True)
        if self.steps is not None and self.episodes is not None:
            raise ValueError("give at most one of steps and episodes")
        for name in ("buffer_size", "steps", "episodes", "eval_every", "eval_episodes"):
            value = getattr(self, name)
            if value is not None:
                check_positive(name, value, integer=True)
        for name in ("quick", "progress", "resume"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not isinstance(self.overrides, dict):
            raise ValueError(f"overrides must be a dict, got {type(self.overrides).__name__}")
        bad = [k for k in self.overrides if not isinstance(k, str)]
        if bad:
            raise ValueError(f"overrides keys must be field names (str), got {bad!r}")
        for name in NAMED_OPTIONS:
            given = getattr(self, name)
            if name in self.overrides and given is not None and self.overrides[name] != given:
                flag = _FLAG.get(name, f"--{name}")
                raise ValueError(f"{name} given twice: {flag} {given} and --set {name}={self.overrides[name]}; "
                                 "give it once")
        budget = [k for k in ("steps", "episodes") if k in self.overrides or getattr(self, k) is not None]
        if len(budget) > 1:
            raise ValueError("give at most one of steps and episodes (as an option or in overrides)")

    def identity(self) -> dict[str, Any]:
        """The fields that determine the run's result (all but :data:`PRESENTATION_FIELDS`), JSON-ready.

        Returns
        -------
        dict
            Field name to value, in declaration order; ``overrides`` is a deep copy.
        """
        return {f.name: copy.deepcopy(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.name not in PRESENTATION_FIELDS}

    def to_dict(self) -> dict[str, Any]:
        """Every field, JSON-ready (``out`` as a string); :meth:`from_dict` inverts it.

        Returns
        -------
        dict
            Field name to value.
        """
        return {**self.identity(), "out": str(self.out), "progress": self.progress, "resume": self.resume}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainOptions:
        """Options from a dict of fields (e.g. read back from JSON).

        Parameters
        ----------
        data : dict
            Field name to value; an unknown name raises ``ValueError`` listing the valid ones.

        Returns
        -------
        TrainOptions
            The validated options.
        """
        if not isinstance(data, dict):
            raise ValueError(f"data must be a dict of TrainOptions fields, got {type(data).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"unknown TrainOptions field(s) {', '.join(unknown)}; valid: {', '.join(names)}")
        return cls(**data)


def check_precision(precision: str, *, flags: frozenset[str] | None = None, force: bool | None = None) -> None:
    """Refuse ``precision="bf16-mixed"`` on a CPU that has no native bf16, unless forced.

    Without AVX512-BF16 / AMX-BF16 (x86) or the ``bf16`` feature (arm64), bf16 autocast is emulated: a DDPG update
    measured 4.96x slower than fp32 on an AVX2-only AMD EPYC (``benchmarks/bf16_ratio.py``; issue 27 reports
    ~9x), where an EPYC with ``avx512_bf16`` ran it ~1.8x faster (issue 27). The capability is read from the CPU's
    flags (:func:`mpc_bridge.machine.native_bf16`), not from ``torch.backends.cpu.get_cpu_capability()``, which
    says ``"AVX512"`` with or without them.

    Parameters
    ----------
    precision : str
        The run's precision (``"fp32"`` always passes).
    flags : frozenset of str, optional
        The CPU flags to judge (default: this machine's, :func:`mpc_bridge.machine.cpu_flags`).
    force : bool, optional
        Run it anyway; default: whether the environment variable :data:`FORCE_BF16_ENV` is set to ``1``.

    Raises
    ------
    ValueError
        One line naming the missing capability and the two ways on.
    """
    if precision != "bf16-mixed":
        return
    from mpc_bridge.machine import BF16_FLAGS, cpu_flags, native_bf16

    flags = cpu_flags() if flags is None else frozenset(flags)
    if native_bf16(flags):
        return
    if force is None:
        force = os.environ.get(FORCE_BF16_ENV, "").strip().lower() in ("1", "true", "yes")
    if force:
        return
    isa = "avx512f" if "avx512f" in flags else "avx2" if "avx2" in flags else "no AVX2"
    raise ValueError(f"precision 'bf16-mixed' refused: this CPU has no native bf16 (none of the flags "
                     f"{', '.join(BF16_FLAGS)}; it has {isa}), where bf16 autocast is emulated and a DDPG update ran "
                     f"5-9x slower than fp32; use precision=fp32, or --force-bf16 ({FORCE_BF16_ENV}=1) to run it "
                     "anyway")
