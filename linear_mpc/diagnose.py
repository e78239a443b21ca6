"""Name the bound that makes an MPC problem infeasible.

The diagnosis solves a relaxed copy of the problem in which every state bound and every polytopic row is
soft (inputs stay hard: they are physical limits) and the objective is the total violation (L1, with a tiny
L2 and input regularisation). The bounds that the relaxed optimum still violates cannot be met; the earliest
step is reported, with its largest violation.
"""

from __future__ import annotations

import numpy as np

from linear_mpc.errors import InfeasibleError
from linear_mpc.qp import QPData

__all__ = ["diagnose_infeasibility"]

_TOL = 1e-6


def diagnose_infeasibility(qp: QPData, status: str) -> InfeasibleError:
    """Build an :class:`InfeasibleError` for the current data of ``qp``.

    Parameters
    ----------
    qp : QPData
        The infeasible problem (its current ``x0``, dynamics and polytopic data are used).
    status : str
        The solver's status string, kept in the error.

    Returns
    -------
    InfeasibleError
        With ``bound``, ``step``, ``component`` and ``violation`` set when a violated bound was found.
    """
    from linear_mpc.backends import OSQPBackend

    n, m, N = qp.n, qp.m, qp.N
    relaxed = QPData(
        qp.A_seq[0],
        qp.B_seq[0],
        np.zeros((n, n)),
        1e-8 * np.eye(m),
        np.zeros((n, n)),
        N,
        qp.x_min,
        qp.x_max,
        qp.u_min,
        qp.u_max,
        np.ones(n, dtype=bool),
        qp.p,
        True,
        1.0,
        1e-8,
        None,
    )
    relaxed.set_dynamics(qp.A_seq, qp.B_seq, qp.c_seq)
    relaxed.set_polytopic(qp.C_seq, qp.D_seq, qp.lb_seq, qp.ub_seq)
    relaxed.set_x0(qp.l[:n])
    backend = OSQPBackend(relaxed, {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000})
    out = backend.solve()
    if out.z is None:
        return InfeasibleError(
            f"the MPC problem is infeasible (solver status {status!r}); the relaxed problem could not be solved "
            f"either ({out.status!r}), so the input bounds or polytopic rows on inputs alone conflict",
            status,
        )
    x, u, _, _ = relaxed.split(out.z)
    found = []  # (step, violation, bound, component)
    xs = x[1:]
    lo = np.where(np.isfinite(qp.x_min), qp.x_min - xs, 0.0)
    hi = np.where(np.isfinite(qp.x_max), xs - qp.x_max, 0.0)
    for name, viol in (("x_min", lo), ("x_max", hi)):
        for k, i in zip(*np.nonzero(viol > _TOL)):
            found.append((int(k) + 1, float(viol[k, i]), name, int(i)))
    if qp.p:
        val = np.einsum("kpn,kn->kp", qp.C_seq, x)
        val[:N] += np.einsum("kpm,km->kp", qp.D_seq, u)
        lo = np.where(np.isfinite(qp.lb_seq), qp.lb_seq - val, 0.0)
        hi = np.where(np.isfinite(qp.ub_seq), val - qp.ub_seq, 0.0)
        for name, viol in (("lb", lo), ("ub", hi)):
            for k, i in zip(*np.nonzero(viol > _TOL)):
                found.append((int(k), float(viol[k, i]), name, int(i)))
    if not found:
        return InfeasibleError(
            f"the MPC problem is infeasible (solver status {status!r}), but a relaxed problem meets every bound "
            "to 1e-6: the infeasibility is marginal or numerical",
            status,
        )
    first = min(f[0] for f in found)
    at_first = [f for f in found if f[0] == first]
    step, viol, bound, comp = max(at_first, key=lambda f: f[1])
    what = "polytopic row" if bound in ("lb", "ub") else "state component"
    others = sorted({(f[2], f[3]) for f in found} - {(bound, comp)})
    more = f"; also violated: {', '.join(f'{b}[{c}]' for b, c in others[:6])}" if others else ""
    msg = (
        f"the MPC problem is infeasible (solver status {status!r}): bound {bound}[{comp}] ({what} {comp}) cannot be "
        f"met at step {step} from this x0 with the input bounds (smallest violation {viol:.4g}){more}"
    )
    return InfeasibleError(msg, status, bound=bound, step=step, component=comp, violation=viol)
