"""Terminal sets: the maximal positively invariant set of a linear closed loop under polyhedral constraints.

For ``x+ = A_K x`` and constraints ``F x <= f`` the maximal positively invariant (MPI) set is
``O_inf = {x : F A_K^t x <= f for all t >= 0}``. The standard LP iteration (Gilbert and Tan, 1991) builds
``O_t = {x : F A_K^s x <= f, s = 0..t}`` and stops at the first ``t`` where every row of ``F A_K^(t+1)`` is
redundant on ``O_t`` (the maximum of each row over ``O_t``, one ``scipy.optimize.linprog`` per row, is at most its
bound). ``O_t`` is then ``O_inf`` (finitely determined: ``A_K`` stable, the constraint set bounded with the
origin in its interior). Redundant rows are removed at the end (each row maximised over the others).
"""

from __future__ import annotations

import numpy as np

__all__ = ["max_invariant_set", "lqr_invariant_set", "remove_redundant_rows"]


_BIG = 1e9  # a box that keeps every LP bounded; a maximum on it reads as unbounded


def _row_max(H: np.ndarray, h: np.ndarray, c: np.ndarray) -> float:
    """``max c'x s.t. H x <= h`` (``inf`` when unbounded)."""
    from scipy.optimize import linprog

    res = linprog(-c, A_ub=H, b_ub=h, bounds=[(-_BIG, _BIG)] * H.shape[1], method="highs")
    if res.status == 3:
        return np.inf
    if res.status == 0 and np.max(np.abs(res.x)) >= 0.5 * _BIG:
        return np.inf
    if res.status != 0:
        raise ValueError(f"the invariant-set LP failed ({res.message}); are the constraints consistent around the "
                         "origin?")
    return float(-res.fun)


def remove_redundant_rows(H: np.ndarray, h: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Drop the rows of ``H x <= h`` implied by the others (and duplicates).

    Parameters
    ----------
    H : numpy.ndarray, shape (r, n)
        Rows.
    h : numpy.ndarray, shape (r,)
        Bounds.
    tol : float, default 1e-9
        Relative tolerance of the redundancy test.

    Returns
    -------
    H, h : numpy.ndarray
        The irredundant rows, in their original order.
    """
    H, h = np.asarray(H, float), np.asarray(h, float)
    keep = np.ones(len(h), bool)
    for i in range(len(h)):
        keep[i] = False
        others = np.flatnonzero(keep)
        if others.size == 0:
            keep[i] = True
            continue
        # maximise row i over the others, capped at h_i + 1 so the LP stays bounded
        Hc = np.vstack([H[others], H[i]])
        hc = np.r_[h[others], h[i] + 1.0]
        if _row_max(Hc, hc, H[i]) > h[i] + tol * max(1.0, abs(h[i])):
            keep[i] = True
    return H[keep], h[keep]


def max_invariant_set(A_cl: np.ndarray, F: np.ndarray, f: np.ndarray, *, max_iter: int = 200,
                      tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The maximal positively invariant set ``{x : F A_cl^t x <= f, t >= 0}`` of ``x+ = A_cl x``.

    Parameters
    ----------
    A_cl : numpy.ndarray, shape (n, n)
        Closed-loop matrix (Schur stable).
    F : numpy.ndarray, shape (r, n)
        Constraint rows ``F x <= f`` (must contain the origin in their interior: ``f > 0``).
    f : numpy.ndarray, shape (r,)
        Bounds.
    max_iter : int, default 200
        Largest ``t`` tried.
    tol : float, default 1e-9
        Relative tolerance of the redundancy test.

    Returns
    -------
    H, h : numpy.ndarray
        The set as ``H x <= h``, redundant rows removed.

    Raises
    ------
    ValueError
        ``A_cl`` not Schur stable, ``f`` not positive, or no finite determination within ``max_iter`` steps
        (e.g. a constraint set that does not bound the unstable-free directions).
    """
    A_cl, F, f = np.asarray(A_cl, float), np.asarray(F, float), np.asarray(f, float)
    if np.max(np.abs(np.linalg.eigvals(A_cl))) >= 1.0:
        raise ValueError("the invariant set needs a Schur-stable closed loop A - B K (spectral radius < 1)")
    if np.any(f <= 0):
        raise ValueError("the invariant set needs the origin strictly inside the constraints (every bound > 0)")
    H, h = F.copy(), f.copy()
    Ft = F.copy()
    for _ in range(max_iter):
        Ft = Ft @ A_cl
        new = [i for i in range(len(f))
               if _row_max(H, h, Ft[i]) > f[i] + tol * max(1.0, abs(f[i]))]
        if not new:
            return remove_redundant_rows(H, h, tol)
        H = np.vstack([H, Ft[new]])
        h = np.r_[h, f[new]]
    raise ValueError(f"the maximal invariant set is not finitely determined within {max_iter} steps; bound every "
                     "state direction (x_min/x_max or input bounds) or give the terminal set as (H, h)")


def lqr_invariant_set(A: np.ndarray, B: np.ndarray, K: np.ndarray, x_min: np.ndarray, x_max: np.ndarray,
                      u_min: np.ndarray, u_max: np.ndarray, *, extra: tuple[np.ndarray, np.ndarray] | None = None,
                      max_iter: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The MPI set of ``x+ = (A - B K) x`` under ``x_min <= x <= x_max`` and ``u_min <= -K x <= u_max``.

    Parameters
    ----------
    A, B : numpy.ndarray
        Discrete dynamics, (n, n) and (n, m).
    K : numpy.ndarray, shape (m, n)
        The LQR gain (``u = -K x``), e.g. from ``control.dlqr``.
    x_min, x_max : numpy.ndarray, shape (n,)
        State bounds (infinite entries: no row).
    u_min, u_max : numpy.ndarray, shape (m,)
        Input bounds.
    extra : tuple (F, f), optional
        Further rows ``F x <= f`` (e.g. output bounds under the feedback).
    max_iter : int, default 200
        See :func:`max_invariant_set`.

    Returns
    -------
    H, h : numpy.ndarray
        The terminal set ``H x <= h``.
    """
    n = A.shape[0]
    I = np.eye(n)
    rows, bnds = [I, -I, -K, K], [x_max, -x_min, u_max, -u_min]
    if extra is not None:
        rows.append(extra[0])
        bnds.append(extra[1])
    F = np.vstack(rows)
    f = np.concatenate(bnds)
    fin = np.isfinite(f)
    F, f = F[fin], f[fin]
    if F.shape[0] == 0:
        raise ValueError("terminal_set='invariant' needs finite state or input bounds")
    return max_invariant_set(A - B @ K, F, f, max_iter=max_iter)
