"""The sparse stacked QP of a linear MPC problem, built once and updated in place.

Decision vector ``z = [x_0 .. x_N, u_0 .. u_{N-1}, s_x, s_c]`` (states, inputs, slacks of soft state bounds,
slacks of soft polytopic rows). The QP is written in OSQP's form
``min 1/2 z'Hz + q'z  s.t.  l <= A z <= u``; the MPC cost in the project's convention
(``J = sum x'Gx + u'Eu + x_N'P x_N``, no 1/2) is ``1/2 z'Hz + q'z + const`` with ``H = 2 blkdiag(G, .., P, E, ..)``.

Constraint rows, in order:

1. dynamics (equalities): ``x_0 = x0``; ``x_{k+1} - A_k x_k - B_k u_k = c_k``, k = 0..N-1;
2. state box on ``x_1 .. x_N`` (components with a finite bound; soft components get two rows with a slack);
3. input box on ``u_0 .. u_{N-1}``;
4. polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k``, k = 0..N (no ``u_N``: ``D`` has N stages);
5. slack nonnegativity.

The dynamics blocks ``A_k, B_k`` store the nonzeros of the model's ``(A, B)`` (or every entry, ``dense=True``);
the polytopic blocks ``C_k, D_k`` are dense. An LTV update inside the pattern changes only values
(``Ax = vals[perm]``); one with nonzeros outside it grows the pattern once and bumps ``structure_version``, and the
backends set up again.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["QPData"]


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
    ) -> None:
        n, m = B.shape
        # sparsity pattern of the dynamics blocks: the model's nonzeros (grown on demand), or dense
        self.mask_A = np.ones((n, n), bool) if dense else (A != 0)
        self.mask_B = np.ones((n, m), bool) if dense else (B != 0)
        self.structure_version = 0
        self.n, self.m, self.N, self.p = n, m, N, p
        self.G, self.E, self.P, self.rate = G, E, P, rate
        self.slack_l1, self.slack_l2 = float(slack_l1), float(slack_l2)
        fin_x = np.isfinite(x_min) | np.isfinite(x_max)
        self.soft_comp = np.flatnonzero(fin_x & soft_x)
        self.hard_comp = np.flatnonzero(fin_x & ~soft_x)
        self.u_comp = np.flatnonzero(np.isfinite(u_min) | np.isfinite(u_max))
        self.soft_c = bool(soft_c) and p > 0
        self.x_min, self.x_max, self.u_min, self.u_max = x_min, x_max, u_min, u_max

        nX, nU = (N + 1) * n, N * m
        nsx = N * len(self.soft_comp)
        nsc = (N + 1) * p if self.soft_c else 0
        self.nX, self.nU, self.nsx, self.nsc = nX, nU, nsx, nsc
        self.nz = nz = nX + nU + nsx + nsc
        self.ix = np.arange(nX).reshape(N + 1, n)
        self.iu = nX + np.arange(nU).reshape(N, m)
        self.isx = nX + nU + np.arange(nsx).reshape(N, len(self.soft_comp))
        self.isc = nX + nU + nsx + np.arange(nsc).reshape(N + 1, p) if self.soft_c else np.zeros((0, p), int)

        self._assemble(np.broadcast_to(A, (N, n, n)), np.broadcast_to(B, (N, n, m)))

        # Hessian (1/2 z'Hz) and the constant parts of q
        Hx = sp.block_diag([2 * G] * N + [2 * P])
        Hu = sp.block_diag([2 * E] * N)
        if rate is not None:
            Dm = sp.eye(N) - sp.eye(N, k=-1)
            Hu = Hu + 2 * sp.kron(Dm.T @ Dm, sp.csr_matrix(rate))
        Hs = 2 * self.slack_l2 * sp.eye(nsx + nsc)
        self.H = sp.block_diag([Hx, Hu, Hs], format="csc")
        self.H.eliminate_zeros()  # dense weight blocks would otherwise store their zeros (and slow OSQP down)
        self.H.sort_indices()
        self.H_triu = sp.triu(self.H, format="csc")
        self.q = np.zeros(nz)
        self.q[nX + nU :] = self.slack_l1
        self.q_version = 0  # bumped whenever q changes
        self.bounds_version = 0  # bumped whenever l/u change outside the x0 and c rows
        self.const = 0.0

        self.A_seq = np.broadcast_to(A, (N, n, n)).copy()
        self.B_seq = np.broadcast_to(B, (N, n, m)).copy()
        self.c_seq = np.zeros((N, n))
        self.C_seq = np.zeros((N + 1, p, n))
        self.D_seq = np.zeros((N, p, m))
        self.lb_seq = np.full((N + 1, p), -np.inf)
        self.ub_seq = np.full((N + 1, p), np.inf)
        self.matrix_version = 0  # bumped whenever A's values change
        self.x_ref = np.zeros((N + 1, n))
        self.u_ref = np.zeros((N, m))
        self.u_prev = np.zeros(m)
        self.refs_zero = True

    def _assemble(self, A_seq: np.ndarray, B_seq: np.ndarray) -> None:
        """Build the constraint matrix, bounds and value slots for the current sparsity pattern."""
        n, m, N, p = self.n, self.m, self.N, self.p
        x_min, x_max, u_min, u_max = self.x_min, self.x_max, self.u_min, self.u_max
        nz, nX, nU, nsx, nsc = self.nz, self.nX, self.nU, self.nsx, self.nsc
        rows, cols, vals = [], [], []
        lo, hi = [], []
        r = 0

        def add(rr, cc, vv):
            rows.append(np.asarray(rr, dtype=np.int64).ravel())
            cols.append(np.asarray(cc, dtype=np.int64).ravel())
            vals.append(np.asarray(vv, dtype=float).ravel())

        def block(r0, rws, cls, M, mask=None):
            """Block M at rows r0 + rws and columns cls (entries where ``mask``); returns its value slots."""
            start = sum(len(v) for v in vals)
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

        # 2. state box on x_1..x_N
        r_start = r
        for k in range(1, N + 1):
            for i in self.hard_comp:
                add([r], [self.ix[k, i]], [1.0])
                lo.append([x_min[i]])
                hi.append([x_max[i]])
                r += 1
            for j, i in enumerate(self.soft_comp):
                if np.isfinite(x_min[i]):
                    add([r, r], [self.ix[k, i], self.isx[k - 1, j]], [1.0, 1.0])
                    lo.append([x_min[i]])
                    hi.append([np.inf])
                    r += 1
                if np.isfinite(x_max[i]):
                    add([r, r], [self.ix[k, i], self.isx[k - 1, j]], [1.0, -1.0])
                    lo.append([-np.inf])
                    hi.append([x_max[i]])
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
                r += nuc
        self.rows_u = slice(r_start, r)

        # 4. polytopic rows
        r_start = r
        self.slot_C = np.zeros((N + 1, p * n), dtype=np.int64)
        self.slot_D = np.zeros((N, p * m), dtype=np.int64)
        self.c_lo_rows = np.zeros((N + 1, p), dtype=np.int64)
        self.c_hi_rows = np.zeros((N + 1, p), dtype=np.int64)
        if p:
            zC, zD = np.zeros((p, n)), np.zeros((p, m))
            reps = 2 if self.soft_c else 1
            for k in range(N + 1):
                for rep in range(reps):
                    slots_c = block(r, np.arange(p), self.ix[k], zC)
                    slots_d = block(r, np.arange(p), self.iu[k], zD) if k < N else None
                    if rep == 0:
                        self.slot_C[k] = slots_c
                        if k < N:
                            self.slot_D[k] = slots_d
                        self.c_lo_rows[k] = r + np.arange(p)
                        self.c_hi_rows[k] = r + np.arange(p)
                    else:
                        # second copy of the block: same values, for the upper row of a soft constraint
                        self._dup_C = getattr(self, "_dup_C", {})
                        self._dup_C[k] = (slots_c, slots_d)
                        self.c_hi_rows[k] = r + np.arange(p)
                    if self.soft_c:
                        sign = 1.0 if rep == 0 else -1.0
                        add(r + np.arange(p), self.isc[k], np.full(p, sign))
                    lo.append(np.full(p, -np.inf))
                    hi.append(np.full(p, np.inf))
                    r += p
        self.rows_c = slice(r_start, r)

        # 5. slack >= 0
        r_start = r
        ns = nsx + nsc
        if ns:
            add(r + np.arange(ns), nX + nU + np.arange(ns), np.ones(ns))
            lo.append(np.zeros(ns))
            hi.append(np.full(ns, np.inf))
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
        self.l0, self.u0 = self.l.copy(), self.u.copy()


    # -- updates -----------------------------------------------------------------------------------
    def set_x0(self, x0: np.ndarray) -> None:
        """Write the initial state into the equality rows.

        Parameters
        ----------
        x0 : numpy.ndarray, shape (n,)
            Initial state.
        """
        n = self.n
        self.l[:n] = x0
        self.u[:n] = x0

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
                l_now, u_now = self.l.copy(), self.u.copy()
                self._assemble(self.A_seq, self.B_seq)
                self.l[:], self.u[:] = l_now, u_now
                self.bounds_version += 1
                self._write_polytopic_values()
                self.structure_version += 1
            self.vals[self.slot_A] = -self.A_seq[:, self.mask_A]
            self.vals[self.slot_B] = -self.B_seq[:, self.mask_B]
            self._refresh_A()
        self.c_seq[...] = c_seq
        n = self.n
        self.l[n : self.n_eq] = self.c_seq.ravel()
        self.u[n : self.n_eq] = self.c_seq.ravel()

    def set_polytopic(self, C_seq, D_seq, lb_seq, ub_seq) -> None:
        """Set the polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k``.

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
            self._write_polytopic_values()
            self._refresh_A()
        self.lb_seq[...] = lb_seq
        self.ub_seq[...] = ub_seq
        self.bounds_version += 1
        if self.soft_c:
            self.l[self.c_lo_rows] = self.lb_seq
            self.u[self.c_hi_rows] = self.ub_seq
        else:
            self.l[self.c_lo_rows] = self.lb_seq
            self.u[self.c_lo_rows] = self.ub_seq

    def _write_polytopic_values(self) -> None:
        if self.p == 0:
            return
        self.vals[self.slot_C] = self.C_seq.reshape(self.N + 1, -1)
        self.vals[self.slot_D] = self.D_seq.reshape(self.N, -1)
        if self.soft_c:
            for k, (sc, sd) in self._dup_C.items():
                self.vals[sc] = self.C_seq[k].ravel()
                if sd is not None:
                    self.vals[sd] = self.D_seq[k].ravel()

    def _refresh_A(self) -> None:
        self.A.data[:] = self.vals[self.perm]
        self.matrix_version += 1

    def set_refs(self, x_ref: np.ndarray, u_ref: np.ndarray, u_prev: np.ndarray) -> None:
        """Set the references and the previous input; rebuild ``q`` and the constant of the cost.

        Parameters
        ----------
        x_ref : numpy.ndarray, shape (N+1, n)
            State reference.
        u_ref : numpy.ndarray, shape (N, m)
            Input reference.
        u_prev : numpy.ndarray, shape (m,)
            Previous input (used by the rate penalty).
        """
        self.x_ref, self.u_ref, self.u_prev = x_ref, u_ref, u_prev
        N, nX, nU = self.N, self.nX, self.nU
        qx = -2.0 * (x_ref[:N] @ self.G)
        qN = -2.0 * (self.P @ x_ref[N])
        qu = -2.0 * (u_ref @ self.E)
        const = float(np.einsum("ki,ij,kj->", x_ref[:N], self.G, x_ref[:N]) + x_ref[N] @ self.P @ x_ref[N])
        const += float(np.einsum("ki,ij,kj->", u_ref, self.E, u_ref))
        if self.rate is not None:
            qu = qu.copy()
            qu[0] -= 2.0 * (self.rate @ u_prev)
            const += float(u_prev @ self.rate @ u_prev)
        self.q[: N * self.n] = qx.ravel()
        self.q[N * self.n : nX] = qN
        self.q[nX : nX + nU] = qu.ravel()
        self.const = const
        self.refs_zero = False
        self.q_version += 1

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
