"""Name the bound that makes an MPC problem infeasible.

The diagnosis solves the *elastic* linear program of the current QP data: every state bound, polytopic row,
output bound and terminal row gets a nonnegative slack, the dynamics (with the measured ``x_0``) and the input
bounds stay hard (they are physics and actuator limits), and the total slack is minimised
(``scipy.optimize.linprog``, HiGHS). The rows whose slack stays positive at the optimum cannot all be met; the
earliest step is reported, with its largest violation. The k = 0 rule of :mod:`linear_mpc.qp` is already in the
data: a state-only row at k = 0 is inactive, so a measured state outside a state constraint is never blamed.

The linear program costs 4-14 ms (HiGHS through scipy; the guide's double integrator and the safety filter's
cart-pole, N = 10), 5-100 times the solve that failed (``benchmarks/infeasible_cost.py``).
:func:`defer_diagnosis` therefore returns an :class:`InfeasibleError` that copies the problem's data at the failure
and runs the program only when its message or one of ``bound``, ``step``, ``component``, ``violation`` is first
read: a caller that catches the error and goes on (a fallback, a safety filter's backup, an RL step that counts
the failure) never pays for it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from linear_mpc.errors import InfeasibleError
from linear_mpc.qp import ROW_OUT, ROW_POLY, ROW_TERM, ROW_X, QPData

__all__ = ["diagnose_infeasibility", "defer_diagnosis", "DeferredInfeasibleError"]

_TOL = 1e-6
_NAMES = {ROW_X: ("x_min", "x_max", "state component"), ROW_POLY: ("lb", "ub", "polytopic row"),
          ROW_OUT: ("y_min", "y_max", "output component"), ROW_TERM: ("terminal_lo", "terminal_hi", "terminal row")}


def diagnose_infeasibility(qp: QPData, status: str) -> InfeasibleError:
    """Build an :class:`InfeasibleError` for the current data of ``qp``.

    Parameters
    ----------
    qp : QPData
        The infeasible problem (its current ``x0``, dynamics, polytopic, output and terminal data are used).
    status : str
        The solver's status string, kept in the error.

    Returns
    -------
    InfeasibleError
        With ``bound``, ``step``, ``component`` and ``violation`` set when a violated bound was found.
    """
    return _diagnose(qp.A, qp.l, qp.u, qp.row_kind, qp.row_step, qp.row_comp, qp.nz, status)


def _diagnose(A: sp.spmatrix, l: np.ndarray, u: np.ndarray, row_kind: np.ndarray, row_step: np.ndarray,
              row_comp: np.ndarray, nz: int, status: str) -> InfeasibleError:
    """:func:`diagnose_infeasibility` of the constraint data ``l <= A z <= u`` with the rows' labels."""
    from scipy.optimize import linprog

    A = A.tocsr()
    soft = np.isin(row_kind, list(_NAMES)) & (np.isfinite(l) | np.isfinite(u))
    hard = ~soft
    eq = hard & (l == u)
    ineq = hard & ~eq
    rs = np.flatnonzero(soft)
    ns = rs.size
    blocks, rhs = [], []
    for rows, sign, bound in ((np.flatnonzero(ineq & np.isfinite(u)), 1.0, u),
                              (np.flatnonzero(ineq & np.isfinite(l)), -1.0, -l)):
        if rows.size:
            blocks.append(sp.hstack([sign * A[rows], sp.csr_matrix((rows.size, ns))]))
            rhs.append(bound[rows])
    for sign, bound in ((1.0, u), (-1.0, -l)):
        fin = np.isfinite(bound[rs])
        sel = rs[fin]
        if sel.size:
            S = sp.csr_matrix((-np.ones(sel.size), (np.arange(sel.size), np.flatnonzero(fin))), shape=(sel.size, ns))
            blocks.append(sp.hstack([sign * A[sel], S]))
            rhs.append(bound[sel])
    re = np.flatnonzero(eq)
    A_eq = sp.hstack([A[re], sp.csr_matrix((re.size, ns))]).tocsc()
    c = np.r_[np.zeros(nz), np.ones(ns)]
    bounds = [(None, None)] * nz + [(0, None)] * ns
    res = linprog(c, A_ub=sp.vstack(blocks).tocsc() if blocks else None, b_ub=np.concatenate(rhs) if rhs else None,
                  A_eq=A_eq, b_eq=l[re], bounds=bounds, method="highs")
    if res.status != 0 or res.x is None:
        return InfeasibleError(
            f"the MPC problem is infeasible (solver status {status!r}); even with every state, polytopic, output "
            f"and terminal row relaxed the dynamics and input bounds cannot be met ({res.message})",
            status,
        )
    Az = A[rs] @ res.x[:nz]
    viol = np.maximum(np.where(np.isfinite(u[rs]), Az - u[rs], 0.0), np.where(np.isfinite(l[rs]), l[rs] - Az, 0.0))
    scale = 1.0 + np.minimum(np.abs(np.where(np.isfinite(u[rs]), u[rs], 0.0)) + np.abs(
        np.where(np.isfinite(l[rs]), l[rs], 0.0)), 1e6)
    bad = np.flatnonzero(viol > _TOL * scale)
    if not bad.size:
        return InfeasibleError(
            f"the MPC problem is infeasible (solver status {status!r}), but a relaxed problem meets every bound "
            "to 1e-6: the infeasibility is marginal or numerical",
            status,
        )
    rows = rs[bad]
    found = []
    for j, r in zip(bad, rows, strict=True):
        lo_name, hi_name, what = _NAMES[int(row_kind[r])]
        name = hi_name if np.isfinite(u[r]) and Az[j] > u[r] else lo_name
        found.append((int(row_step[r]), float(viol[j]), name, int(row_comp[r]), what))
    first = min(f[0] for f in found)
    step, v, bound, comp, what = max((f for f in found if f[0] == first), key=lambda f: f[1])
    others = sorted({(f[2], f[3]) for f in found} - {(bound, comp)})
    more = f"; also violated: {', '.join(f'{b}[{c}]' for b, c in others[:6])}" if others else ""
    msg = (
        f"the MPC problem is infeasible (solver status {status!r}): bound {bound}[{comp}] ({what} {comp}) cannot be "
        f"met at step {step} from this x0 with the input bounds (smallest violation {v:.4g}){more}"
    )
    return InfeasibleError(msg, status, bound=bound, step=step, component=comp, violation=v)


