"""``SafetyFilter``: a predictive safety filter (SPEC 13) that lets any policy act and changes its input only as
much as the constraints require.

At state ``x`` with the proposal ``u_L`` the filter solves (Wabersich & Zeilinger, Automatica 2021)::

    min ||u_0 - u_L||^2_R + w * sum_{k=1}^{N-1} ||u_k - ubar_k||^2_R
    s.t. x_{k+1} = A x_k + B u_k,  x_1..x_N and u_0..u_{N-1} within their bounds,  x_N in a safe terminal set,

applies ``u_0`` and keeps ``u_1 .. u_{N-1}`` as the backup plan. The constraint rows are :class:`LinearMPC`'s own
(the same :class:`linear_mpc.qp.QPData` and backend, built by a ``LinearMPC`` with the design weights ``(G, E)``
so that ``terminal_set="invariant"`` is the maximal positively invariant set of the LQR of ``(G, E)``); only the
cost differs. The second term, with a tiny weight ``w`` (``plan_weight``, default 1e-8), pulls the inputs that the
proposal does not fix toward the stored plan shifted by one step (stage k of the new plan toward stage k+1 of the
last one, the last stage toward ``-K x_N``, the terminal LQR input): the plan becomes unique (a positive definite
Hessian, which DAQP's condensed form needs) and continuous from step to step, and the first input moves by O(w) at
most. On OSQP the solver starts from that shifted plan (and its predicted states).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from linear_mpc.backends import make_backend
from linear_mpc.diagnose import DeferredInfeasibleError
from linear_mpc.errors import ErrorText, InfeasibleError, MPCError
from linear_mpc.mpc import LinearMPC
from mpc_bridge.checks import check_choice, check_positive, check_positive_definite, reject_unknown

__all__ = ["SafetyFilter", "FilterResult", "SafeController", "select_discrete", "DiscreteChoice", "keepout_halfspaces"]

FALLBACKS = (None, "backup")
WARM_STARTS = ("plan", "solver")
RETRIES = ("daqp", None)

#: OSQP's iteration limit in the filter (unless ``solver_options`` sets one): a filter solve that has not converged
#: by then is on a degenerate problem and is retried with DAQP (see :class:`SafetyFilter`, ``retry``).
FILTER_OSQP_MAX_ITER = 500


class FilterResult:
    """The outcome of one :meth:`SafetyFilter.filter`.

    Attributes
    ----------
    u : numpy.ndarray, shape (m,)
        The input to apply (the proposal itself when it was already safe).
    intervened : bool
        Whether the applied input differs from the proposal (beyond the filter's ``tol``).
    correction : float
        ``||u_0 - u_L||`` (Euclidean), the size of the change; 0 for a proposal that passed unchanged.
    plan : numpy.ndarray, shape (N, m)
        The safe plan ``u_0 .. u_{N-1}`` (for ``status == "backup"``: the rest of the stored plan, padded with NaN
        where nothing is planned any more).
    x : numpy.ndarray, shape (N+1, n)
        Predicted states of the plan on the filter's model (NaN where the plan is NaN).
    status : str
        ``"optimal"`` (the filter problem was solved) or ``"backup"`` (it failed; the stored plan's next input).
    solve_time : float
        Wall-clock seconds of the whole ``filter`` call.
    proposal : numpy.ndarray, shape (m,)
        The proposal ``u_L`` as given (validated).
    backup_left : int
        How many inputs of the stored backup plan remain after this step.
    error : str or None
        The failure message when ``status == "backup"`` (or of the first solver, when ``retried``); an
        infeasibility's diagnosis (:mod:`linear_mpc.diagnose`) runs when it is first read.
    iterations : int or None
        Solver iterations (None for a backup step and where the solver does not report them).
    retried : bool
        The filter's backend stopped early and DAQP solved the same QP (see ``retry``).
    """

    __slots__ = ("u", "intervened", "correction", "plan", "_x", "status", "solve_time", "proposal", "backup_left",
                 "_error", "iterations", "retried")

    def __init__(self, u: np.ndarray, intervened: bool, correction: float, plan: np.ndarray, x: Any, status: str,
                 solve_time: float, proposal: np.ndarray, backup_left: int, error: str | BaseException | None = None,
                 iterations: int | None = None, retried: bool = False) -> None:
        self.u, self.intervened, self.correction, self.plan, self._x = u, intervened, correction, plan, x
        self.status, self.solve_time, self.proposal, self.backup_left = status, solve_time, proposal, backup_left
        self._error, self.iterations, self.retried = error, iterations, retried

    error = ErrorText()

    @property
    def x(self) -> np.ndarray:
        """Predicted states ``(N+1, n)`` of the plan (computed when first read)."""
        if callable(self._x):
            self._x = self._x()
        return self._x

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={getattr(self, k)!r}" for k in ("u", "intervened", "correction", "status",
                                                                  "solve_time", "backup_left", "retried"))
        return f"FilterResult({fields})"


def _tighten(lo: Any, hi: Any, margin: float) -> tuple[Any, Any]:
    """Bounds moved inward by ``margin * max(1, |bound|)`` (finite entries whose interval is wider than twice
    that; None stays None; values numpy cannot read are passed on as given, for LinearMPC's own message)."""
    try:
        lo_a = None if lo is None else np.array(lo, dtype=float)
        hi_a = None if hi is None else np.array(hi, dtype=float)
    except (TypeError, ValueError):
        return lo, hi
    if margin == 0.0:
        return lo, hi
    d_lo = None if lo_a is None else margin * np.maximum(1.0, np.abs(lo_a))
    d_hi = None if hi_a is None else margin * np.maximum(1.0, np.abs(hi_a))
    if lo_a is not None and hi_a is not None:
        try:
            wide = (hi_a - lo_a) > 2.0 * (d_lo + d_hi)
        except ValueError:  # shapes that do not broadcast: LinearMPC names them
            return lo, hi
    else:
        wide = True
    with np.errstate(invalid="ignore"):
        if lo_a is not None:
            lo_a = np.where(np.isfinite(lo_a) & wide, lo_a + d_lo, lo_a)
        if hi_a is not None:
            hi_a = np.where(np.isfinite(hi_a) & wide, hi_a - d_hi, hi_a)
    return lo_a, hi_a


def _real_vector(name: str, value: Any, size: int, copy: bool = True) -> np.ndarray:
    """A finite real vector of ``size`` entries (any shape with that many entries, or a scalar when size is 1);
    ``copy=False`` may return ``value`` itself (for a vector that is read and not kept)."""
    if value.__class__ is np.ndarray and value.dtype == np.float64 and value.shape == (size,):
        s = value.dot(value)
        if s - s == 0.0:  # finite (NaN, inf and an overflowing square fall through to the full check)
            return value.copy() if copy else value
    arr = np.asarray(value)
    if arr.dtype == object or np.iscomplexobj(arr) or not np.issubdtype(arr.dtype, np.number) and arr.dtype != bool:
        raise ValueError(f"{name} must be a real array of shape ({size},), got {type(value).__name__} {value!r}")
    arr = arr.astype(float)
    if arr.size != size:
        raise ValueError(f"{name} must have shape ({size},) (or any shape with {size} entries), got {arr.shape}")
    arr = arr.reshape(size)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must have finite entries (no NaN or inf), got {arr}")
    return arr


class SafetyFilter:
    """Predictive safety filter (SPEC 13): the smallest change of a proposed input that keeps a safe plan.

    Solves ``min ||u_0 - u_L||^2_R`` over plans that meet the state and input bounds at every step of the horizon
    and end in a safe terminal set, with :class:`LinearMPC`'s problem construction and backends (the QP differs
    only in its cost). With an invariant terminal set and an exact model the filtered closed loop never leaves
    the constraints from any state where the problem was once feasible (recursive feasibility).

    Parameters
    ----------
    model : control.StateSpace or tuple (A, B)
        As for :class:`LinearMPC` (a continuous model with ``dt=``; a tuple with ``continuous=True`` and ``dt``).
    horizon : int
        Prediction horizon ``N >= 1``.
    x_min, x_max : array_like (n,) or float, optional
        State bounds on the predictions ``x_1 .. x_N`` (``-inf``/``inf``: no bound).
    u_min, u_max : array_like (m,) or float, optional
        Input bounds (hard).
    terminal_set : {"invariant", "equality"} or tuple (H, h) or None, default "invariant"
        ``"invariant"``: the maximal positively invariant set of the LQR of ``(G, E)`` under the state, input and
        output bounds; ``"equality"``: ``x_N = 0`` (or ``x_ref``); ``(H, h)``: ``H x_N <= h``; None: no terminal
        set (then the filter is not recursively feasible in general).
    R : array_like (m, m), (m,) or float, optional
        Positive definite weight of the correction ``||u_0 - u_L||^2_R`` (identity by default).
    G, E : array_like, optional
        Weights of the LQR whose invariant set is the terminal set (identity by default; ``E`` positive definite).
    solver : {"osqp", "daqp", "casadi"}, default "osqp"
        Backend, as for :class:`LinearMPC`.
    **options
        Keyword-only extras.

        The options of :class:`LinearMPC` that apply to a filter: ``dt``, ``continuous``, ``soft_x``,
        ``slack_weights``, ``x_ref`` (the state that ``terminal_set="equality"`` ends at), ``constraints``,
        ``n_constraints``, ``soft_constraints``, ``C``, ``D``, ``y_min``, ``y_max`` (output bounds),
        ``solver_options``, ``plugin``, ``dynamics_sparsity``. Options of the MPC cost (``P``, ``Qy``, ``y_ref``,
        ``u_ref``, ``rate_weight``) do not apply and raise ``TypeError`` like any unknown keyword.

        ``fallback`` : None (default: a failed solve raises) or ``"backup"`` (apply the stored plan's next input,
        status ``"backup"``; :class:`InfeasibleError` once it is used up).
        ``tol`` : float, default 1e-6; a correction ``||u_0 - u_L|| <= tol * max(1, ||u_L||)`` is solver precision:
        the proposal passes unchanged (clipped to the input bounds) and is not counted as an intervention.
        ``plan_weight`` : float > 0, default 1e-8; the weight ``w`` (relative to ``R``) that pulls ``u_1 ..`` toward
        the shifted stored plan.
        ``warm_start`` : ``"plan"`` (default: OSQP starts from the shifted stored plan) or ``"solver"`` (from the
        backend's own last iterate; DAQP and CasADi always use their own warm start).
        ``margin`` : float >= 0, default 1e-6; the state, output, polytopic and given terminal bounds the QP imposes
        are moved inward by ``margin * max(1, |bound|)``, so that a solution met to the solver's tolerance keeps
        the plant inside the stated bounds (a filter rides its bounds: without a margin the closed loop sat 1e-12
        outside ``x_max`` and an env that terminates on any excess ended the episode). ``x_min``/``x_max`` of
        the filter are the tightened bounds; input bounds are met exactly (the applied input is clipped).
        ``retry`` : ``"daqp"`` (default) or None. A filter that lets a policy push against the constraints rides
        the boundary of its feasible set, where the safe plans have (almost) no interior and first-order solvers
        slow down or stall (a double integrator driven into its position bound, 300 steps, N = 10: OSQP with the
        plan warm start misaligned by one stage stopped early on 188 steps; CasADi's proxqp plugin on 30; DAQP and
        qpOASES, active-set, on none). With ``"daqp"`` a solve that stops early or reports an infeasibility on
        ``"osqp"`` or ``"casadi"`` is solved once more by DAQP's condensed active-set method on the same QP
        (``FilterResult.retried``, counter ``retries``), and so are the next N solves before the backend is tried
        again; OSQP (direct or CasADi's osqp plugin) then stops at ``max_iter`` 500 unless ``solver_options``
        sets it. A backend's own active-set fallback counts as a retry too. How often DAQP answers, per problem
        and backend: ``benchmarks/RESULTS.md``, section ``safety_filter``.

    Attributes
    ----------
    mpc : LinearMPC
        The underlying problem (its ``qp`` holds the filter's cost; use it for its constraint data only).
    n, m, N : int
        State and input dimensions, horizon.
    terminal_rows : tuple or None
        ``(H, lo, hi)`` of the terminal set ``lo <= H x_N <= hi``.
    terminal_gain : numpy.ndarray or None
        The LQR gain ``K`` (``u = -K x``) of the invariant set (``terminal_set="invariant"`` only).
    steps, interventions, backups, retries : int
        Counters since construction or :meth:`reset_counters`: filter calls, calls whose input differed from the
        proposal, backup steps and solves retried with DAQP.

    Raises
    ------
    ValueError
        Bad shapes or values (the message names the argument and the expected shape or the allowed values).
    TypeError
        Unknown keyword arguments.

    Examples
    --------
    >>> import numpy as np
    >>> from linear_mpc import SafetyFilter
    >>> A = np.array([[1.0, 0.1], [0.0, 1.0]]); B = np.array([[0.005], [0.1]])
    >>> sf = SafetyFilter((A, B), 10, x_min=[-1, -1], x_max=[1, 1], u_min=-1, u_max=1)
    >>> r = sf.filter([0.7, 0.7], [1.0])   # pushing toward the bound: corrected
    >>> bool(r.intervened), float(r.u[0]) < 0
    (True, True)
    """

    _MPC_OPTIONS = ("dt", "continuous", "soft_x", "slack_weights", "x_ref", "constraints", "n_constraints",
                    "soft_constraints", "C", "D", "y_min", "y_max", "solver_options", "plugin", "dynamics_sparsity")
    _OWN_OPTIONS = ("fallback", "tol", "plan_weight", "warm_start", "retry", "margin")

    def __init__(
        self,
        model: Any,
        horizon: int,
        *,
        x_min: Any = None,
        x_max: Any = None,
        u_min: Any = None,
        u_max: Any = None,
        terminal_set: Any = "invariant",
        R: Any = None,
        G: Any = None,
        E: Any = None,
        solver: str = "osqp",
        **options: Any,
    ) -> None:
        reject_unknown("SafetyFilter", options, self._MPC_OPTIONS + self._OWN_OPTIONS)
        fallback = options.pop("fallback", None)
        check_choice("fallback", fallback, FALLBACKS)
        tol = options.pop("tol", 1e-6)
        check_positive("tol", tol)
        w = options.pop("plan_weight", 1e-8)
        check_positive("plan_weight", w)
        warm = options.pop("warm_start", "plan")
        check_choice("warm_start", warm, WARM_STARTS)
        retry = options.pop("retry", "daqp")
        check_choice("retry", retry, RETRIES)
        margin = options.pop("margin", 1e-6)
        check_positive("margin", margin, strict=False)
        self.margin = float(margin)
        x_min, x_max = _tighten(x_min, x_max, self.margin)
        if options.get("y_min") is not None or options.get("y_max") is not None:
            options["y_min"], options["y_max"] = _tighten(options.get("y_min"), options.get("y_max"), self.margin)
        if options.get("constraints") is not None:
            options["constraints"] = self._tighten_rows(options["constraints"])
        if isinstance(terminal_set, tuple | list) and len(terminal_set) == 2:
            terminal_set = (terminal_set[0], _tighten(None, terminal_set[1], self.margin)[1])
        self.retry = None if solver == "daqp" else retry
        if self.retry is not None:
            options["solver_options"] = self._retry_settings(solver, options.get("solver_options"),
                                                             options.get("plugin"))
        if terminal_set is not None and not isinstance(terminal_set, str | tuple | list):
            raise ValueError("terminal_set must be one of 'invariant', 'equality', a pair (H, h) or None, got "
                             f"{terminal_set!r}")
        # the design weights (G, E) only shape the invariant terminal set; the cost is replaced below
        n, m = self._dims(model, options)
        self.R = self._weight(R, m)  # checked before the (slower) invariant-set computation
        Gd = np.eye(n) if G is None else G
        Ed = np.eye(m) if E is None else E
        # the filter's cost through LinearMPC's own hooks: the stage weights (0, [R, wR, .., wR]) give the Hessian
        # (the slack penalty stays LinearMPC's), u_linear the linear term of each filter call
        check_positive("horizon", horizon, integer=True)
        options["stage_weights"] = (0.0, [self.R] + [float(w) * self.R] * (int(horizon) - 1))
        self.mpc = LinearMPC(model, Gd, Ed, horizon, None, x_min=x_min, x_max=x_max, u_min=u_min, u_max=u_max,
                             solver=solver, terminal_set=terminal_set, **options)
        if terminal_set == "invariant" and self.mpc.p and options.get("constraints") is not None \
                and not options.get("soft_constraints", False):
            # LinearMPC's invariant set knows the box and output bounds; add the polytopic rows under u = -K x
            K = self.mpc.terminal_gain
            rows = self._invariant_with_rows(options["constraints"])
            self.mpc = LinearMPC(model, Gd, Ed, horizon, None, x_min=x_min, x_max=x_max, u_min=u_min, u_max=u_max,
                                 solver=solver, terminal_set=rows, **options)
            self.mpc.terminal_gain = K
        mpc = self.mpc
        self.n, self.m, self.N = mpc.n, mpc.m, mpc.N
        self.solver, self.fallback, self.tol, self.plan_weight, self.warm_start = solver, fallback, float(tol), \
            float(w), warm
        self.u_min, self.u_max, self.x_min, self.x_max = mpc.u_min, mpc.u_max, mpc.x_min, mpc.x_max
        self.terminal_set = "invariant" if terminal_set == "invariant" else mpc.terminal_set
        self.terminal_rows = mpc.terminal_rows
        self.terminal_gain: np.ndarray | None = getattr(mpc, "terminal_gain", None) if terminal_set == "invariant" \
            else None
        self._install_cost()
        self.steps = self.interventions = self.backups = self.retries = 0
        self._backup: np.ndarray | None = None  # the stored plan's remaining inputs (k, m)
        self._xN: np.ndarray | None = None  # the terminal state x_N of the last solved plan
        self.last: FilterResult | None = None

    # -- construction ------------------------------------------------------------------------------

    @classmethod
    def from_plant(cls, plant: Any, horizon: int | None = None, **options: Any) -> SafetyFilter:
        """The filter of a plant declaration (:class:`mpc_bridge.plant.Plant`): its linearisation at the
        equilibrium, its bounds and polytope, its ``G`` and ``E`` as the design weights of the invariant set.

        Parameters
        ----------
        plant : mpc_bridge.plant.Plant
            The declaration (``env_spec(id).get_plant()``); its equilibrium must be the origin (the filter works
            on the state and input themselves, not on deviations from an equilibrium).
        horizon : int, optional
            Default the plant's ``horizon``.
        **options
            Any other :class:`SafetyFilter` keyword (``solver``, ``R``, ``fallback``, ``terminal_set``, ...); given
            bounds replace the plant's.

        Returns
        -------
        SafetyFilter
            Wrap a controller of the plant's env with ``.wrap(controller, obs_to_state=plant.to_state)``.
        """
        if np.any(plant.x_eq != 0) or np.any(plant.u_eq != 0):
            raise ValueError(f"SafetyFilter.from_plant needs the plant's equilibrium at the origin, got x_eq="
                             f"{plant.x_eq}, u_eq={plant.u_eq}; declare the plant in deviation coordinates")
        A, B = plant.linearize()
        declared = {"x_min": plant.x_min, "x_max": plant.x_max, "u_min": plant.u_min, "u_max": plant.u_max,
                    "G": plant.G, "E": plant.E}
        if plant.polytope is not None:
            declared["constraints"] = plant.polytope
        kwargs = {**{k: v for k, v in declared.items() if v is not None}, **options}
        return cls((A, B), plant.horizon if horizon is None else horizon, **kwargs)

    @staticmethod
    def _dims(model: Any, options: dict) -> tuple[int, int]:
        """``(n, m)`` of ``model`` (validated again by :class:`LinearMPC`; only the sizes are needed here)."""
        from linear_mpc.models import as_discrete_model

        if isinstance(model, tuple | list):  # a continuous (A, B) has the sizes of its discretisation
            _, B, _ = as_discrete_model(tuple(model))
        else:
            _, B, _ = as_discrete_model(model, options.get("dt"))
        return B.shape

    def _invariant_with_rows(self, constraints: Any) -> tuple[np.ndarray, np.ndarray]:
        """The maximal invariant set of ``x+ = (A - B K) x`` under LinearMPC's terminal rows and the polytopic rows
        ``lb <= (C - D K) x <= ub`` (their values at the last stages, C_N and D_{N-1})."""
        from linear_mpc.mpc import parse_constraints
        from linear_mpc.sets import max_invariant_set

        mpc = self.mpc
        K = mpc.terminal_gain
        C, D, lb, ub = parse_constraints(constraints, mpc.N, mpc.n, mpc.m, mpc.p)
        Ccl = C[mpc.N] - D[mpc.N - 1] @ K
        H0, _, h0 = mpc.terminal_rows
        F = np.vstack([H0, Ccl, -Ccl])
        f = np.concatenate([h0, ub[mpc.N], -lb[mpc.N]])
        keep = np.isfinite(f)
        return max_invariant_set(mpc.A - mpc.B @ K, F[keep], f[keep])

    def _tighten_rows(self, constraints: Any) -> Any:
        """Polytopic rows ``(C, D, lb, ub)`` with ``lb``/``ub`` moved inward by the margin (as given otherwise)."""
        if not isinstance(constraints, tuple | list) or len(constraints) != 4:
            return constraints  # LinearMPC names what is wrong
        lb, ub = _tighten(constraints[2], constraints[3], self.margin)
        return (constraints[0], constraints[1], lb, ub)

    @staticmethod
    def _retry_settings(solver: str, so: Any, plugin: Any) -> Any:
        """OSQP (direct or CasADi's osqp plugin) stops at :data:`FILTER_OSQP_MAX_ITER` unless told otherwise."""
        if so is not None and not isinstance(so, dict):
            return so  # a preset name: as given
        so = dict(so or {})
        if solver == "osqp":
            so.setdefault("max_iter", FILTER_OSQP_MAX_ITER)
        elif solver == "casadi" and plugin in (None, "osqp"):
            inner = so.get("osqp")
            if inner is None or isinstance(inner, dict):
                so["osqp"] = {"max_iter": FILTER_OSQP_MAX_ITER, **(inner or {})}
        return so or None

    @staticmethod
    def _weight(R: Any, m: int) -> np.ndarray:
        if R is None:
            return np.eye(m)
        arr = np.asarray(R, dtype=float) if not isinstance(R, np.ndarray) else R.astype(float)
        if arr.ndim == 0:
            arr = float(arr) * np.eye(m)
        elif arr.ndim == 1:
            if arr.shape != (m,):
                raise ValueError(f"R must have shape ({m}, {m}), ({m},) or be a float, got {arr.shape}")
            arr = np.diag(arr)
        if arr.shape != (m, m):
            raise ValueError(f"R must have shape ({m}, {m}), ({m},) or be a float, got {arr.shape}")
        return check_positive_definite("R", arr)

    def _install_cost(self) -> None:
        """The filter's per-call buffers and predictions (its cost is LinearMPC's, through ``stage_weights``), and
        the DAQP retry around the backend."""
        qp = self.mpc.qp
        N = self.N
        if self.retry == "daqp":
            self.mpc.backend = _RetryBackend(self.mpc.backend, qp, N)
        self.setup_time = self.mpc.setup_time
        self._lin = np.zeros((N, self.m))  # the linear term of the cost, -2 R u_L and -2 w R ubar_k
        self._lin_0, self._lin_rest = self._lin[0], self._lin[1:]  # (views, written in place)
        self._m2R = -2.0 * self.R
        self._m2wR = -2.0 * self.plan_weight * self.R  # symmetric: ubar @ R == (R ubar')'
        self._zero_ref = np.zeros((N - 1, self.m))
        self._custom_dynamics = False
        self._ref_buf = np.zeros((N - 1, self.m))
        # predictions on the model: X = Sx x + Su U (stages 0..N), for the warm start and x_N
        A, B, n, m = self.mpc.A, self.mpc.B, self.n, self.m
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(A @ powers[-1])
        self._Sx = np.vstack(powers)
        Su = np.zeros(((N + 1) * n, N * m))
        for k in range(1, N + 1):
            for j in range(k):
                Su[k * n : (k + 1) * n, j * m : (j + 1) * m] = powers[k - 1 - j] @ B
        self._Su = Su
        self._Phi, self._Gam = self._Sx[N * n :], Su[N * n :]

    # -- filtering ---------------------------------------------------------------------------------
    def _reference(self) -> np.ndarray:
        """``ubar`` (N-1, m) for stages 1..N-1: the stored plan shifted once more (its inputs 2..N-1 of the last
        solve), ending with ``-K x_N`` (or its last input); zeros before the first solve."""
        N = self.N
        ub, xN = self._backup, self._xN
        if ub is None or xN is None or len(ub) == 0 or N == 1:
            return self._zero_ref
        ref = self._ref_buf
        rest = ub[1:]
        k = len(rest)
        ref[:k] = rest
        ref[k:] = self._tail_input(xN)
        return ref

    def _tail_input(self, xN: np.ndarray) -> np.ndarray:
        if self.terminal_gain is not None:
            return self._clip(-self.terminal_gain @ xN)
        return self._backup[-1]

    def _terminal_state(self, x: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """``x_N`` of ``plan`` from ``x`` on the model (``A^N x + sum_k A^(N-1-k) B u_k``)."""
        return self._Phi @ x + self._Gam @ plan.ravel()

    def _set_cost(self, u_L: np.ndarray, ubar: np.ndarray) -> np.ndarray:
        """The linear term of the cost, LinearMPC's ``u_linear``: ``-2 R u_L`` at stage 0, ``-2 w R ubar_k`` at
        stages 1..N-1 (the constant of the cost is left out: the filter reports the correction, not the cost)."""
        np.dot(self._m2R, u_L, out=self._lin_0)
        if self.N > 1:
            np.dot(ubar, self._m2wR, out=self._lin_rest)
        return self._lin

    def _warm_start(self, x: np.ndarray, ubar: np.ndarray, u_L: np.ndarray) -> None:
        """OSQP only: start from the shifted plan (u_L first) and its predicted states on the nominal model (the
        backend ignores it where its next solve starts afresh anyway)."""
        if self.warm_start != "plan" or self.solver != "osqp" or self._backup is None:
            return
        qp = self.mpc.qp
        if qp.c_seq.any() or self._custom_dynamics:
            return  # the predictions of the model's own (A, B) would be no better than the solver's iterate
        u = np.vstack([self._clip(u_L)[None, :], ubar]) if self.N > 1 else self._clip(u_L)[None, :]
        z = np.zeros(qp.nz)
        U = u.ravel()
        z[: qp.nX] = self._Sx @ x + self._Su @ U
        z[qp.nX : qp.nX + qp.nU] = U
        self.mpc.backend.warm_start(z)

    def filter(self, x: Any, u: Any, *, dynamics: Any = None, constraints: Any = None) -> FilterResult:
        """Filter the proposal ``u`` at state ``x``: the closest input (in ``R``) that keeps a safe plan.

        Parameters
        ----------
        x : array_like, shape (n,)
            Current state (any shape with n real entries).
        u : array_like, shape (m,)
            Proposed input ``u_L`` (any shape with m real entries; a float when m is 1).
        dynamics : tuple, optional
            ``(A_k, B_k)`` or ``(A_k, B_k, c_k)`` for this solve, as :meth:`LinearMPC.solve` (successive
            linearisation along the plan).
        constraints : tuple, optional
            Polytopic row values for this solve, as :meth:`LinearMPC.solve`.

        Returns
        -------
        FilterResult
            ``u`` to apply, ``intervened``, ``correction``, ``plan``, ``status``, ``solve_time``.

        Raises
        ------
        InfeasibleError
            No plan from ``x`` meets the constraints (and no backup is left, or ``fallback`` is None).
        SolverError
            The solver stopped early (and no backup is left, or ``fallback`` is None).
        ValueError
            Bad shapes or non-finite entries (one line naming the argument and the expected shape).
        """
        t0 = time.perf_counter()
        x = _real_vector("x", x, self.n, copy=False)  # (read, never kept: the plan's states are computed from it)
        u_L = _real_vector("u", u, self.m)
        ubar = self._reference()
        lin = self._set_cost(u_L, ubar)
        self._custom_dynamics = dynamics is not None
        if constraints is not None:
            constraints = self._tighten_rows(constraints)
        if self.solver == "osqp":
            self._warm_start(x, ubar, u_L)
        backend = self.mpc.backend
        if isinstance(backend, _RetryBackend):
            backend.retried = False
        try:
            if dynamics is None and constraints is None:
                res = self.mpc._solve_linear_term(x, lin)  # LinearMPC's plain step (lin is the filter's own)
            else:
                res = self.mpc.solve(x, dynamics=dynamics, constraints=constraints, u_linear=lin)
        except MPCError as exc:
            return self._use_backup(exc, x, u_L, t0)
        retried = (isinstance(backend, _RetryBackend) and backend.retried) or \
            getattr(res, "path", "") == "active-set fallback"
        self.retries += retried
        plan = self.mpc.last_plan.copy()  # the plan without the MPC's cost read-out
        u0 = plan[0]
        d = u0 - u_L
        scale = u_L.dot(u_L)
        passed = d.dot(d) <= self.tol * self.tol * (scale if scale > 1.0 else 1.0)
        applied = self._clip(u_L if passed else u0)
        plan[0] = applied
        self._backup = plan[1:]
        if dynamics is None:
            self._xN = self._terminal_state(x, plan)
            xs: Any = lambda: res.x  # noqa: E731 (read when asked for)
        else:
            xs = res.x
            self._xN = xs[-1]
        d = applied - u_L
        corr = math.sqrt(d.dot(d))
        intervened = corr > 0.0
        self.steps += 1
        self.interventions += intervened
        out = FilterResult(applied, intervened, corr, plan, xs, "optimal", time.perf_counter() - t0, u_L, self.N - 1,
                           error=getattr(backend, "first_status", "solved by daqp (active-set fallback)")
                           if retried else None, iterations=res.iterations,
                           retried=retried)
        self.last = out
        return out

    def _clip(self, u: np.ndarray) -> np.ndarray:
        """``u`` clipped to the input bounds (a copy)."""
        return np.minimum(np.maximum(u, self.u_min), self.u_max)

    def _use_backup(self, exc: MPCError, x: np.ndarray, u_L: np.ndarray, t0: float) -> FilterResult:
        if self.fallback != "backup":
            raise exc
        if self._backup is None or len(self._backup) == 0:
            suffix = (f"; and no backup plan is left (fallback='backup' applies the stored plan for at most N-1 = "
                      f"{self.N - 1} steps)")
            if isinstance(exc, DeferredInfeasibleError):
                raise exc.extended(suffix) from exc  # still diagnosed only when read
            if isinstance(exc, InfeasibleError) or self._backup is not None:
                raise InfeasibleError(f"{exc}{suffix}", exc.status,
                                      bound=getattr(exc, "bound", None), step=getattr(exc, "step", None),
                                      component=getattr(exc, "component", None),
                                      violation=getattr(exc, "violation", None)) from exc
            raise exc
        applied = self._backup[0].copy()
        rest = self._backup[1:]
        plan = np.full((self.N, self.m), np.nan)
        plan[0] = applied
        plan[1 : 1 + len(rest)] = rest
        xs = np.full((self.N + 1, self.n), np.nan)
        xs[0] = x
        qp = self.mpc.qp
        for k in range(1 + len(rest)):
            xs[k + 1] = qp.A_seq[k] @ xs[k] + qp.B_seq[k] @ plan[k] + qp.c_seq[k]
        self._backup = rest.copy()
        intervened = bool(np.any(applied != u_L))
        self.steps += 1
        self.interventions += intervened
        self.backups += 1
        out = FilterResult(applied, intervened, float(np.linalg.norm(applied - u_L)), plan, xs, "backup",
                           time.perf_counter() - t0, u_L, len(rest), error=exc)
        self.last = out
        return out

    # -- state -------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Forget the stored plan and the solver's warm start (the counters stay; see :meth:`reset_counters`).

        Parameters
        ----------
        seed : int, optional
            Ignored (the filter is deterministic); accepted for the :class:`mpc_bridge.Controller` protocol.
        """
        self.mpc.reset()
        self._backup = None
        self._xN = None
        self.last = None

    def reset_counters(self) -> None:
        """Set ``steps``, ``interventions``, ``backups`` and ``retries`` to zero."""
        self.steps = self.interventions = self.backups = self.retries = 0

    @property
    def backup_plan(self) -> np.ndarray | None:
        """The stored plan's remaining inputs ``(k, m)`` (``k <= N-1``), or None before the first solve."""
        return None if self._backup is None else self._backup.copy()

    def wrap(self, controller: Any, *, obs_to_state: Any = None, **kwargs: Any) -> SafeController:
        """A :class:`mpc_bridge.Controller` that filters each ``act`` of ``controller``.

        Parameters
        ----------
        controller : object
            Any controller with ``act(obs)`` (and optionally ``reset(seed=None)``) returning a continuous input
            of m entries.
        obs_to_state : callable, optional
            Map from the observation to the filter's state ``x`` (default: the observation is the state).
        **kwargs
            None accepted: unknown keywords raise ``TypeError``.

        Returns
        -------
        SafeController
        """
        reject_unknown("SafetyFilter.wrap", kwargs)
        return SafeController(controller, self, obs_to_state=obs_to_state)

    def __repr__(self) -> str:
        return (f"SafetyFilter(n={self.n}, m={self.m}, horizon={self.N}, terminal_set={self.terminal_set!r}, "
                f"solver={self.solver!r}, fallback={self.fallback!r})")


class _RetryBackend:
    """A backend that hands the solves its backend stops early on (or finds infeasible) to DAQP, on the same QP.

    After the primary backend stalls, the next ``hold`` solves go to DAQP directly (a filter that rides the
    boundary of its feasible set stays there for a while, and each stalled OSQP solve costs its iteration limit
    twice plus a fresh set-up); then the primary backend is tried again.

    Parameters
    ----------
    primary : OSQPBackend or CasadiBackend
        The filter's own backend.
    qp : QPData
        The shared problem data (DAQP's condensed backend is set up on it at the first retry).
    hold : int
        Solves that go to DAQP directly after a stall.
    """

    def __init__(self, primary: Any, qp: Any, hold: int) -> None:
        self.primary, self.qp, self.hold = primary, qp, int(hold)
        self.name = getattr(primary, "name", "")
        self.secondary: Any = None
        self.retried = False
        self.first_status = ""
        self._skip = 0

    def _daqp(self):
        if self.secondary is None:
            self.secondary = make_backend("daqp", self.qp)
        return self.secondary.solve()

    def solve(self):
        """The primary backend's outcome when optimal, else DAQP's on the same data (``retried`` is set)."""
        if self._skip > 0:
            self._skip -= 1
            out = self._daqp()
            if out.kind == "optimal":
                self.retried = True
                self.first_status = f"solved by daqp ({self.name} stalled on a recent step)"
                return out
        out = self.primary.solve()
        if out.kind == "optimal":
            if getattr(out, "path", "") == "active-set fallback":  # the backend's own DAQP fallback answered
                self.retried = True
                self.first_status = f"{self.name} stalled; solved by daqp (the backend's active-set fallback)"
                self._skip = self.hold
            return out
        second = self._daqp()
        if second.kind == "optimal":
            self.retried = True
            self.first_status = f"{self.name} stopped with status {out.status!r}; solved by daqp"
            self._skip = self.hold
            return second
        return out if out.kind == "infeasible" else second

    def warm_start(self, z: np.ndarray) -> bool:
        """The primary backend's :meth:`warm_start` (DAQP starts from its active set).

        Parameters
        ----------
        z : numpy.ndarray, shape (nz,)
            The stacked point.

        Returns
        -------
        bool
            Whether the primary backend uses it.
        """
        return self.primary.warm_start(z)

    def reset(self) -> None:
        """Reset both backends and go back to the primary one."""
        self._skip = 0
        self.primary.reset()
        if self.secondary is not None:
            self.secondary.reset()


class SafeController:
    """A :class:`mpc_bridge.Controller` whose every action is filtered by a :class:`SafetyFilter`.

    Parameters
    ----------
    controller : object
        The proposing controller: ``act(obs)`` returns the proposal; ``reset(seed=None)`` is called on
        :meth:`reset` when it exists.
    safety_filter : SafetyFilter
        The filter.
    obs_to_state : callable, optional
        Observation to state (default: the observation, as a float array).

    Attributes
    ----------
    last : FilterResult or None
        The last filter result.
    episode_steps, episode_interventions : int
        Counts since the last :meth:`reset`.
    """

    def __init__(self, controller: Any, safety_filter: SafetyFilter, *, obs_to_state: Any = None) -> None:
        if not callable(getattr(controller, "act", None)):
            raise ValueError(f"controller must have an act(obs) method (the Controller protocol), got "
                             f"{type(controller).__name__}")
        if not isinstance(safety_filter, SafetyFilter):
            raise ValueError(f"safety_filter must be a SafetyFilter, got {type(safety_filter).__name__}")
        if obs_to_state is not None and not callable(obs_to_state):
            raise ValueError(f"obs_to_state must be callable, got {type(obs_to_state).__name__}")
        self.controller, self.filter, self.obs_to_state = controller, safety_filter, obs_to_state
        self.last: FilterResult | None = None
        self.episode_steps = self.episode_interventions = 0

    def reset(self, seed: int | None = None) -> None:
        """Reset the proposing controller (with ``seed``), the filter's stored plan and the episode counts.

        Parameters
        ----------
        seed : int, optional
            Passed to the proposing controller's ``reset``.
        """
        fn = getattr(self.controller, "reset", None)
        if callable(fn):
            fn(seed=seed)
        self.filter.reset()
        self.last = None
        self.episode_steps = self.episode_interventions = 0

    def act(self, obs: Any) -> np.ndarray:
        """The filtered action for ``obs``.

        Parameters
        ----------
        obs : array_like
            Observation (the state unless ``obs_to_state`` is given).

        Returns
        -------
        numpy.ndarray, shape (m,)
        """
        proposal = self.controller.act(obs)
        if isinstance(proposal, int | np.integer) and not isinstance(proposal, bool):
            raise ValueError(f"the wrapped controller returned the discrete action {proposal!r}; the safety filter "
                             "needs a continuous input of shape (m,)")
        x = obs if self.obs_to_state is None else self.obs_to_state(obs)
        res = self.filter.filter(x, proposal)
        self.last = res
        self.episode_steps += 1
        self.episode_interventions += int(res.intervened)
        return res.u


# -- discrete actions (issue 28, learning under the filter) -------------------------------------------------------
class DiscreteChoice:
    """The outcome of :func:`select_discrete`: which of a discrete set of inputs to apply.

    Attributes
    ----------
    index : int
        The chosen input's row in ``inputs`` (the discrete action).
    u : numpy.ndarray, shape (m,)
        Its input.
    intervened : bool
        Whether ``index`` differs from the proposed one.
    safe : bool
        Whether the chosen input is one the filter lets through unchanged (a safe plan starts with it); ``False``
        when no input of the set is safe and the one nearest the filter's continuous input was taken.
    result : FilterResult
        The filter's answer for the chosen input (its plan is the stored backup plan).
    filtered_u : numpy.ndarray, shape (m,)
        The filter's continuous input for the proposal (the proposal itself when it was safe).
    tried : tuple of int
        The rows whose inputs were filtered, in order.
    """

    __slots__ = ("index", "u", "intervened", "safe", "result", "filtered_u", "tried")

    def __init__(self, index: int, u: np.ndarray, intervened: bool, safe: bool, result: FilterResult,
                 filtered_u: np.ndarray, tried: tuple[int, ...]) -> None:
        self.index, self.u, self.intervened, self.safe, self.result = index, u, intervened, safe, result
        self.filtered_u, self.tried = filtered_u, tried

    def __repr__(self) -> str:
        return (f"DiscreteChoice(index={self.index}, u={self.u!r}, intervened={self.intervened}, safe={self.safe}, "
                f"tried={self.tried})")


_FILTER_STATE = ("_backup", "_xN", "last")
_FILTER_COUNTERS = ("steps", "interventions", "backups", "retries")


def select_discrete(safety_filter: SafetyFilter, x: Any, inputs: Any, proposal: Any) -> DiscreteChoice:
    """The safe discrete input closest to a proposed one (a discrete-action policy under a :class:`SafetyFilter`).

    An input ``v`` of the set is safe at ``x`` when the filter lets it through unchanged: a plan that starts with
    ``u_0 = v`` meets the constraints and ends in the terminal set (the filter problem with ``u_0`` fixed to ``v``
    is feasible). The rule:

    1. the proposed input, if it is safe;
    2. else the safe input nearest the proposed one (in the filter's ``R`` norm; a tie goes to the lower row);
    3. else (no input of the set starts a safe plan) the input nearest the filter's continuous input for the
       proposal, with ``safe=False``: nothing then certifies the next state, and the caller must say so (the
       filter's guarantee needs a safe input; a set without one at ``x`` has none to give).

    The filter's stored plan and counters end as if only the chosen input had been filtered (``steps`` + 1,
    ``interventions`` + 1 when the choice differs from the proposal); ``retries`` counts every solve.

    Parameters
    ----------
    safety_filter : SafetyFilter
        The filter.
    x : array_like, shape (n,)
        Current state.
    inputs : array_like, shape (k, m)
        The input each discrete action applies (a plant declaration's ``action_inputs``); ``(k,)`` when m is 1.
    proposal : int
        The proposed action (a row of ``inputs``).

    Returns
    -------
    DiscreteChoice

    Raises
    ------
    InfeasibleError
        No plan from ``x`` meets the constraints for any input (and no backup is left, or ``fallback`` is None).
    ValueError
        Bad shapes or an action outside ``0 .. k-1`` (one line).
    """
    if not isinstance(safety_filter, SafetyFilter):
        raise ValueError(f"safety_filter must be a SafetyFilter, got {type(safety_filter).__name__}")
    m = safety_filter.m
    U = np.asarray(inputs, dtype=float)
    if U.ndim == 1 and m == 1:
        U = U.reshape(-1, 1)
    if U.ndim != 2 or U.shape[1] != m or U.shape[0] < 1 or not np.all(np.isfinite(U)):
        raise ValueError(f"inputs must be (k, m={m}) finite inputs, one row per discrete action, got shape "
                         f"{np.shape(inputs)}")
    k = U.shape[0]
    if isinstance(proposal, bool) or not isinstance(proposal, int | np.integer) or not 0 <= int(proposal) < k:
        raise ValueError(f"proposal must be an action in 0 .. {k - 1} (a row of inputs), got {proposal!r}")
    p = int(proposal)
    state = {a: getattr(safety_filter, a) for a in _FILTER_STATE}
    counts = {a: getattr(safety_filter, a) for a in _FILTER_COUNTERS}
    R = safety_filter.R
    tried: list[int] = []
    outcomes: dict[int, tuple[FilterResult, dict[str, Any]]] = {}

    def attempt(j: int) -> FilterResult:
        for a, v in state.items():  # every candidate starts from the same stored plan
            setattr(safety_filter, a, v)
        res = safety_filter.filter(x, U[j])
        tried.append(j)
        outcomes[j] = (res, {a: getattr(safety_filter, a) for a in _FILTER_STATE})
        return res

    def finish(j: int, safe: bool, filtered_u: np.ndarray) -> DiscreteChoice:
        res, after = outcomes[j]
        for a, v in after.items():
            setattr(safety_filter, a, v)
        retries = safety_filter.retries - counts["retries"]
        safety_filter.steps = counts["steps"] + 1
        safety_filter.interventions = counts["interventions"] + int(j != p)
        safety_filter.backups = counts["backups"] + int(res.status == "backup")
        safety_filter.retries = counts["retries"] + retries
        return DiscreteChoice(j, U[j].copy(), j != p, safe, res, filtered_u, tuple(tried))

    first = attempt(p)
    if not first.intervened:
        return finish(p, True, first.u.copy())
    filtered_u = first.u.copy()

    def dist(a: np.ndarray, b: np.ndarray) -> float:
        d = a - b
        return float(d @ R @ d)

    for j in sorted((j for j in range(k) if j != p), key=lambda j: (dist(U[j], U[p]), j)):
        if not attempt(j).intervened:
            return finish(j, True, filtered_u)
    nearest = min(range(k), key=lambda j: (dist(U[j], filtered_u), j))
    if nearest not in outcomes:
        attempt(nearest)
    return finish(nearest, False, filtered_u)


# -- a moving keep-out region (issue 28, the UAV) ----------------------------------------------------------------
def keepout_halfspaces(points: Any, centres: Any, radius: float, *, away: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The keep-out constraint ``|p_k - o_k| >= radius`` linearised at points ``pbar_k``: ``n_k' p_k >= b_k``.

    ``n_k`` is the unit vector from the centre ``o_k`` to ``pbar_k`` and ``b_k = n_k' o_k + radius``: the half-space
    is tangent to the ball (disc) of ``radius`` about ``o_k`` at the point nearest ``pbar_k``, so every point of it
    is outside the ball (the linearised constraint is conservative), and it is the first-order expansion of the
    distance constraint at ``pbar_k`` (the keep-out MPC's rows, re-linearised along the stored plan each step).

    Parameters
    ----------
    points : array_like, shape (K, d)
        Linearisation points ``pbar_k`` (the stored plan's predicted positions).
    centres : array_like, shape (K, d)
        The region's predicted centres ``o_k``.
    radius : float
        Keep-out radius (> 0; a margin included).
    away : array_like, shape (d,), optional
        The normal to use where ``pbar_k`` is on a centre (closer than 1e-9); default the first axis.

    Returns
    -------
    normals : numpy.ndarray, shape (K, d)
        Unit ``n_k``.
    offsets : numpy.ndarray, shape (K,)
        ``b_k``.

    Raises
    ------
    ValueError
        Shapes that differ, non-finite entries or a radius that is not positive (one line).
    """
    P = np.asarray(points, dtype=float)
    O = np.asarray(centres, dtype=float)
    if P.ndim != 2 or P.shape != O.shape or P.shape[1] < 1:
        raise ValueError(f"points and centres must both have shape (K, d), got {P.shape} and {O.shape}")
    if not (np.isfinite(P).all() and np.isfinite(O).all()):
        raise ValueError("points and centres must have finite entries (no NaN or inf)")
    check_positive("radius", radius)
    rel = P - O
    dist = np.linalg.norm(rel, axis=1)
    small = dist < 1e-9
    if np.any(small):
        a = np.zeros(P.shape[1]) if away is None else _real_vector("away", away, P.shape[1])
        if not np.linalg.norm(a) > 0:
            a = np.eye(P.shape[1])[0]
        rel[small] = a
        dist[small] = np.linalg.norm(a)
    n = rel / dist[:, None]
    return n, np.einsum("ij,ij->i", n, O) + float(radius)
