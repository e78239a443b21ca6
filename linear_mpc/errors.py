"""Typed errors raised by the MPC solvers."""

from __future__ import annotations

__all__ = ["MPCError", "InfeasibleError", "SolverError", "ErrorText"]


class MPCError(RuntimeError):
    """Base class of the errors a solve can raise.

    Parameters
    ----------
    message : str
        Human-readable description.
    status : str, optional
        The solver's own status string (e.g. ``"primal infeasible"``).
    """

    def __init__(self, message: str, status: str | None = None) -> None:
        super().__init__(message)
        self.status = status


class InfeasibleError(MPCError):
    """The MPC problem has no feasible plan.

    Parameters
    ----------
    message : str
        Description, naming the bound that cannot be met where the diagnosis found one.
    status : str, optional
        The solver's status string.
    bound : str, optional
        Name of the offending bound group: ``"x_min"``, ``"x_max"``, ``"lb"`` or ``"ub"`` (polytopic rows),
        ``"y_min"``, ``"y_max"`` (outputs), ``"terminal_lo"``, ``"terminal_hi"`` (terminal rows).
    step : int, optional
        Prediction step ``k`` at which the bound is first violated.
    component : int, optional
        State component (box bounds) or constraint row (polytopic) that is violated.
    violation : float, optional
        The smallest achievable violation of that bound, from the relaxed problem.
    """

    def __init__(
        self,
        message: str,
        status: str | None = None,
        *,
        bound: str | None = None,
        step: int | None = None,
        component: int | None = None,
        violation: float | None = None,
    ) -> None:
        super().__init__(message, status)
        self.bound = bound
        self.step = step
        self.component = component
        self.violation = violation


class SolverError(MPCError):
    """The solver stopped without a usable solution (iteration/time limit, numerical trouble)."""


class ErrorText:
    """A result's ``error`` attribute: the text of the failure, formed when first read.

    Stores what it is given in the owner's slot ``_<name>``: a string, None, or an exception whose ``str()`` is
    taken (and kept) on the first read, so that an infeasibility's diagnosis (:mod:`linear_mpc.diagnose`) runs
    only for a caller that reads it.
    """

    def __set_name__(self, owner: type, name: str) -> None:
        self.slot = "_" + name

    def __get__(self, obj: object, owner: type | None = None) -> str | None:
        if obj is None:
            return self  # type: ignore[return-value]
        e = getattr(obj, self.slot)
        if e is not None and e.__class__ is not str:
            e = str(e)
            setattr(obj, self.slot, e)
        return e

    def __set__(self, obj: object, value: str | BaseException | None) -> None:
        setattr(obj, self.slot, value)