class DeferredInfeasibleError(InfeasibleError):
    """An :class:`InfeasibleError` diagnosed when first read (:func:`defer_diagnosis`).

    The same error as :func:`diagnose_infeasibility`'s: ``str(err)``, ``bound``, ``step``, ``component`` and
    ``violation`` are the diagnosis of the data copied at the failure, computed on the first read of any of them
    and kept; ``status`` is set at once. Pickles as a plain :class:`InfeasibleError` (diagnosed first).
    """

    def __init__(self, data: tuple, status: str | None, suffix: str = "", cell: list | None = None) -> None:
        # (MPCError's constructor: InfeasibleError's would assign the attributes this class computes when read)
        RuntimeError.__init__(self, "the MPC problem is infeasible (diagnosis deferred until read)")
        self.status = status
        self._data, self._suffix = data, suffix
        self._cell = [None] if cell is None else cell  # the diagnosis, shared with errors made by `extended`

    def _diagnosis(self) -> InfeasibleError:
        if self._cell[0] is None:
            self._cell[0] = _diagnose(*self._data, self.status)
        if self._data is not None:
            self._data = None
            self.args = (str(self._cell[0]) + self._suffix,)  # as a plain InfeasibleError's, once read
        return self._cell[0]

    def extended(self, suffix: str) -> DeferredInfeasibleError:
        """The same deferred error with ``suffix`` appended to its message (one diagnosis for both)."""
        return DeferredInfeasibleError(self._data, self.status, self._suffix + suffix, self._cell)

    def __str__(self) -> str:
        return str(self._diagnosis()) + self._suffix

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self)!r})"

    @property
    def args(self) -> tuple:  # (BaseException's own, read after the diagnosis: `err.args[0]` is the message)
        self._diagnosis()
        return BaseException.args.__get__(self)

    @args.setter
    def args(self, value: tuple) -> None:
        BaseException.args.__set__(self, value)

    def __reduce__(self):
        d = self._diagnosis()
        return (_rebuild, (str(self), self.status, d.bound, d.step, d.component, d.violation))

    bound = property(lambda self: self._diagnosis().bound, doc="As :class:`InfeasibleError` (read: diagnoses).")
    step = property(lambda self: self._diagnosis().step, doc="As :class:`InfeasibleError` (read: diagnoses).")
    component = property(lambda self: self._diagnosis().component, doc="As :class:`InfeasibleError`.")
    violation = property(lambda self: self._diagnosis().violation, doc="As :class:`InfeasibleError`.")


def _rebuild(message: str, status: str | None, bound: str | None, step: int | None, component: int | None,
             violation: float | None) -> InfeasibleError:
    return InfeasibleError(message, status, bound=bound, step=step, component=component, violation=violation)


def defer_diagnosis(qp: QPData, status: str) -> DeferredInfeasibleError:
    """The :class:`InfeasibleError` of the current data of ``qp``, diagnosed when first read.

    Copies the constraint data the diagnosis reads (``A``, ``l``, ``u``; a few microseconds at the sizes MPC
    solves), so later solves on ``qp`` do not change it.

    Parameters
    ----------
    qp : QPData
        The infeasible problem.
    status : str
        The solver's status string, kept in the error.

    Returns
    -------
    DeferredInfeasibleError
    """
    return DeferredInfeasibleError((qp.A.copy(), qp.l.copy(), qp.u.copy(), qp.row_kind, qp.row_step, qp.row_comp,
                                    qp.nz), status)
