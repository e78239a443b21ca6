"""What a study is made of: runs (:class:`RunSpec`) and the named grid that reports them (:class:`Study`).

A leaf module (it imports nothing else of ``studies``), so that the runner, the run store, the report and
every study module can all import it without importing one another.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["RunSpec", "Study", "STUDIES", "register_study", "REPORT_SEED_MIN", "check_jsonable", "dqn_exploration"]

REPORT_SEED_MIN = 100
"""Seeds below this are for development and tuning: never in a results table (SPEC section 8)."""


def dqn_exploration(steps: int) -> dict[str, int]:
    """The tuned DQN's exploration schedule for a budget of ``steps`` env steps, as train overrides.

    RL Zoo's CartPole DQN explores over 16% of the run, counted from ``learning_starts`` (1000 steps): every
    study that trains the tuned DQN (or DQN-MPC) at a full budget uses this one rule, so their runs share
    identities in the run store.

    Parameters
    ----------
    steps : int
        The run's budget in env steps.

    Returns
    -------
    dict
        ``{"eps_decay_steps": max(0, int(0.16 * steps) - 1000)}``.
    """
    return {"eps_decay_steps": max(0, int(0.16 * steps) - 1000)}


def check_jsonable(name: str, value: Any) -> None:
    """Raise ``ValueError`` unless ``value`` survives a JSON round trip unchanged (finite numbers only).

    Parameters
    ----------
    name : str
        Argument name for the message.
    value : object
        The value to check.
    """
    try:
        text = json.dumps(value, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be JSON-able (dicts, lists, str, finite numbers, bool, None): {exc}") from None
    if json.loads(text) != value:
        raise ValueError(f"{name} must survive a JSON round trip unchanged (use lists, not tuples; str keys)")


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: a registered job kind and its JSON-able options.

    The run's identity is a hash of ``kind`` and the canonical ``options`` (see :mod:`studies.store`); the tag
    columns of the results (``env``, ``horizon``, ``seed``, ...) are read from the options by the job kind, so
    ``tags`` holds only what the options cannot say (typically the ``method`` label of the row).
    """

    kind: str
    """A job kind registered with :func:`studies.jobs.register_job`, e.g. ``"train"``."""
    options: Mapping[str, Any]
    """The job's options, JSON-able (for ``"train"``: :class:`learned_mpc.options.TrainOptions` fields)."""
    tags: Mapping[str, Any] = field(default_factory=dict)
    """Extra tag columns for the results, e.g. ``{"method": "dyna-mpc N=2"}``; never one the options give."""

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or not self.kind:
            raise ValueError(f"kind must be a non-empty str naming a registered job kind, got {self.kind!r}")
        if not isinstance(self.options, Mapping):
            raise ValueError(f"options must be a mapping of JSON-able values, got {type(self.options).__name__}")
        if not isinstance(self.tags, Mapping):
            raise ValueError(f"tags must be a mapping, got {type(self.tags).__name__}")
        object.__setattr__(self, "options", dict(self.options))
        object.__setattr__(self, "tags", dict(self.tags))
        check_jsonable("options", self.options)
        check_jsonable("tags", self.tags)


@dataclass(frozen=True)
class Study:
    """A named grid of runs and how to report it."""

    name: str
    """CLI name, e.g. ``"paper-cliffwalking"``."""
    description: str
    """One line shown by ``mpc-bridge study --list`` / ``--help`` and at the top of ``summary.md``."""
    build: Callable[[bool, int | None, int | None], Sequence[RunSpec]]
    """``build(quick, seeds, first_seed)`` returns the runs (``None``: the preset's seed count / first seed)."""
    x_axis: str = "step"
    """Axis the thresholds and curves are counted on: ``"step"`` (env steps) or ``"episode"``."""
    baselines: Mapping[str, str] = field(default_factory=dict)
    """``method -> baseline method`` (same env and buffer tags first): the report's ratio and P(improvement)."""
    report: Callable[[list[dict[str, Any]], list[dict[str, Any]], Path], str | None] | None = None
    """Optional extra reporting, ``report(rows, runs, folder)``: ``rows`` of ``results.csv``, ``runs`` one dict per
    run (its tags, ``status``, ``folder`` and per-run metrics ``first_hold``, ``first_reach``, ``auc``, ``final``
    for the done ones), writing into the study folder; a returned markdown text is appended to ``summary.md``."""
    cpu_hours: str = ""
    """The full preset's cost, stated in ``summary.md`` (SPEC section 8), e.g. ``"about 0.3 CPU h"``."""

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ValueError(f"name must be letters, digits, '-' or '_', got {self.name!r}")
        if not self.description or "\n" in self.description.strip():
            raise ValueError(f"description of study {self.name!r} must be one non-empty line")
        if self.x_axis not in ("step", "episode"):
            raise ValueError(f"x_axis must be one of ['step', 'episode'], got {self.x_axis!r}")
        if not callable(self.build):
            raise ValueError("build must be callable as build(quick, seeds, first_seed)")


STUDIES: dict[str, Study] = {}
"""The registered studies by name (``studies.catalog`` registers the built-in ones on import)."""


def register_study(study: Study) -> Study:
    """Add ``study`` to :data:`STUDIES` (a later registration of the same name replaces it).

    Parameters
    ----------
    study : Study
        The study.

    Returns
    -------
    Study
        ``study``, so that a module can write ``STUDY = register_study(Study(...))``.
    """
    if not isinstance(study, Study):
        raise ValueError(f"study must be a Study, got {type(study).__name__}")
    STUDIES[study.name] = study
    return study
