"""QP backends: OSQP (sparse, set up once), DAQP (condensed dense) and CasADi's conic interface.

Each backend takes a :class:`linear_mpc.qp.QPData` at construction and exposes ``solve() -> Outcome``,
``reset()`` and ``warm_start(z)``. They read the current vectors (and, when ``QPData.matrix_version`` moved, the
matrix values) from the ``QPData`` on every call.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla

from linear_mpc.qp import QPData

__all__ = ["Outcome", "OSQPBackend", "DAQPBackend", "CasadiBackend", "make_backend", "resolve_options", "SOLVERS",
           "OSQP_DEFAULTS", "PRESETS", "STATUSES", "RECOVERIES"]

SOLVERS = ("osqp", "daqp", "casadi")

#: OSQP settings used by default. Without polishing (a second, direct solve per step) and with eps_abs = eps_rel =
#: 1e-9: the plans agree with an exact solve to 1e-4 on the test suite's problems, including near-degenerate and
#: successive-linearisation ones where a polished eps = 1e-6 solve falls back on the unpolished ADMM iterate when
#: polishing fails (1.3e-3 off on python-control's steering example); OSQP's own eps = 1e-3 is far too loose. 1e-9,
#: not 1e-8: on the gym cart-pole's invariant-set edge problem (tests/test_solver_edges.py, 200 starts x 25 steps)
#: eps 1e-8 left 34 of 5000 first inputs beyond 1e-5 of Clarabel's (worst 8.6e-5), 1e-9 none (worst 8.5e-6), at
#: 0.98-1.02x the step's time on the quadcopter, the double integrator and the chain of masses (polishing instead
#: also met it, at 1.24-1.84x); on the near-degenerate cart-pole with its invariant terminal set the ADMM needs more
#: iterations (benchmarks/mpc_solvers.py: 7.1 ms a step, 2.5e-7 in u_0, where eps 1e-8 took 2.5 ms for 2.3e-6; DAQP
#: 0.01 ms exact). On the OSQP documentation's quadcopter the backend costs 0.76-0.90x the documented raw loop.
OSQP_DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-9,
    "eps_rel": 1e-9,
    "eps_prim_inf": 1e-9,
    "eps_dual_inf": 1e-9,
    "max_iter": 40000,
    "polishing": False,
    "warm_starting": True,
    "verbose": False,
    # OSQP's default (0) adapts rho on a schedule measured in seconds (a fraction of the set-up time), so two
    # identical solves can take different iterates: a fixed interval keeps "same input, same plan" exact.
    "adaptive_rho_interval": 100,
}

#: Named setting presets per backend (``solver_options="strict"``); a dict of settings is merged over "default".
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "osqp": {
        "default": OSQP_DEFAULTS,
        "strict": {**OSQP_DEFAULTS, "eps_abs": 1e-10, "eps_rel": 1e-10, "eps_prim_inf": 1e-11,
                   "eps_dual_inf": 1e-11, "max_iter": 200000, "polishing": True, "polish_refine_iter": 10},
    },
    "daqp": {
        # DAQP's own primal tolerance 1e-6, on condensed rows scaled to unit norm (DAQPBackend): a distance of 1e-6
        # in the inputs on every row. On the unscaled rows it left a row of the cart-pole's invariant set violated by
        # 6.2e-7 and u_0 2.1e-3 from Clarabel's (tests/test_solver_edges.py, 200 starts; scaled: 0 of 5000 steps
        # beyond 1e-5). Not 1e-9: at 1e-9 the safety filter riding its bounds (benchmarks/safety_filter.py, push
        # scenario) was declared infeasible where a relaxed problem meets every bound to 1e-6
        "default": {},
        "strict": {"primal_tol": 1e-9, "iter_limit": 100000},
    },
    "casadi": {
        "default": {},
        "strict": {"osqp": {"eps_abs": 1e-11, "eps_rel": 1e-11, "max_iter": 400000}},
    },
}

#: Status vocabulary of :class:`Outcome` / :class:`linear_mpc.MPCResult` on every backend (the solver's own text
#: is kept in ``solver_status``).
STATUSES = ("optimal", "infeasible", "iteration limit", "failed")

#: Recovery paths (:attr:`Outcome.path`, ``MPCResult.path``) after a solve that stopped without a solution on a
#: problem not found infeasible ("solved inaccurate", an iteration limit, numerical trouble): first the same solve
#: from a fresh set-up ("cold retry", when the failed one was warm-started), then the QP solved exactly by the
#: dense active-set solver DAQP on the same data, cold ("active-set fallback"; OSQP and CasADi). The normal paths
#: are "warm" and "cold".
RECOVERIES = ("cold retry", "active-set fallback")

#: With the exact fallback at hand (:meth:`ActiveSetFallback.fits`), an ADMM solve (OSQP, CasADi's osqp plugin) gets
#: at most this many iterations (or its own ``max_iter`` when lower), and a warm-started solve that stops goes to the
#: fallback first (the cold retry only if DAQP does not answer). ADMM that needs thousands of iterations is crawling
#: on an ill-conditioned problem, where the active set answers exactly in a few dense solves. On the cart-pole's
#: invariant-set edge problem (tests/test_solver_edges.py, 40 starts x 25 steps; wall clock, loaded 2-core machine,
#: 2026-12-25) the stalled steps had run to the limit twice (warm, then cold) before DAQP answered: OSQP p99 474 ms,
#: worst step 672 ms; CasADi p99 772 ms, worst 1578 ms.
ADMM_ITERATIONS_WITH_FALLBACK = 5000


def resolve_options(backend: str, options: Any) -> dict[str, Any]:
    """The settings for ``backend`` from ``solver_options``: None, a preset name or a dict over the default.

    Parameters
    ----------
    backend : {"osqp", "daqp", "casadi"}
        Backend name.
    options : None, str or dict
        A preset name (:data:`PRESETS`) or settings merged over the default preset.

    Returns
    -------
    dict
        The settings (a fresh dict).

    Raises
    ------
    ValueError
        An unknown preset name or a value that is neither None, a str nor a dict.
    """
    presets = PRESETS[backend]
    if options is None:
        return _copy(presets["default"])
    if isinstance(options, str):
        if options not in presets:
            raise ValueError(f"solver_options must be a dict of {backend} settings or a preset name, one of "
                             f"{sorted(presets)}, got {options!r}")
        return _copy(presets[options])
    if not isinstance(options, dict):
        raise ValueError(f"solver_options must be None, a preset name {sorted(presets)} or a dict, got "
                         f"{type(options).__name__}")
    out = _copy(presets["default"])
    for k, v in options.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def _copy(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}


def _check_names(backend: str, given: Any, valid: Any) -> None:
    bad = sorted(set(given) - set(valid))
    if bad:
        raise ValueError(f"solver_options has unknown {backend} settings {bad}; valid settings: {sorted(valid)} "
                         f"(or a preset name, one of {sorted(PRESETS[backend])})")


def osqp_setting_names() -> list[str]:
    """The setting names OSQP accepts (from ``osqp``'s own settings struct).

    Returns
    -------
    list of str
    """
    import osqp

    ext = osqp.OSQP().ext
    return sorted({k for k in ext.OSQPSettings.__dict__ if not k.startswith("_")} | {"linsys_solver",
                                                                                      "cg_preconditioner"})


class Outcome:
    """What a backend returns from one solve.

    Attributes
    ----------
    z : numpy.ndarray or None
        The stacked solution (None unless ``kind == "optimal"``); computed when first read where the backend
        solves a smaller problem (DAQP expands the states from the inputs only then).
    kind : str
        One of :data:`STATUSES`: ``"optimal"``, ``"infeasible"``, ``"iteration limit"`` or ``"failed"``.
    status : str
        The solver's own status text.
    iterations : int or None
        Solver iterations (None where the solver does not report them, e.g. CasADi's osqp plugin).
    u0 : numpy.ndarray or None
        The first planned input (a read-only view where it is one; None unless optimal).
    path : str
        Which path answered (``"warm"``, ``"cold"``, or a recovery of :data:`RECOVERIES`).
    inputs : numpy.ndarray or None
        The planned inputs ``u_0 .. u_{N-1}`` stacked, where the backend has them without expanding ``z`` (DAQP
        without pre-stabilisation); else None (read them from ``z``).
    """

    __slots__ = ("_z", "_expand", "kind", "status", "iterations", "u0", "path", "inputs")

    def __init__(self, z: np.ndarray | None, kind: str, status: str, iterations: int | None,
                 u0: np.ndarray | None = None, expand: Any = None, path: str = "warm",
                 inputs: np.ndarray | None = None) -> None:
        self._z, self._expand = z, expand
        self.kind, self.status, self.iterations, self.u0, self.path = kind, status, iterations, u0, path
        self.inputs = inputs

    @property
    def z(self) -> np.ndarray | None:
        """The stacked solution ``[x, u, slacks]`` (expanded on first read)."""
        if self._z is None and self._expand is not None:
            e = self._expand  # a callable, or (function, *arguments)
            self._z = e[0](*e[1:]) if isinstance(e, tuple) else e()
            self._expand = None
        return self._z

    def __repr__(self) -> str:
        return f"Outcome(kind={self.kind!r}, status={self.status!r}, iterations={self.iterations}, path={self.path!r})"


class ActiveSetFallback:
    """The stated recovery of the sparse backends: the same QP solved exactly by DAQP's dense active set, cold.

    Used after a solve (and its cold retry) stopped without a solution on a problem not found infeasible; DAQP
    condenses the problem when first needed (and again after a change of the matrices).

    Parameters
    ----------
    qp : QPData
        The problem data (shared with the backend that failed).
    """

    #: The largest dense problem the fallback condenses (entries of its dense matrices, about 8 bytes each):
    #: beyond it the failure is reported as it is.
    MAX_ENTRIES = 4_000_000

    def __init__(self, qp: QPData) -> None:
        self.qp = qp
        self._daqp: DAQPBackend | None = None
        self._loose: DAQPBackend | None = None  # DAQP at its own tolerance, second opinion on an "infeasible"
        self._structure = -1
        self._left = 0  # solves still handed over to DAQP (see hand_over)
        self._armed_at: tuple[int, int] = (-1, -1)

    def fits(self) -> bool:
        """Whether the condensed dense problem is small enough for the fallback (:attr:`MAX_ENTRIES`).

        Returns
        -------
        bool
        """
        qp = self.qp
        nW = qp.nz - qp.nX
        return nW * (nW + qp.n_con - qp.n_eq) + qp.nX * (qp.nX + qp.nz) <= self.MAX_ENTRIES

    def hand_over(self) -> Outcome | None:
        """DAQP's answer while a hand-over lasts, else None (the backend solves).

        After the fallback answered a stalled (or crawling) ADMM solve, the next ``N - 1`` solves go to DAQP
        directly while the QP's matrices stay the same (an LTV or structure change ends it): where ADMM stalled once
        its next solves, started cold, tend to stall too, each after its full iteration budget (the cart-pole's
        invariant-set edge problem), while DAQP answers them exactly in microseconds. Then ADMM solves again.

        Returns
        -------
        Outcome or None
        """
        if not self._left:
            return None
        qp = self.qp
        if self._armed_at != (qp.matrix_version, qp.structure_version):
            self._left = 0
            return None
        self._left -= 1
        out = self._answer(Outcome(None, "iteration limit", "handed over: ADMM stalled on an earlier solve", 0,
                                   path="active-set fallback"))
        if out.kind not in ("optimal", "infeasible"):
            self._left = 0  # DAQP did not answer: back to the backend
            return None
        return out

    def cancel(self) -> None:
        """End a hand-over (a reset controller starts as a fresh one)."""
        self._left = 0

    def solve(self, failed: Outcome) -> Outcome:
        """Solve the current QP with DAQP; ``failed`` is the first solver's outcome. An optimal answer starts a
        hand-over (:meth:`hand_over`).

        Parameters
        ----------
        failed : Outcome
            The failed outcome (its status and iterations are kept in the answer's status text).

        Returns
        -------
        Outcome
            DAQP's optimal answer with ``path="active-set fallback"``; DAQP's infeasible verdict; or ``failed``
            when DAQP does not solve it either.
        """
        out = self._answer(failed)
        if out.kind == "optimal":
            qp = self.qp
            self._left = max(0, qp.N - 1)
            self._armed_at = (qp.matrix_version, qp.structure_version)
        return out

    def _answer(self, failed: Outcome) -> Outcome:
        """:meth:`solve` without starting a hand-over (its parameters and result)."""
        qp = self.qp
        if not self.fits():
            return failed
        try:
            if self._daqp is None or self._structure != qp.structure_version:
                # primal tolerance 1e-9 on the unit-norm rows of the condensed problem (the DAQP backend's default
                # is 1e-6 on the same rows)
                self._daqp = DAQPBackend(qp, {"warm_start": False, "primal_tol": 1e-9})
                self._loose = None
                self._structure = qp.structure_version
            out = self._daqp.solve()
            if out.kind != "optimal":
                # at 1e-9 DAQP can call a problem whose rows can be met to 1e-6 but not to 1e-9 infeasible, or stop
                # with an undocumented exit flag 4 (a safety filter riding its tightened bounds,
                # benchmarks/safety_filter.py's cart-pole push on OSQP with retry=None): its own tolerance 1e-6
                # answers then, as the DAQP backend would; its verdict stands when it is infeasible too
                if self._loose is None:
                    self._loose = DAQPBackend(qp, {"warm_start": False})
                loose = self._loose.solve()
                if loose.kind in ("optimal", "infeasible"):
                    out = loose
        except (ValueError, np.linalg.LinAlgError):  # e.g. a singular condensed Hessian: no second opinion
            return failed
        if out.kind == "optimal":
            out.status = f"{failed.status} ({failed.iterations} iterations), then DAQP: {out.status}"
            out.path = "active-set fallback"
            return out
        if out.kind == "infeasible":  # the diagnosis names the bound; the status stays the first solver's
            failed.kind = "infeasible"
            failed.path = "active-set fallback"
            return failed
        return failed


class OSQPBackend:
    """Sparse QP on OSQP: set up once; per solve update ``q, l, u`` (and ``Ax`` after an LTV change); warm start.

    Parameters
    ----------
    qp : QPData
        The problem data.
    options : None, str or dict, optional
        A preset name (``"default"``, ``"strict"``: eps 1e-10 with polishing) or OSQP settings merged over
        :data:`OSQP_DEFAULTS`; unknown setting names raise ValueError listing the valid ones.
    """

    name = "osqp"

    def __init__(self, qp: QPData, options: Any = None) -> None:
        import osqp

        self.qp = qp
        self.settings = resolve_options("osqp", options)
        _check_names("osqp", self.settings, osqp_setting_names())
        self._osqp = osqp
        self._exact = ActiveSetFallback(qp)
        self._setup()
        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self._infeasible = (
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
        )
        self._max_iter = osqp.SolverStatus.OSQP_MAX_ITER_REACHED
        self._slow = int(self.settings.get("max_iter", 4000)) // 4

    def _setup(self) -> None:
        qp = self.qp
        self.prob = self._osqp.OSQP()
        settings = self.settings
        self._fallback_first = self._exact.fits()  # (the problem's size: again at each set-up)
        if self._fallback_first:
            limit = int(settings.get("max_iter", 4000))
            settings = {**settings, "max_iter": min(limit, ADMM_ITERATIONS_WITH_FALLBACK)}
        self.prob.setup(qp.H_triu, qp.q, qp.A, qp.l, qp.u, **settings)
        self._version = qp.matrix_version
        self._structure = qp.structure_version
        self._q_version = qp.q_version
        self._pristine = True  # set up and not solved since
        self._stale = False  # reset() asks the next solve to start afresh
        # l and u as OSQP takes them (clipped to +-OSQP_INFTY, as its update() does), refreshed in full when the
        # bounds or the affine term change, else only the x0 rows are written
        inf = float(self.prob.constant("OSQP_INFTY"))
        self._inf = inf
        self._lc = np.maximum(qp.l, -inf)
        self._uc = np.minimum(qp.u, inf)
        self._vec_key = (qp.bounds_version, qp.c_version, qp.structure_version)
        # the extension's vector update (osqp >= 1.0): what OSQP.update(q=, l=, u=) calls after clipping, without
        # its per-call copies; None on an osqp without it (the public update is used then)
        self._update_vec = getattr(getattr(self.prob, "_solver", None), "update_data_vec", None)
        self._iu0 = qp.nX
        self._x0_rows = (qp.l0, qp.u0, self._lc[: qp.n], self._uc[: qp.n])  # views: the rows a step rewrites

    def _push_vectors(self, with_q: bool) -> None:
        """Hand OSQP the current ``l, u`` (and ``q``): the x0 rows only, unless the bounds or ``c`` changed."""
        qp = self.qp
        key = (qp.bounds_version, qp.c_version, qp.structure_version)
        if key != self._vec_key:
            np.maximum(qp.l, -self._inf, out=self._lc)
            np.minimum(qp.u, self._inf, out=self._uc)
            self._vec_key = key
        else:
            l0, u0, lc0, uc0 = self._x0_rows
            np.copyto(lc0, l0)
            np.copyto(uc0, u0)
        if self._update_vec is not None:
            self._update_vec(q=qp.q if with_q else None, l=self._lc, u=self._uc)
        elif with_q:
            self.prob.update(q=qp.q, l=self._lc, u=self._uc)
        else:
            self.prob.update(l=self._lc, u=self._uc)

    def _run(self) -> tuple[Any, int]:
        res = self.prob.solve(raise_error=False)
        self._pristine = False
        return res, int(res.info.iter)

    def solve(self) -> Outcome:
        """Update the vectors (and matrix values when changed), solve, and classify the status.

        OSQP scales the problem once, with the data it is set up with (the matrices and q), and adapts its step
        size as it solves. So the first solve after a set-up or a :meth:`reset` sets OSQP up on the data it
        solves: a reset controller then repeats a fresh one bit for bit (same input, same plan).
        """
        handed = self._exact.hand_over()
        if handed is not None:
            return handed
        qp = self.qp
        changed = qp.matrix_version != self._version or qp.q_version != self._q_version
        if self._stale or (self._pristine and changed) or qp.structure_version != self._structure:
            self._setup()
        if qp.matrix_version != self._version:
            self.prob.update(Ax=qp.A.data)
            self._version = qp.matrix_version
        with_q = qp.q_version != self._q_version
        self._q_version = qp.q_version
        self._push_vectors(with_q)
        warm = not self._pristine
        res, iters = self._run()
        path = "warm" if warm else "cold"
        sv = res.info.status_val
        stalled = sv != self._solved and sv not in self._infeasible
        if stalled and warm and self._fallback_first:  # the exact answer first (ADMM_ITERATIONS_WITH_FALLBACK)
            kind = "iteration limit" if sv == self._max_iter else "failed"
            out = self._exact.solve(Outcome(None, kind, res.info.status, iters, path=path))
            if out.kind in ("optimal", "infeasible"):
                self._stale = True  # the workspace holds the stalled iterate: the next solve starts afresh
                return out
        if stalled and warm:
            # A warm start (iterates and rho adapted on earlier data) can stall ADMM where a fresh set-up on the
            # same data converges (OSQP 1.1.3, the soft-bounded double integrator of
            # tests/test_linear_mpc_errors.py at x0 = [0.726, 1.166] after 8 other solves: max_iter warm,
            # optimal cold; the cart-pole with the invariant terminal set of tests/test_solver_edges.py: "solved
            # inaccurate" warm): one cold retry, so the answer does not depend on what was solved before.
            self._setup()
            res, more = self._run()
            iters += more
            path = "cold retry"
        info = res.info
        if info.status_val == self._solved:
            x = res.x
            out = Outcome(x, "optimal", info.status, iters, x[self._iu0 : self._iu0 + qp.m], path=path)
            if iters > self._slow and self._exact.fits():
                # ADMM that needs more than a quarter of its iteration limit is crawling on an ill-conditioned
                # problem, where residuals at eps do not bound the error of the plan (the cart-pole with the
                # invariant terminal set of tests/test_solver_edges.py: 4.5e-5 off in u_0 after 24000+
                # iterations): the active set answers instead (a few dense solves, far cheaper than the ADMM)
                out.status = f"solved after {iters} iterations (slow convergence)"
                checked = self._exact.solve(out)
                if checked.kind == "optimal":
                    return checked
                out.status = info.status
            return out
        kind = ("infeasible" if info.status_val in self._infeasible else
                "iteration limit" if info.status_val == self._max_iter else "failed")
        out = Outcome(None, kind, info.status, iters, path=path)
        if kind != "infeasible":
            self._stale = True  # the workspace holds the stalled iterate: the next solve starts afresh
            return self._exact.solve(out)
        return out

    def reset(self) -> None:
        """Forget what earlier solves left (warm start, adapted rho, scaling, a hand-over to DAQP): the next solve
        starts afresh."""
        self._stale = not self._pristine
        self._exact.cancel()

    def warm_start(self, z: np.ndarray) -> bool:
        """Start the next solve from the primal point ``z`` (OSQP's ``warm_start(x=z)``).

        Ignored when the next solve starts afresh anyway (after a set-up, :meth:`reset` or a stall): a fresh
        set-up repeats a fresh controller bit for bit.

        Parameters
        ----------
        z : numpy.ndarray, shape (nz,)
            The stacked point ``[x, u, slacks]``.

        Returns
        -------
        bool
            Whether the point was handed to OSQP.
        """
        if self._pristine or self._stale:
            return False
        self.prob.warm_start(x=z)
        return True


_DAQP_FLAGS = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial active set",
}


def _daqp_updates_in_place() -> bool:
    """Whether a ``daqp.Model`` set up with contiguous float64 arrays reads them in place (daqp 0.11's binding
    keeps views of them): then ``update(f=, bupper=)`` after writing ``blower`` in place uses the new ``blower``.
    Checked once on a two-variable problem."""
    import daqp

    buf = np.array([1.0, 1.0, 1.0, 1.0, -1.0, -1.0])  # f | bupper | blower
    model = daqp.Model()
    model.setup(np.eye(2), buf[:2], np.zeros((0, 2)), buf[2:4], buf[4:], np.zeros(2, dtype=np.int32))
    model.solve()  # x = -f = (-1, -1), at the lower bounds
    buf[4:] = -0.5
    model.update(f=buf[:2], bupper=buf[2:4])
    x = model.solve()[0]
    return bool(np.allclose(x, -0.5))


#: Whether the daqp binding updates in place (:func:`_daqp_updates_in_place`), and whether that was checked yet
#: (at the first DAQP backend).
_DAQP_IN_PLACE = [False]
_DAQP_CHECKED = [False]


class DAQPBackend:
    """Condensed dense QP on DAQP: the states are eliminated, ``x = X0(x0, c) + M w`` with ``w = [u, slacks]``.

    For an LTI problem the condensed Hessian and constraint matrices are computed once (and one DAQP workspace
    is set up); per solve only the linear term and the bounds are formed (a few small matrix-vector products)
    and updated in the workspace. After a change of
    matrix values (LTV, time-varying polytopic rows) the problem is condensed again.

    An open-loop unstable model makes the condensed Hessian ill-conditioned (it grows like
    ``rho(A)^(2N)``); the backend then condenses the *pre-stabilised* problem ``u_k = -K x_k + v_k`` with
    ``K`` the LQR gain of the nominal ``(A, B, G + 1e-6 I, E)``, which is exact (a change of variables) and
    well conditioned; the input bounds become general rows.

    Parameters
    ----------
    qp : QPData
        The problem data.
    options : None, str or dict, optional
        A preset name (``"default"``, ``"strict"``) or DAQP settings (``daqp.Model().settings`` names, e.g.
        ``primal_tol``, ``iter_limit``), plus ``prestabilize``: ``"auto"`` (default: when the spectral radius of
        ``A`` exceeds 1), True or False; and ``warm_start`` (default True: one ``daqp.Model`` workspace is set up
        and only ``f`` and the bounds are updated per solve, starting from the last active set). Unknown names
        raise ValueError listing the valid ones.

    Notes
    -----
    DAQP reports an infeasibility it detects while setting up or updating the workspace through the exit flag
    of ``setup``/``update`` (the solve that follows would return the *previous* solution as optimal): the
    backend checks both flags, so a warm workspace never reports "optimal" for an infeasible problem, and a cold
    one never reaches ``solve`` without a set-up model.
    """

    name = "daqp"

    def __init__(self, qp: QPData, options: Any = None) -> None:
        import daqp

        self._daqp = daqp
        self.qp = qp
        if not _DAQP_CHECKED[0]:
            _DAQP_IN_PLACE[0] = _daqp_updates_in_place()
            _DAQP_CHECKED[0] = True
        self.options = resolve_options("daqp", options)
        _check_names("daqp", self.options, list(daqp.Model().settings) + ["prestabilize", "warm_start"])
        pre = self.options.pop("prestabilize", "auto")
        self.warm = bool(self.options.pop("warm_start", True))
        if pre not in ("auto", True, False):
            raise ValueError(f"solver_options['prestabilize'] must be 'auto', True or False, got {pre!r}")
        A0, B0 = qp.A_seq[0], qp.B_seq[0]
        if pre == "auto":
            pre = bool(np.max(np.abs(np.linalg.eigvals(A0))) > 1.0 + 1e-9)
        self.K = self._lqr_gain(A0, B0) if pre else None
        nX, nz = qp.nX, qp.nz
        self.nW = nz - nX
        rx = np.arange(qp.rows_x.start, qp.rows_x.stop)
        ru = np.arange(qp.rows_u.start, qp.rows_u.stop)
        rc = np.arange(qp.rows_c.start, qp.rows_c.stop)
        ry = np.arange(qp.rows_y.start, qp.rows_y.stop)
        rt = np.arange(qp.rows_t.start, qp.rows_t.stop)
        lw = np.full(self.nW, -np.inf)
        uw = np.full(self.nW, np.inf)
        lw[qp.nU :] = 0.0  # slacks >= 0
        if self.K is None:
            # simple bounds on w: inputs (box) and slacks
            self.g_rows = np.r_[rx, rc, ry, rt]
            iu = qp.iu[:, qp.u_comp] - nX
            lw[iu] = np.broadcast_to(qp.u_min[qp.u_comp], iu.shape)
            uw[iu] = np.broadcast_to(qp.u_max[qp.u_comp], iu.shape)
        else:
            self.g_rows = np.r_[rx, ru, rc, ry, rt]
        self.lw, self.uw = lw, uw
        self.sense = np.zeros(self.nW + len(self.g_rows), dtype=np.int32)
        self._condense()

    @staticmethod
    def _lqr_gain(A: np.ndarray, B: np.ndarray) -> np.ndarray | None:
        n, m = B.shape
        try:
            X = sla.solve_discrete_are(A, B, np.eye(n), np.eye(m))
        except (np.linalg.LinAlgError, ValueError):
            return None
        return np.linalg.solve(np.eye(m) + B.T @ X @ B, B.T @ X @ A)

    def _condense(self) -> None:
        import scipy.sparse as sps

        qp = self.qp
        nX, n_eq, n, N = qp.nX, qp.n_eq, qp.n, qp.N
        A, H = qp.A, qp.H
        if self.K is not None:
            # z = Tz z', z' = [X, V, S]: U = V - Kbar X
            rows = qp.iu.reshape(N, qp.m, 1).repeat(n, axis=2)
            cols = qp.ix[:N].reshape(N, 1, n).repeat(qp.m, axis=1)
            vals = -np.broadcast_to(self.K, (N, qp.m, n))
            Tz = sps.eye(qp.nz, format="csc") + sps.csc_matrix(
                (vals.ravel(), (rows.ravel(), cols.ravel())), shape=(qp.nz, qp.nz)
            )
            A = (A @ Tz).tocsr()
            H = (Tz.T @ H @ Tz).tocsc()
        Aeq = A[:n_eq].toarray()
        T = sla.solve_triangular(Aeq[:, :nX], np.eye(nX), lower=True, unit_diagonal=True)
        M = -T @ Aeq[:, nX:]
        Hd = H.toarray()
        HXX, HXW, HWW = Hd[:nX, :nX], Hd[:nX, nX:], Hd[nX:, nX:]
        Ag = A[self.g_rows].toarray()
        AgX, AgW = Ag[:, :nX], Ag[:, nX:]
        self.T0, self.Tc = np.ascontiguousarray(T[:, :n]), np.ascontiguousarray(T[:, n:])
        self.M = M
        self.Mt = np.ascontiguousarray(M.T)
        self.Kx = np.ascontiguousarray(self.Mt @ HXX + HXW.T)
        Hc = self.Kx @ M + self.Mt @ HXW + HWW
        self.Hc = np.ascontiguousarray(0.5 * (Hc + Hc.T))
        Ac = AgX @ M + AgW
        # each general row scaled to unit norm in w (its bounds with it: the same constraint): DAQP's primal
        # tolerance is then a distance in w on every row. Unscaled, a state row at stage 1 of a fast-sampled model
        # has a norm of ~B (2e-4 on the cart-pole at 0.02 s), so a violation within the tolerance 1e-6 was a
        # distance of 5e-3 (u_0 2.1e-3 from Clarabel's on tests/test_solver_edges.py's invariant-set problem)
        norms = np.linalg.norm(Ac, axis=1)
        self.row_scale = np.where(norms > 1e-12, 1.0 / np.where(norms > 1e-12, norms, 1.0), 1.0)
        self.Ac = np.ascontiguousarray(Ac * self.row_scale[:, None])
        O = (AgX @ T) * self.row_scale[:, None]
        self.O0, self.Oc = np.ascontiguousarray(O[:, :n]), np.ascontiguousarray(O[:, n:])
        self.F0, self.Fc = self.Kx @ self.T0, self.Kx @ self.Tc
        # the step's data [f | bupper | blower] is affine in x0 (and c, u_prev): one product with W0 (x0), Wc (c)
        # and Wp (u_prev) and one sum with the constant part, in one preallocated buffer; the simple-bound rows
        # of bupper/blower do not depend on the state
        nW, ng = self.nW, len(self.g_rows)
        nb = nW + ng
        self._sl_f, self._sl_u, self._sl_l = slice(0, nW), slice(nW, nW + nb), slice(nW + nb, nW + 2 * nb)

        def stack(F, O):
            Z = np.zeros((nW, F.shape[1]))
            return np.ascontiguousarray(np.vstack([F, Z, -O, Z, -O]))

        # W0's last column holds the constant part (written by _refresh_constants) and multiplies the 1 after x0 in
        # _xa: one product forms the step's data, no separate sum (the sum is a numpy call of its own, ~0.3 us)
        self.W0 = np.ascontiguousarray(np.hstack([stack(self.F0, self.O0), np.zeros((nW + 2 * nb, 1))]))
        self._xa = np.zeros(n + 1)
        self._xa[n] = 1.0
        self._xn = self._xa[:n]
        self.Wc = stack(self.Fc, self.Oc)
        self.Wp = None
        if qp.rate is not None:
            # f depends on u_prev through q's u_0 part, dq = -2 R_d u_prev; the bounds do not
            dq = np.zeros((qp.nz, qp.m))
            dq[nX : nX + qp.m] = -2.0 * qp.rate
            Fp = np.column_stack([self._f_of_q(dq[:, j]) for j in range(qp.m)])
            self.Wp = np.ascontiguousarray(np.vstack([Fp, np.zeros((2 * nb, qp.m))]))
        self._Fl = None  # f's part of the per-solve linear term on the inputs (formed when first used)
        self._buf = np.zeros(nW + 2 * nb)
        self._f, self._bu, self._bl = self._buf[self._sl_f], self._buf[self._sl_u], self._buf[self._sl_l]
        self._fU = self._f[: qp.nU]
        self._version = qp.matrix_version
        self._model = None  # a daqp.Model is set up at the next solve
        self._cache_key = None

    def _f_of_q(self, q: np.ndarray) -> np.ndarray:
        """The condensed linear term's part from ``q``: ``Mt qX' + q_W`` (``qX'`` with the pre-stabilising change)."""
        qp = self.qp
        nX = qp.nX
        qX = q[:nX]
        if self.K is not None:
            qX = qX.copy()
            qX[: qp.N * qp.n] -= (q[nX : nX + qp.nU].reshape(qp.N, qp.m) @ self.K).ravel()
        return self.Mt @ qX + q[nX:]

    def _refresh_constants(self) -> None:
        """The step's constant part, from the references (q), the bounds and the matrices."""
        qp = self.qp
        f_const = self._f_of_q(qp.q)
        if self.Wp is not None:
            f_const = f_const - self.Wp[self._sl_f] @ qp.u_prev  # q holds the current u_prev term: kept apart
        if qp.ulin_on:
            f_const = f_const - self._f_of_ulin(qp.u_lin)  # and the per-solve linear term
        g, sc = self.g_rows, self.row_scale
        self.W0[:, -1] = np.concatenate((f_const, self.uw, sc * qp.u[g], self.lw, sc * qp.l[g]))
        self._cache_key = (qp.q_version - qp.uprev_version - qp.ulin_version, qp.bounds_version, self._version)

    def _f_of_ulin(self, l: np.ndarray) -> np.ndarray:
        """The condensed linear term's part from the per-solve linear term ``l`` on the inputs."""
        if self.K is None:  # f's input part is q's input part itself
            out = np.zeros(self.nW)
            out[: self.qp.nU] = l
            return out
        if self._Fl is None:
            qp = self.qp
            dq = np.zeros((qp.nz, qp.nU))
            dq[qp.nX : qp.nX + qp.nU] = np.eye(qp.nU)
            self._Fl = np.ascontiguousarray(np.column_stack([self._f_of_q(dq[:, j]) for j in range(qp.nU)]))
        return self._Fl @ l

    def solve(self) -> Outcome:
        """Form the condensed linear term and bounds, solve with DAQP; the states are expanded when read."""
        qp = self.qp
        if qp.matrix_version != self._version:
            self._condense()
        if (qp.q_version - qp.uprev_version - qp.ulin_version, qp.bounds_version, self._version) != self._cache_key:
            self._refresh_constants()
        x0 = self._xn
        x0[...] = qp.l0
        buf = self._buf
        np.dot(self.W0, self._xa, out=buf)
        c = None
        if qp.c_nonzero:
            c = qp.l[qp.n : qp.n_eq].copy()
            buf += self.Wc @ c
        if self.Wp is not None:
            buf += self.Wp @ qp.u_prev
        if qp.ulin_on:
            if self.K is None:
                self._fU += qp.u_lin
            else:
                self._f_of_ulin(qp.u_lin)  # forms F once
                self._f += self._Fl @ qp.u_lin
        if self._model is None or not self.warm:
            self._model = self._daqp.Model()
            if self.options:
                self._model.settings = self.options
            pre = self._model.setup(self.Hc, self._f, self.Ac, self._bu, self._bl, self.sense)
            pre = pre[0] if isinstance(pre, tuple) else pre
            path = "cold"
        elif _DAQP_IN_PLACE[0]:
            # the workspace reads f and the bounds from this backend's buffers (set up with them, no copy): f and
            # bupper name what changed (blower shares bupper's flag); keeps the last active set
            pre = self._model.update(None, self._f, None, self._bu)  # (H, f, A, bupper): positional, a little faster
            path = "warm"
        else:
            pre = self._model.update(f=self._f, bupper=self._bu, blower=self._bl)
            path = "warm"
        if pre is not None and pre < 0:
            # infeasibility (or bad data) detected while setting up / updating: solve() would return the last
            # solution, or raise on a model that was never set up
            self._model = None
            return Outcome(None, "infeasible" if pre == -1 else "failed",
                           _DAQP_FLAGS.get(int(pre), f"exitflag {pre}") + " (detected at set-up)", 0, path=path)
        w, fval, flag, info = self._model.solve()
        if flag == 1 or flag == 2:
            K = self.K
            u0 = w[: qp.m] if K is None else w[: qp.m] - x0 @ K.T  # x_0 = x0 exactly (T's first rows: identity)
            return Outcome(None, "optimal", _DAQP_FLAGS[flag], info["iterations"], u0,
                           (self._expand_z, self.T0, self.Tc, self.M, K, x0.copy(), c, w), path,
                           w[: qp.nU] if K is None else None)
        self._model = None  # start cold after a failure
        kind = "infeasible" if flag == -1 else "iteration limit" if flag == -4 else "failed"
        if kind != "infeasible" and path == "warm" and self.warm:
            out = self.solve()  # the same problem from a fresh workspace (cycling can depend on the start)
            out.path = "cold retry"
            return out
        return Outcome(None, kind, _DAQP_FLAGS.get(int(flag), f"exitflag {flag}"), int(info.get("iterations", 0)),
                       path=path)

    def _expand_z(self, T0: np.ndarray, Tc: np.ndarray, M: np.ndarray, K: np.ndarray | None, x0: np.ndarray,
                  c: np.ndarray | None, w: np.ndarray) -> np.ndarray:
        """The stacked solution from the condensed one (``x = T0 x0 + Tc c + M w``), computed when read."""
        qp = self.qp
        X = T0 @ x0 + M @ w
        if c is not None:
            X += Tc @ c
        if K is not None:
            w = w.copy()
            w[: qp.nU] -= (X[: qp.N * qp.n].reshape(qp.N, qp.n) @ K.T).ravel()
        return np.concatenate((X, w))

    def reset(self) -> None:
        """Forget the warm start (the next solve sets the DAQP workspace up again)."""
        self._model = None

    def warm_start(self, z: np.ndarray) -> bool:
        """DAQP starts from its last active set, not from a point: ``z`` is not used.

        Parameters
        ----------
        z : numpy.ndarray, shape (nz,)
            The stacked point (ignored).

        Returns
        -------
        bool
            False.
        """
        return False


_UNSUPPORTED_PLUGINS = {
    "hpipm": "CasADi's HPIPM interface needs the stage-interleaved OCP variable ordering and structure options, "
    "which this stacked layout does not have",
}


def _casadi_sparsity(M):
    import casadi as ca

    M = M.tocsc()
    M.sort_indices()
    return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())


class CasadiBackend:
    """Sparse QP through CasADi's ``conic`` interface, with a selectable plugin.

    Parameters
    ----------
    qp : QPData
        The problem data.
    plugin : str, default "osqp"
        A conic plugin CasADi has (``casadi.has_conic``): ``"osqp"``, ``"daqp"``, ``"proxqp"``, ``"qrqp"``,
        ``"qpoases"`` (prints a licence banner), ... (``"daqp"`` through CasADi needs a positive definite sparse
        Hessian: use ``solver="daqp"`` instead, which condenses). ``"hpipm"`` is refused (it needs the stage-interleaved
        OCP layout).
    options : None, str or dict, optional
        A preset name (``"default"``, ``"strict"``: tighter osqp-plugin tolerances) or options passed to
        ``casadi.conic``, merged over the defaults chosen for the plugin (nested plugin dicts are merged too).
        Options CasADi does not know raise ValueError with CasADi's list of close names.

    Notes
    -----
    The osqp plugin runs at eps 1e-10 with polishing, started from its previous solution (primal and dual:
    CasADi's ``x0``, ``lam_x0``, ``lam_a0``; without them the plugin starts every call from zero) while the
    constraint matrix is unchanged, and from zero after a change of it: after a change of the constraint matrix
    (LTV, successive linearisation) a warm-started, polished eps 1e-7 solve stopped up to 8e-4 away from the
    optimum on python-control's steering example and still reported success (tests/test_linear_mpc_third_party.py).
    At eps 1e-9 the plugin left 3 of 5000 first inputs of the cart-pole's invariant-set edge problem
    (tests/test_solver_edges.py, 200 starts x 25 steps) up to 2.3e-5 from Clarabel's, at 1e-10 none beyond 1e-5.
    CasADi's plugin starts each call from its initial rho (0.1) whatever the last call adapted to, so it adapts
    rho after 50 iterations (not 100) and checks termination every 10 (not 25). The function is evaluated through
    a ``casadi.FunctionBuffer`` bound to the QP's own arrays (no conversion of the arguments, no result dict).
    Together, against the cold eps 1e-9 plugin called with a dict of arguments (4a2053d), the step costs
    0.39-0.55x on the quadcopters and the double integrator of benchmarks/step_overhead.py and 0.87-0.91x on its
    chain of masses (medians of paired rounds, benchmarks/RESULTS.md). Scaling: the plugin hands OSQP the matrices
    at every call, so OSQP scales the problem again each time: 3 Ruiz passes, not 10. CasADi's osqp plugin does
    not report iterations (``iterations`` is None then).
    """

    name = "casadi"

    #: A plugin's "success" counts when its point meets every row of the QP to this (absolute) tolerance (checked for
    #: the plugins other than osqp).
    FEAS_TOL = 1e-6

    def __init__(self, qp: QPData, plugin: str = "osqp", options: Any = None) -> None:
        import casadi as ca

        if not isinstance(plugin, str) or not ca.has_conic(plugin):
            raise ValueError(
                f"plugin must be a conic plugin that casadi has (e.g. 'osqp', 'hpipm', 'daqp'), got {plugin!r}"
            )
        if plugin in _UNSUPPORTED_PLUGINS:
            raise ValueError(f"plugin {plugin!r} is not supported: {_UNSUPPORTED_PLUGINS[plugin]}; "
                             "use 'osqp', 'daqp', 'proxqp', 'qrqp' or 'qpoases'")
        self.qp, self.plugin = qp, plugin
        self.ca = ca
        self.H_sp = _casadi_sparsity(qp.H)
        defaults: dict[str, Any] = {"error_on_fail": False}
        if plugin == "osqp":
            defaults["osqp"] = {
                "eps_abs": 1e-10,
                "eps_rel": 1e-10,
                "eps_prim_inf": 1e-10,
                "eps_dual_inf": 1e-10,
                "max_iter": 100000,
                "polish": True,
                "verbose": False,
                # a fixed interval, not OSQP's wall-clock schedule: same input, same plan. CasADi's plugin starts
                # every call from its initial rho (0.1), where the chain of masses of benchmarks/step_overhead.py
                # wants ~3: adapting after 50 iterations instead of 100, and checking termination every 10 instead
                # of 25, cut that step by ~10% (quadcopter 6-11%, double integrator +2-4%; class notes)
                "adaptive_rho_interval": 50,
                "check_termination": 10,
                # the plugin also scales the problem again at every call (it hands OSQP the matrices each time):
                # 3 Ruiz passes instead of 10 cut 5-11% of the step on those problems, and on the cart-pole edge
                # problem (200 starts x 25 steps) left the worst first input 4.5e-6 from Clarabel's (5.0e-6 at 10)
                # with 122 recoveries instead of 134
                "scaling": 3,
            }
        elif plugin == "proxqp":
            defaults["proxqp"] = {"eps_abs": 1e-9, "eps_rel": 0.0, "max_iter": 10000}
        elif plugin == "qpoases":
            defaults["printLevel"] = "none"
        elif plugin == "qrqp":
            defaults["print_iter"] = False
            defaults["print_header"] = False
        opts = resolve_options("casadi", options)
        if plugin != "osqp" and isinstance(options, str):
            opts = {}  # the presets tune the osqp plugin only
        self.opts = defaults
        for k, v in opts.items():
            self.opts[k] = {**self.opts[k], **v} if isinstance(v, dict) and isinstance(self.opts.get(k), dict) else v
        if plugin == "osqp":
            _check_names("casadi osqp-plugin", self.opts["osqp"], osqp_setting_names() + ["polish"])
        self._H_nz = np.array(qp.H.data, dtype=float)  # (H_sp's order: qp.H is sorted CSC)
        self._z = None
        self._exact = ActiveSetFallback(qp)
        self._build()

    def _build(self) -> None:
        self.A_sp = _casadi_sparsity(self.qp.A)
        opts = self.opts
        self._fallback_first = self.plugin == "osqp" and self._exact.fits()  # (the size: again at each build)
        if self._fallback_first:
            limit = int(opts["osqp"].get("max_iter", 4000))
            opts = {**opts, "osqp": {**opts["osqp"], "max_iter": min(limit, ADMM_ITERATIONS_WITH_FALLBACK)}}
        try:
            self.solver = self.ca.conic("linear_mpc", self.plugin, {"h": self.H_sp, "a": self.A_sp}, opts)
        except RuntimeError as exc:
            msg = str(exc).split("\n")
            raise ValueError(f"solver_options for casadi's {self.plugin!r} conic plugin were refused: "
                             f"{' '.join(s.strip() for s in msg if s.strip())[:800]}") from exc
        self._structure = self.qp.structure_version
        self._used = False
        # The function is evaluated through a FunctionBuffer on arrays bound once (casadi evaluates straight on
        # their memory: no DM conversion of the arguments, no result dict); the buffer holds its own memory
        # object, hence its own plugin workspace.
        nz, nc = self.qp.nz, self.qp.n_con
        self._buf, self._eval = self.solver.buffer()
        self._x0 = np.zeros(nz)
        self._lam_x0 = np.zeros(nz)
        self._lam_a0 = np.zeros(nc)
        self._x = np.zeros(nz)
        self._lam_x = np.zeros(nz)
        self._lam_a = np.zeros(nc)
        self._cost = np.zeros(1)
        self._lbx, self._ubx = np.full(nz, -np.inf), np.full(nz, np.inf)
        self._warm_dual = False  # the osqp plugin: start from the last solution (set after each solve)
        buf = self._buf
        for name, arr in (("h", self._H_nz), ("lbx", self._lbx), ("ubx", self._ubx), ("x0", self._x0),
                          ("lam_x0", self._lam_x0), ("lam_a0", self._lam_a0)):
            buf.set_arg(self.solver.index_in(name), memoryview(arr))
        for name, arr in (("x", self._x), ("cost", self._cost), ("lam_x", self._lam_x), ("lam_a", self._lam_a)):
            buf.set_res(self.solver.index_out(name), memoryview(arr))
        self._i_a, self._i_g = self.solver.index_in("a"), self.solver.index_in("g")
        self._i_lba, self._i_uba = self.solver.index_in("lba"), self.solver.index_in("uba")
        self._bound: tuple = (None, None, None)
        self._set_A()

    def _set_A(self) -> None:
        self._A_nz = np.ascontiguousarray(self.qp.A.data, dtype=float)  # (the QP's own array: in place updates)
        self._buf.set_arg(self._i_a, memoryview(self._A_nz))
        self._version = self.qp.matrix_version
        self._warm_dual = False  # after a change of the constraint matrix the osqp plugin starts cold (class notes)

    def solve(self) -> Outcome:
        """Solve with the current data and map the plugin's status."""
        handed = self._exact.hand_over()
        if handed is not None:
            return handed
        qp = self.qp
        if qp.structure_version != self._structure:
            self._build()
        elif qp.matrix_version != self._version:
            self._set_A()
        elif self._A_nz is not qp.A.data:
            self._set_A()
        q, lo, hi = qp.q, qp.l, qp.u
        bound = self._bound
        if q is not bound[0] or lo is not bound[1] or hi is not bound[2]:
            buf = self._buf
            buf.set_arg(self._i_g, memoryview(q))
            buf.set_arg(self._i_lba, memoryview(lo))
            buf.set_arg(self._i_uba, memoryview(hi))
            self._bound = (q, lo, hi)
        osqp = self.plugin == "osqp"
        if osqp:
            if self._warm_dual:
                self._x0[...] = self._x
                self._lam_x0[...] = self._lam_x
                self._lam_a0[...] = self._lam_a
            else:
                self._x0.fill(0.0)
                self._lam_x0.fill(0.0)
                self._lam_a0.fill(0.0)
            warm = self._warm_dual
        else:
            if self._z is not None:
                self._x0[...] = self._z
            else:
                self._x0.fill(0.0)
            warm = self._used or self._z is not None
        self._eval()
        self._used = True
        st = self._buf.stats()
        status = str(st.get("return_status", "unknown"))
        it = st.get("iter_count", st.get("n_iter"))
        it = int(it) if it is not None and int(it) >= 0 else None
        path = "warm" if warm else "cold"
        success = bool(st.get("success", False))
        if success:
            z = self._x.copy()
            viol = 0.0
            if not osqp:  # (the osqp plugin, at eps 1e-10 and polished, is not checked: ~1% of its step)
                Az = qp.A @ z
                viol = max(float(np.max(qp.l - Az, initial=0.0)), float(np.max(Az - qp.u, initial=0.0)))
            if viol <= self.FEAS_TOL:
                self._z = z
                self._warm_dual = osqp
                return Outcome(z, "optimal", status, it, z[qp.nX : qp.nX + qp.m], path=path)
            # a plugin that reports success on a point outside the constraints (qrqp on the cart-pole of
            # tests/test_solver_edges.py: 1.1e-5 outside, u_0 3e-3 off) has not solved it
            status = f"{status}, but a constraint is violated by {viol:.1e}"
        low = status.lower()
        dual = "dual" in low
        kind = ("failed" if success else "infeasible" if ("infeas" in low and not dual) else
                "iteration limit" if ("iter" in low and ("max" in low or "limit" in low)) else "failed")
        out = Outcome(None, kind, status, it, path=path)
        self._warm_dual = False
        if kind == "infeasible":
            return out
        self._z = None
        self._build()  # the plugin's workspace holds the stalled iterate: the retry (and the next solve) start afresh
        if warm and self._fallback_first:  # the exact answer first (ADMM_ITERATIONS_WITH_FALLBACK)
            exact = self._exact.solve(out)
            if exact.kind in ("optimal", "infeasible"):
                return exact
        if warm:
            retry = self.solve()  # cold; it falls back on the active set itself when it fails too
            if retry.path == "cold":
                retry.path = "cold retry"
            return retry
        return self._exact.solve(out)

    def warm_start(self, z: np.ndarray) -> bool:
        """Start the next solve from the primal point ``z`` (plugins other than osqp: the osqp plugin starts from
        its own previous solution, primal and dual, see the class notes).

        Parameters
        ----------
        z : numpy.ndarray, shape (nz,)
            The stacked point.

        Returns
        -------
        bool
            Whether the point will be used.
        """
        if self.plugin == "osqp":
            return False
        self._z = np.array(z, dtype=float)
        return True

    def reset(self) -> None:
        """Forget the warm start, and the plugin's own solver state (the osqp plugin keeps its workspace, scaling
        and adapted rho between calls): a rebuilt function repeats a fresh controller bit for bit."""
        self._z = None
        self._exact.cancel()
        if self._used:
            self._build()


def make_backend(name: str, qp: QPData, options: Any = None, plugin: str | None = None):
    """Create the backend ``name`` for ``qp``.

    Parameters
    ----------
    name : {"osqp", "daqp", "casadi"}
        Backend.
    qp : QPData
        Problem data.
    options : None, str or dict, optional
        Backend settings or a preset name (see :data:`PRESETS`).
    plugin : str, optional
        CasADi conic plugin (``"casadi"`` only; default ``"osqp"``).

    Returns
    -------
    OSQPBackend, DAQPBackend or CasadiBackend
    """
    if name == "osqp":
        return OSQPBackend(qp, options)
    if name == "daqp":
        return DAQPBackend(qp, options)
    if name == "casadi":
        return CasadiBackend(qp, plugin or "osqp", options)
    raise ValueError(f"solver must be one of {list(SOLVERS)}, got {name!r}")
