"""The sparse stacked QP of a linear MPC problem, built once and updated in place.

Decision vector ``z = [x_0 .. x_N, u_0 .. u_{N-1}, s_x, s_c]`` (states, inputs, slacks of soft state bounds,
slacks of soft polytopic rows). The QP is written in OSQP's form
``min 1/2 z'Hz + q'z  s.t.  l <= A z <= u``; the MPC cost in the project's convention
(``J = sum x'Gx + u'Eu + x_N'P x_N``, no 1/2) is ``1/2 z'Hz + q'z + const`` with ``H = 2 blkdiag(G, .., P, E, ..)``
(plus the output weight ``C'Qy C``, ``D'Qy D`` and the cross term ``C'Qy D`` at k < N, and the input-rate weight).

Constraint rows, in order:

1. dynamics (equalities): ``x_0 = x0``; ``x_{k+1} - A_k x_k - B_k u_k = c_k``, k = 0..N-1;
2. state box on ``x_1 .. x_N`` (components with a finite bound; soft components get two rows with a slack);
3. input box on ``u_0 .. u_{N-1}``;
4. polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k``, k = 0..N (no ``u_N``: ``D`` has N stages);
5. output rows ``y_min <= C x_k + D u_k <= y_max`` (only the components with a finite bound);
6. terminal rows ``lo <= H x_N <= hi`` (stage N only);
7. slack nonnegativity.

**The k = 0 rule** (one rule for every state constraint): ``x_0`` is the measurement, not a decision, so a row
that involves only the state is never imposed at k = 0: the box bounds apply to ``x_1 .. x_N``, a polytopic row
whose input part ``D_0`` is zero is inactive at k = 0 (its bounds are set to -inf/inf for that stage), an
output row with zero ``D`` applies at k = 1..N. A measured state outside a state constraint is therefore not an
infeasibility of the plan; the plan is infeasible only when no input sequence brings the predicted states back
inside from k = 1 on. Rows that involve the inputs (``D`` nonzero) constrain ``u_0`` and apply at k = 0 (an output
row with nonzero ``D`` applies at k = 0..N-1, where ``u_k`` exists).

Every block stores only its nonzeros: the dynamics blocks hold the nonzeros of the model's ``(A, B)`` (or every
entry, ``dense=True``), the polytopic blocks the nonzeros of the ``C``/``D`` values seen so far, the output and
terminal rows the nonzeros of their fixed matrices at the stages they apply to. An update inside the pattern
changes only values (``Ax = vals[perm]``); one with nonzeros outside it grows the pattern once and bumps
``structure_version``, and the backends set up again.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["QPData"]

#: Row kinds of :attr:`QPData.row_kind` (the diagnosis names the bound of a violated row from them).
ROW_DYN, ROW_X, ROW_XSOFT, ROW_U, ROW_POLY, ROW_OUT, ROW_TERM, ROW_SLACK = range(8)


class QPData:
    """Numeric data of the stacked MPC QP, with in-place updates.

    Parameters
    ----------
    A, B : numpy.ndarray
        Nominal dynamics, shapes (n, n) and (n, m).
    G, E, P : numpy.ndarray
        Stage state weight (n, n), input weight (m, m), terminal weight (n, n).
    N : int
        Horizon.
    x_min, x_max : numpy.ndarray, shape (n,)
        State bounds (``-inf``/``inf`` for none), applied to ``x_1 .. x_N``.
    u_min, u_max : numpy.ndarray, shape (m,)
        Input bounds.
    soft_x : numpy.ndarray of bool, shape (n,)
        Which state components have soft bounds.
    p : int
        Number of polytopic rows per stage (0 for none).
    soft_c : bool
        Whether the polytopic rows are soft.
    slack_l1, slack_l2 : float
        L1 and L2 weights of the slack penalty (in the cost convention: ``l1 * s + l2 * s^2``).
    rate : numpy.ndarray or None
        Input-rate weight ``R_d`` (m, m); the cost gets ``sum_k (u_k - u_{k-1})' R_d (u_k - u_{k-1})``
        with ``u_{-1} = u_prev``.
    dense : bool, default False
        Store every entry of the dynamics blocks (else only the nonzeros of ``(A, B)``, grown on demand).
    output : tuple or None, optional
        ``(C, D, Qy, y_min, y_max)``: outputs ``y_k = C x_k + D u_k`` ((py, n), (py, m)), their weight ``Qy``
        (py, py) PSD in the stage cost (k = 0..N-1) and their bounds (py,) (``-inf``/``inf`` for none).
    terminal : tuple or None, optional
        ``(H, lo, hi)``: terminal rows ``lo <= H x_N <= hi``, ``H`` (nT, n).
    terminal_equality : bool, default False
        The terminal rows are ``x_N = x_ref[N]`` (``H = I``; ``lo = hi`` follow the state reference).
    stage_weights : tuple or None, optional
        ``(G_seq, E_seq)``, stage-dependent weights of the cost ((N, n, n), (N, m, m)) in place of ``G`` and
        ``E`` at each stage k < N (Hessian and reference terms).
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        G: np.ndarray,
        E: np.ndarray,
        P: np.ndarray,
        N: int,
        x_min: np.ndarray,
        x_max: np.ndarray,
        u_min: np.ndarray,
        u_max: np.ndarray,
        soft_x: np.ndarray,
        p: int,
        soft_c: bool,
        slack_l1: float,
        slack_l2: float,
        rate: np.ndarray | None,
        dense: bool = False,
        *,
        output: tuple | None = None,
        terminal: tuple | None = None,
        terminal_equality: bool = False,
        stage_weights: tuple | None = None,
    ) -> None:
        n, m = B.shape
        # sparsity pattern of the dynamics blocks: the model's nonzeros (grown on demand), or dense
        self.mask_A = np.ones((n, n), bool) if dense else (A != 0)
        self.mask_B = np.ones((n, m), bool) if dense else (B != 0)
        # polytopic blocks: the nonzeros of the values seen so far (grown on demand)
        self.mask_C = np.zeros((p, n), bool)
        self.mask_D = np.zeros((p, m), bool)
        self.structure_version = 0
        self.n, self.m, self.N, self.p = n, m, N, p
        self.G, self.E, self.P, self.rate = G, E, P, rate
        # the cost's weights per stage k < N ((N, n, n), (N, m, m)): G and E at every stage unless given
        self.G_seq, self.E_seq = ((np.broadcast_to(G, (N, n, n)), np.broadcast_to(E, (N, m, m)))
                                  if stage_weights is None else stage_weights)
        self.staged = stage_weights is not None
        self.slack_l1, self.slack_l2 = float(slack_l1), float(slack_l2)
        fin_x = np.isfinite(x_min) | np.isfinite(x_max)
        self.soft_comp = np.flatnonzero(fin_x & soft_x)
        self.hard_comp = np.flatnonzero(fin_x & ~soft_x)
        self.u_comp = np.flatnonzero(np.isfinite(u_min) | np.isfinite(u_max))
        self.soft_c = bool(soft_c) and p > 0
        self.x_min, self.x_max, self.u_min, self.u_max = x_min, x_max, u_min, u_max
        self.output = output
        if output is not None:
            Cy, Dy, Qy, y_min, y_max = output
            self.Cy, self.Dy, self.Qy = Cy, Dy, Qy
            self.y_min, self.y_max = y_min, y_max
            self.py = Cy.shape[0]
        else:
            self.Cy = self.Dy = self.Qy = None
            self.py = 0
        self.terminal = terminal
        self.terminal_equality = bool(terminal_equality)
        self.nT = 0 if terminal is None else terminal[0].shape[0]

        nX, nU = (N + 1) * n, N * m
        nsx = N * len(self.soft_comp)
        nsc = (N + 1) * p if self.soft_c else 0
        self.nX, self.nU, self.nsx, self.nsc = nX, nU, nsx, nsc
        self.nz = nz = nX + nU + nsx + nsc
        self.ix = np.arange(nX).reshape(N + 1, n)
        self.iu = nX + np.arange(nU).reshape(N, m)
        self.isx = nX + nU + np.arange(nsx).reshape(N, len(self.soft_comp))
        self.isc = nX + nU + nsx + np.arange(nsc).reshape(N + 1, p) if self.soft_c else np.zeros((0, p), int)

        self.A_seq = np.broadcast_to(A, (N, n, n)).copy()
        self.B_seq = np.broadcast_to(B, (N, n, m)).copy()
        self.c_seq = np.zeros((N, n))
        self.C_seq = np.zeros((N + 1, p, n))
        self.D_seq = np.zeros((N, p, m))
        self.lb_seq = np.full((N + 1, p), -np.inf)
        self.ub_seq = np.full((N + 1, p), np.inf)
        self._assemble(self.A_seq, self.B_seq)

        # Hessian (1/2 z'Hz) and the constant parts of q
        Gt, Et = self.G_seq, self.E_seq
        S = None
        if self.Qy is not None:
            Gt = Gt + self.Cy.T @ self.Qy @ self.Cy
            Et = Et + self.Dy.T @ self.Qy @ self.Dy
            S = self.Cy.T @ self.Qy @ self.Dy
            if not np.any(S):
                S = None
        Hx = sp.block_diag([2 * Gt[k] for k in range(N)] + [2 * P])
        Hu = sp.block_diag([2 * Et[k] for k in range(N)])
        if rate is not None:
            Dm = sp.eye(N) - sp.eye(N, k=-1)
            Hu = Hu + 2 * sp.kron(Dm.T @ Dm, sp.csr_matrix(rate))
        Hxu = sp.kron(sp.eye(N + 1, N), sp.csr_matrix(2 * S)) if S is not None else None
        Hs = 2 * self.slack_l2 * sp.eye(nsx + nsc) if nsx + nsc else None
        blocks = [[Hx, Hxu], [Hxu.T if Hxu is not None else None, Hu]]
        H = sp.bmat(blocks, format="csc")
        if Hs is not None:
            H = sp.block_diag([H, Hs], format="csc")
        self.H = H.tocsc()
        self.H.eliminate_zeros()  # dense weight blocks would otherwise store their zeros (and slow OSQP down)
        self.H.sort_indices()
        self.H_triu = sp.triu(self.H, format="csc")
        self.q = np.zeros(nz)
        self.q[nX + nU :] = self.slack_l1
        self.q_version = 0  # bumped whenever q changes
        # bumped (with q_version) when only the previous input's term of q changed: q_version - uprev_version
        # moves only when q changed otherwise (the condensed backend keeps the u_prev term apart)
        self.uprev_version = 0
        self.bounds_version = 0  # bumped whenever l/u change outside the x0 and c rows
        self.c_version = 0  # bumped whenever the affine term c (the dynamics rows' bounds) changes
        self.c_nonzero = False
        self.const = 0.0

        self.matrix_version = 0  # bumped whenever A's values change
        self.x_ref = np.zeros((N + 1, n))
        self.u_ref = np.zeros((N, m))
        self.y_ref = np.zeros((N, self.py))
        self.u_prev = np.zeros(m)
        # a per-solve linear term l'U on the inputs (set_u_linear): kept apart from the references' part of q so
        # that the condensed backend folds it in with a precomputed product (as the rate term's u_prev)
        self.u_lin = np.zeros(nU)
        self.ulin_version = 0  # bumped (with q_version) when only u_lin changed
        self.ulin_on = False
        self._qu_refs = np.zeros(nU)  # q's input part from the references alone
        self._qu0_base = np.zeros(m)  # q at u_0 without the rate term of u_prev
        self._const_base = 0.0
        self.refs_zero = True
        if self.terminal_equality:
            self._set_terminal_bounds(np.zeros(n), np.zeros(n))

    def _assemble(self, A_seq: np.ndarray, B_seq: np.ndarray) -> None:
        """Build the constraint matrix, bounds, row labels and value slots for the current sparsity pattern."""
        n, N, p = self.n, self.N, self.p
        x_min, x_max, u_min, u_max = self.x_min, self.x_max, self.u_min, self.u_max
        nz, nX, nU, nsx, nsc = self.nz, self.nX, self.nU, self.nsx, self.nsc
        rows, cols, vals = [], [], []
        lo, hi = [], []
        kinds, steps, comps = [], [], []
        nvals = [0]

        def add(rr, cc, vv):
            rr = np.asarray(rr, dtype=np.int64).ravel()
            rows.append(rr)
            cols.append(np.asarray(cc, dtype=np.int64).ravel())
            vals.append(np.asarray(vv, dtype=float).ravel())
            nvals[0] += rr.size

        def label(kind, count, step, comp):
            kinds.append(np.full(count, kind))
            steps.append(np.broadcast_to(np.asarray(step), (count,)))
            comps.append(np.broadcast_to(np.asarray(comp), (count,)))

        def block(r0, rws, cls, M, mask=None):
            """Block M at rows r0 + rws and columns cls (entries where ``mask``); returns its value slots."""
            start = nvals[0]
            rr, cc = np.meshgrid(r0 + np.asarray(rws), np.asarray(cls), indexing="ij")
            if mask is not None:
                rr, cc, M = rr[mask], cc[mask], np.asarray(M)[mask]
            add(rr, cc, M)
            return np.arange(start, start + rr.size)

        # 1. dynamics
        add(np.arange(n), self.ix[0], np.ones(n))
        self.slot_A = np.zeros((N, int(self.mask_A.sum())), dtype=np.int64)
        self.slot_B = np.zeros((N, int(self.mask_B.sum())), dtype=np.int64)
        for k in range(N):
            r0 = n + k * n
            add(r0 + np.arange(n), self.ix[k + 1], np.ones(n))
            self.slot_A[k] = block(r0, np.arange(n), self.ix[k], -A_seq[k], self.mask_A)
            self.slot_B[k] = block(r0, np.arange(n), self.iu[k], -B_seq[k], self.mask_B)
        r = n * (N + 1)
        self.n_eq = r
        lo.append(np.zeros(r))
        hi.append(np.zeros(r))
        label(ROW_DYN, r, np.repeat(np.arange(N + 1), n), np.tile(np.arange(n), N + 1))

        # 2. state box on x_1..x_N
        r_start = r
        for k in range(1, N + 1):
            hc = self.hard_comp
            if hc.size:
                add(r + np.arange(hc.size), self.ix[k, hc], np.ones(hc.size))
                lo.append(x_min[hc])
                hi.append(x_max[hc])
                label(ROW_X, hc.size, k, hc)
                r += hc.size
            for j, i in enumerate(self.soft_comp):
                if np.isfinite(x_min[i]):
                    add([r, r], [self.ix[k, i], self.isx[k - 1, j]], [1.0, 1.0])
                    lo.append([x_min[i]])
                    hi.append([np.inf])
                    label(ROW_XSOFT, 1, k, i)
                    r += 1
                if np.isfinite(x_max[i]):
                    add([r, r], [self.ix[k, i], self.isx[k - 1, j]], [1.0, -1.0])
                    lo.append([-np.inf])
                    hi.append([x_max[i]])
                    label(ROW_XSOFT, 1, k, i)
                    r += 1
        self.rows_x = slice(r_start, r)

        # 3. input box
        r_start = r
        nuc = len(self.u_comp)
        if nuc:
            for k in range(N):
                add(r + np.arange(nuc), self.iu[k, self.u_comp], np.ones(nuc))
                lo.append(u_min[self.u_comp])
                hi.append(u_max[self.u_comp])
                label(ROW_U, nuc, k, self.u_comp)
                r += nuc
        self.rows_u = slice(r_start, r)

        # 4. polytopic rows (only the nonzeros of the values seen so far)
        r_start = r
        self.slot_C = np.zeros((N + 1, int(self.mask_C.sum())), dtype=np.int64)
        self.slot_D = np.zeros((N, int(self.mask_D.sum())), dtype=np.int64)
        self.c_lo_rows = np.zeros((N + 1, p), dtype=np.int64)
        self.c_hi_rows = np.zeros((N + 1, p), dtype=np.int64)
        self._dup_C = {}
        if p:
            reps = 2 if self.soft_c else 1
            for k in range(N + 1):
                for rep in range(reps):
                    slots_c = block(r, np.arange(p), self.ix[k], self.C_seq[k], self.mask_C)
                    slots_d = block(r, np.arange(p), self.iu[k], self.D_seq[k], self.mask_D) if k < N else None
                    if rep == 0:
                        self.slot_C[k] = slots_c
                        if k < N:
                            self.slot_D[k] = slots_d
                        self.c_lo_rows[k] = r + np.arange(p)
                        self.c_hi_rows[k] = r + np.arange(p)
                    else:
                        # second copy of the block: same values, for the upper row of a soft constraint
                        self._dup_C[k] = (slots_c, slots_d)
                        self.c_hi_rows[k] = r + np.arange(p)
                    if self.soft_c:
                        sign = 1.0 if rep == 0 else -1.0
                        add(r + np.arange(p), self.isc[k], np.full(p, sign))
                    lo.append(np.full(p, -np.inf))
                    hi.append(np.full(p, np.inf))
                    label(ROW_POLY, p, k, np.arange(p))
                    r += p
        self.rows_c = slice(r_start, r)

        # 5. output rows y_min <= C x_k + D u_k <= y_max (k = 1..N for rows without D, 0..N-1 with D)
        r_start = r
        if self.py:
            Cy, Dy = self.Cy, self.Dy
            has_d = np.any(Dy != 0, axis=1)
            fin = np.isfinite(self.y_min) | np.isfinite(self.y_max)
            for k in range(N + 1):
                for i in np.flatnonzero(fin):
                    if (has_d[i] and k == N) or (not has_d[i] and k == 0):
                        continue
                    jc = np.flatnonzero(Cy[i])
                    add(np.full(jc.size, r), self.ix[k, jc], Cy[i, jc])
                    if k < N:
                        jd = np.flatnonzero(Dy[i])
                        add(np.full(jd.size, r), self.iu[k, jd], Dy[i, jd])
                    lo.append([self.y_min[i]])
                    hi.append([self.y_max[i]])
                    label(ROW_OUT, 1, k, i)
                    r += 1
        self.rows_y = slice(r_start, r)

        # 6. terminal rows lo <= H x_N <= hi
        r_start = r
        if self.nT:
            Ht, tlo, thi = self.terminal
            for i in range(self.nT):
                jc = np.flatnonzero(Ht[i])
                add(np.full(jc.size, r + i), self.ix[N, jc], Ht[i, jc])
            lo.append(np.asarray(tlo, float))
            hi.append(np.asarray(thi, float))
            label(ROW_TERM, self.nT, N, np.arange(self.nT))
            r += self.nT
        self.rows_t = slice(r_start, r)

        # 7. slack >= 0
        r_start = r
        ns = nsx + nsc
        if ns:
            add(r + np.arange(ns), nX + nU + np.arange(ns), np.ones(ns))
            lo.append(np.zeros(ns))
            hi.append(np.full(ns, np.inf))
            label(ROW_SLACK, ns, -1, np.arange(ns))
            r += ns
        self.rows_s = slice(r_start, r)
        self.n_con = r

        rows, cols, self.vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        tag = np.arange(1, len(self.vals) + 1, dtype=float)
        Acsc = sp.csc_matrix((tag, (rows, cols)), shape=(r, nz))
        Acsc.sort_indices()
        self.perm = (Acsc.data - 1).astype(np.int64)
        Acsc.data = self.vals[self.perm]
        self.A = Acsc
        self.l = np.concatenate([np.asarray(v, float) for v in lo])
        self.u = np.concatenate([np.asarray(v, float) for v in hi])
        self.l0, self.u0 = self.l[:n], self.u[:n]  # the x0 rows (views: a step writes the state into them)
        self.row_kind = np.concatenate(kinds).astype(np.int8)
        self.row_step = np.concatenate(steps).astype(np.int64)
        self.row_comp = np.concatenate(comps).astype(np.int64)
        self._write_polytopic_bounds()

    # -- updates -----------------------------------------------------------------------------------
    def set_x0(self, x0: np.ndarray) -> None:
        """Write the initial state into the equality rows.

        Parameters
        ----------
        x0 : numpy.ndarray, shape (n,)
            Initial state.
        """
        self.l0[...] = x0
        self.u0[...] = x0

    def _grow(self) -> None:
        """Rebuild the matrix structure after the pattern grew, keeping the current vectors."""
        l_now, u_now = self.l.copy(), self.u.copy()
        self._assemble(self.A_seq, self.B_seq)
        self.l[:], self.u[:] = l_now, u_now
        self.bounds_version += 1
        self.structure_version += 1

    def set_dynamics(self, A_seq: np.ndarray, B_seq: np.ndarray, c_seq: np.ndarray) -> None:
        """Set the LTV affine dynamics ``x_{k+1} = A_k x_k + B_k u_k + c_k``, k = 0..N-1.

        Parameters
        ----------
        A_seq : numpy.ndarray, shape (N, n, n)
            State matrices.
        B_seq : numpy.ndarray, shape (N, n, m)
            Input matrices.
        c_seq : numpy.ndarray, shape (N, n)
            Affine terms.
        """
        if not (np.array_equal(A_seq, self.A_seq) and np.array_equal(B_seq, self.B_seq)):
            self.A_seq[...] = A_seq
            self.B_seq[...] = B_seq
            grow_A = np.any(self.A_seq[:, ~self.mask_A])
            grow_B = np.any(self.B_seq[:, ~self.mask_B])
            if grow_A or grow_B:
                # new nonzeros outside the pattern: grow it (once) and rebuild the matrix structure
                self.mask_A |= np.any(self.A_seq != 0, axis=0)
                self.mask_B |= np.any(self.B_seq != 0, axis=0)
                self._grow()
            self.vals[self.slot_A] = -self.A_seq[:, self.mask_A]
            self.vals[self.slot_B] = -self.B_seq[:, self.mask_B]
            self._refresh_A()
        if not np.array_equal(c_seq, self.c_seq):
            self.c_seq[...] = c_seq
            n = self.n
            self.l[n : self.n_eq] = self.c_seq.ravel()
            self.u[n : self.n_eq] = self.c_seq.ravel()
            self.c_nonzero = bool(self.c_seq.any())
            self.c_version += 1

    def set_polytopic(self, C_seq, D_seq, lb_seq, ub_seq) -> None:
        """Set the polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k`` (k = 0 rows without ``D_0``: inactive).

        Parameters
        ----------
        C_seq : numpy.ndarray, shape (N+1, p, n)
            State coefficients, k = 0..N.
        D_seq : numpy.ndarray, shape (N, p, m)
            Input coefficients, k = 0..N-1.
        lb_seq, ub_seq : numpy.ndarray, shape (N+1, p)
            Bounds (``-inf``/``inf`` for none).
        """
        if self.p == 0:
            return
        if not (np.array_equal(C_seq, self.C_seq) and np.array_equal(D_seq, self.D_seq)):
            self.C_seq[...] = C_seq
            self.D_seq[...] = D_seq
            new_C = np.any(self.C_seq != 0, axis=0) & ~self.mask_C
            new_D = np.any(self.D_seq != 0, axis=0) & ~self.mask_D
            if new_C.any() or new_D.any():
                self.mask_C |= new_C
                self.mask_D |= new_D
                self._grow()
            self._write_polytopic_values()
            self._refresh_A()
        self.lb_seq[...] = lb_seq
        self.ub_seq[...] = ub_seq
        self.bounds_version += 1
        self._write_polytopic_bounds()

    def _write_polytopic_bounds(self) -> None:
        if self.p == 0:
            return
        lb, ub = self.lb_seq, self.ub_seq
        if self.N:
            # the k = 0 rule: a row without an input part at k = 0 constrains only the measured x_0: inactive
            state_only = ~np.any(self.D_seq[0] != 0, axis=1)
            if state_only.any():
                lb, ub = lb.copy(), ub.copy()
                lb[0, state_only] = -np.inf
                ub[0, state_only] = np.inf
        self.l[self.c_lo_rows] = lb
        if self.soft_c:
            self.u[self.c_hi_rows] = ub
        else:
            self.u[self.c_lo_rows] = ub

    def _write_polytopic_values(self) -> None:
        if self.p == 0:
            return
        self.vals[self.slot_C] = self.C_seq[:, self.mask_C]
        self.vals[self.slot_D] = self.D_seq[:, self.mask_D]
        for k, (sc, sd) in self._dup_C.items():
            self.vals[sc] = self.C_seq[k][self.mask_C]
            if sd is not None:
                self.vals[sd] = self.D_seq[k][self.mask_D]

    def _refresh_A(self) -> None:
        self.A.data[:] = self.vals[self.perm]
        self.matrix_version += 1

    def _set_terminal_bounds(self, lo: np.ndarray, hi: np.ndarray) -> None:
        t = self.rows_t
        if not (np.array_equal(self.l[t], lo) and np.array_equal(self.u[t], hi)):
            self.l[t] = lo
            self.u[t] = hi
            self.bounds_version += 1

    def set_refs(self, x_ref: np.ndarray, u_ref: np.ndarray, u_prev: np.ndarray,
                 y_ref: np.ndarray | None = None) -> None:
        """Set the references and the previous input; rebuild ``q`` and the constant of the cost.

        Parameters
        ----------
        x_ref : numpy.ndarray, shape (N+1, n)
            State reference.
        u_ref : numpy.ndarray, shape (N, m)
            Input reference.
        u_prev : numpy.ndarray, shape (m,)
            Previous input (used by the rate penalty).
        y_ref : numpy.ndarray, shape (N, py), optional
            Output reference (zero when omitted).
        """
        self.x_ref, self.u_ref, self.u_prev = x_ref, u_ref, u_prev
        N, nX, nU = self.N, self.nX, self.nU
        if self.staged:
            qx = -2.0 * np.einsum("ki,kij->kj", x_ref[:N], self.G_seq)
            qu = -2.0 * np.einsum("ki,kij->kj", u_ref, self.E_seq)
            const = float(np.einsum("ki,kij,kj->", x_ref[:N], self.G_seq, x_ref[:N])
                          + np.einsum("ki,kij,kj->", u_ref, self.E_seq, u_ref))
        else:
            qx = -2.0 * (x_ref[:N] @ self.G)
            qu = -2.0 * (u_ref @ self.E)
            const = float(np.einsum("ki,ij,kj->", x_ref[:N], self.G, x_ref[:N])
                          + np.einsum("ki,ij,kj->", u_ref, self.E, u_ref))
        qN = -2.0 * (self.P @ x_ref[N])
        const += float(x_ref[N] @ self.P @ x_ref[N])
        if y_ref is not None and self.Qy is not None:
            self.y_ref = y_ref
            wy = y_ref @ self.Qy  # (N, py)
            qx = qx - 2.0 * (wy @ self.Cy)
            qu = qu - 2.0 * (wy @ self.Dy)
            const += float(np.einsum("ki,ki->", wy, y_ref))
        self.q[: N * self.n] = qx.ravel()
        self.q[N * self.n : nX] = qN
        self._qu_refs = qu.ravel()
        self.q[nX : nX + nU] = self._qu_refs + self.u_lin if self.ulin_on else self._qu_refs
        self.const = const
        self.refs_zero = False
        self.q_version += 1
        if self.rate is not None:
            self._qu0_base = self.q[nX : nX + self.m].copy()
            self._const_base = const
            self._apply_u_prev(u_prev)
        if self.terminal_equality:
            self._set_terminal_bounds(x_ref[N], x_ref[N])

    def set_u_prev(self, u_prev: np.ndarray) -> None:
        """Set the previous input of the rate penalty (only its term of ``q`` and of the constant changes).

        Parameters
        ----------
        u_prev : numpy.ndarray, shape (m,)
            Previous input ``u_{-1}``.
        """
        if self.rate is None:
            self.u_prev = u_prev
            return
        self._apply_u_prev(u_prev)
        self.q_version += 1
        self.uprev_version += 1

    def set_u_linear(self, l: np.ndarray | None) -> None:
        """Set the per-solve linear term ``l'U`` on the inputs (``U = [u_0 .. u_{N-1}]``); None clears it.

        Only ``q``'s input part changes; the condensed backend adds ``F l`` to its linear term with a product
        precomputed once (as for the rate term's ``u_prev``), instead of forming its constants again.

        Parameters
        ----------
        l : numpy.ndarray, shape (N * m,), or None
            Coefficients of ``u_0 .. u_{N-1}`` (stacked).
        """
        if l is None:
            if not self.ulin_on:
                return
            self.u_lin[:] = 0.0
            self.ulin_on = False
        else:
            self.u_lin[:] = l
            self.ulin_on = True
        nX, nU, m = self.nX, self.nU, self.m
        q = self.q
        np.add(self._qu_refs, self.u_lin, out=q[nX : nX + nU])
        if self.rate is not None:
            self._qu0_base = q[nX : nX + m].copy()
            q[nX : nX + m] -= 2.0 * (self.rate @ self.u_prev)
        self.q_version += 1
        self.ulin_version += 1

    def _apply_u_prev(self, u_prev: np.ndarray) -> None:
        """``q_u0 = q_u0(refs) - 2 R_d u_prev`` and ``const = const(refs) + u_prev' R_d u_prev``."""
        self.u_prev = u_prev
        nX, m = self.nX, self.m
        self.q[nX : nX + m] = self._qu0_base - 2.0 * (self.rate @ u_prev)
        self.const = self._const_base + float(u_prev @ self.rate @ u_prev)

    # -- read-out ----------------------------------------------------------------------------------
    def objective(self, z: np.ndarray) -> float:
        """The cost in the project's convention at ``z`` (``1/2 z'Hz + q'z + const``).

        Parameters
        ----------
        z : numpy.ndarray, shape (nz,)
            Stacked decision vector.
        """
        return float(0.5 * z @ (self.H @ z) + self.q @ z + self.const)

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Split ``z`` into ``(x (N+1, n), u (N, m), state slacks (N, n) or None, polytopic slacks (N+1, p) or None)``.

        Parameters
        ----------
        z : numpy.ndarray, shape (nz,)
            Stacked decision vector.
        """
        x = z[: self.nX].reshape(self.N + 1, self.n)
        u = z[self.nX : self.nX + self.nU].reshape(self.N, self.m)
        sx = sc = None
        if len(self.soft_comp):
            sx = np.zeros((self.N, self.n))
            sx[:, self.soft_comp] = z[self.isx]
        if self.soft_c:
            sc = z[self.isc]
        return x, u, sx, sc
