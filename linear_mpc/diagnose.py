"""Name the bound that makes an MPC problem infeasible.

The diagnosis solves the *elastic* linear program of the current QP data: every state bound, polytopic row,
output bound and terminal row gets a nonnegative slack, the dynamics (with the measured ``x_0``) and the input
bounds stay hard (they are physics and actuator limits), and the total slack is minimised
(``scipy.optimize.linprog``, HiGHS). The rows whose slack stays positive at the optimum cannot all be met; the
earliest step is reported, with its largest violation. The k = 0 rule of :mod:`linear_mpc.qp` is already in the
data: a state-only row at k = 0 is inactive, so a measured state outside a state constraint is never blamed.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from linear_mpc.errors import InfeasibleError
from linear_mpc.qp import ROW_OUT, ROW_POLY, ROW_TERM, ROW_X, QPData

__all__ = ["diagnose_infeasibility"]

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
    from scipy.optimize import linprog

    A = qp.A.tocsr()
    l, u = qp.l, qp.u
    soft = np.isin(qp.row_kind, list(_NAMES)) & (np.isfinite(l) | np.isfinite(u))
    hard = ~soft
    eq = hard & (l == u)
    ineq = hard & ~eq
    rs = np.flatnonzero(soft)
    ns, nz = rs.size, qp.nz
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
        lo_name, hi_name, what = _NAMES[int(qp.row_kind[r])]
        name = hi_name if np.isfinite(u[r]) and Az[j] > u[r] else lo_name
        found.append((int(qp.row_step[r]), float(viol[j]), name, int(qp.row_comp[r]), what))
    first = min(f[0] for f in found)
    step, v, bound, comp, what = max((f for f in found if f[0] == first), key=lambda f: f[1])
    others = sorted({(f[2], f[3]) for f in found} - {(bound, comp)})
    more = f"; also violated: {', '.join(f'{b}[{c}]' for b, c in others[:6])}" if others else ""
    msg = (
        f"the MPC problem is infeasible (solver status {status!r}): bound {bound}[{comp}] ({what} {comp}) cannot be "
        f"met at step {step} from this x0 with the input bounds (smallest violation {v:.4g}){more}"
    )
    return InfeasibleError(msg, status, bound=bound, step=step, component=comp, violation=v)
