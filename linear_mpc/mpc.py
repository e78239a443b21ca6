"""``LinearMPC``: equ5 / equ6 on a linear (LTI or LTV, affine) model, with box, soft and polytopic constraints."""

from __future__ import annotations

import time
from math import isfinite as _isfinite
from typing import Any

import numpy as np

from linear_mpc.backends import SOLVERS, make_backend
from linear_mpc.diagnose import defer_diagnosis, diagnose_infeasibility
from linear_mpc.errors import ErrorText, InfeasibleError, MPCError, SolverError
from linear_mpc.models import as_discrete_model, discretize
from linear_mpc.qp import QPData
from mpc_bridge.checks import (
    as_array,
    check_choice,
    check_positive,
    check_symmetric_psd,
    reject_unknown,
)

__all__ = ["LinearMPC", "MPCResult", "dare_terminal", "is_stabilizable"]

FALLBACKS = (None, "hold", "shift")
_STEP_KEYWORDS = ("x_ref", "u_ref", "y_ref", "u_prev", "dynamics", "constraints", "u_linear")
_F64 = np.dtype(np.float64)
TERMINAL_SETS = (None, "equality", "invariant", "(H, h)")


class MPCResult:
    """The outcome of one :meth:`LinearMPC.solve`.

    The plan (``u``, ``x``, ``cost``, the slacks) is read out of the solver's answer when first read: a loop that
    uses only ``u[0]`` (or :meth:`LinearMPC.control`) never pays for the trajectory.

    Attributes
    ----------
    u : numpy.ndarray, shape (N, m)
        Planned inputs ``u_0 .. u_{N-1}``.
    x : numpy.ndarray, shape (N+1, n)
        Predicted states ``x_0 .. x_N`` (``x_0`` is the given initial state).
    cost : float
        The cost of the returned plan ``(x, u)``, recomputed from it in the project's convention,
        ``sum_{k<N} (x_k - r_k)'G(x_k - r_k) + (u_k - r^u_k)'E(u_k - r^u_k) + (x_N - r_N)'P(x_N - r_N)`` (no 1/2),
        plus the output, input-rate and slack penalties when those are on (not the solver's own objective).
        With no references it is exactly ``J`` of equ5/equ6.
    status : str
        ``"optimal"`` on every backend for a returned solution (the vocabulary of
        :data:`linear_mpc.backends.STATUSES`); a fallback plan keeps the failure's kind (``"infeasible"``, ...).
        It says *what* came back, not *how*: a plan recovered by a cold retry or the active-set fallback is the
        same optimum (checked against Clarabel to 1e-5 in ``tests/test_solver_edges.py``), so it is
        ``"optimal"`` too, and callers that test ``status == "optimal"`` (the safety filter, the benchmarks, the
        tests) keep working. Which path answered is :attr:`path`; the solvers' own words are in
        :attr:`solver_status` (after a recovery, e.g. ``"solved inaccurate (40000 iterations), then DAQP:
        optimal"``).
    solve_time : float
        Wall-clock seconds of the ``solve`` call (data update and solve; the plan is read out when first read).
    iterations : int or None
        Solver iterations (None where the solver does not report them: CasADi's osqp plugin).
    slack_x : numpy.ndarray or None, shape (N, n)
        Slack of the soft state bounds at steps 1..N (row k-1 for step k; zero for hard components);
        None when no state bound is soft.
    slack_c : numpy.ndarray or None, shape (N+1, p)
        Slack of the soft polytopic rows; None when they are hard or absent.
    solver : str
        Backend name.
    fallback : str or None
        ``"hold"`` or ``"shift"`` when the solve failed and the opt-in fallback produced this plan, else None.
    error : str or None
        The failure message when ``fallback`` is set (an infeasibility's diagnosis, the linear program of
        :mod:`linear_mpc.diagnose`, runs when this is first read).
    solver_status : str
        The backend's own status text (``"solved"`` for OSQP, ``"optimal"`` for DAQP, CasADi's return status).
    path : str
        Which path answered: ``"warm"`` (warm-started solve), ``"cold"`` (a fresh set-up), or a recovery of
        :data:`linear_mpc.backends.RECOVERIES` (``"cold retry"``, ...); ``""`` where not reported.
    """

    __slots__ = ("_u", "_x", "_cost", "_slack_x", "_slack_c", "_expand", "status", "solve_time", "iterations",
                 "solver", "fallback", "_error", "solver_status", "path")

    def __init__(self, u: np.ndarray, x: np.ndarray, cost: float, status: str, solve_time: float,
                 iterations: int | None, slack_x: np.ndarray | None = None, slack_c: np.ndarray | None = None,
                 solver: str = "", fallback: str | None = None, error: str | BaseException | None = None,
                 solver_status: str = "", path: str = "") -> None:
        self._u, self._x, self._cost, self._slack_x, self._slack_c = u, x, cost, slack_x, slack_c
        self._expand = None
        self.status, self.solve_time, self.iterations, self.solver = status, solve_time, iterations, solver
        self.fallback, self._error, self.solver_status, self.path = fallback, error, solver_status, path

    error = ErrorText()

    @classmethod
    def _lazy(cls, expand: Any, status: str, solve_time: float, iterations: int | None, solver: str,
              solver_status: str, path: str) -> MPCResult:
        """A result whose plan ``expand() -> (u, x, cost, slack_x, slack_c)`` computes when first read."""
        r = cls.__new__(cls)
        r._expand = expand
        r.status, r.solve_time, r.iterations, r.solver = status, solve_time, iterations, solver
        r.fallback = r._error = None
        r.solver_status, r.path = solver_status, path
        return r

    def _read(self) -> None:
        if self._expand is not None:
            self._u, self._x, self._cost, self._slack_x, self._slack_c = self._expand()
            self._expand = None

    def _get(name: str):  # noqa: N805 (a property factory run in the class body)
        def get(self):
            self._read()
            return getattr(self, name)

        def put(self, value):
            self._read()
            setattr(self, name, value)

        return property(get, put)

    u = _get("_u")
    x = _get("_x")
    cost = _get("_cost")
    slack_x = _get("_slack_x")
    slack_c = _get("_slack_c")
    del _get

    def __getstate__(self) -> dict:
        self._read()  # a pickled (or copied) result carries its plan, not the read-out function
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, v)

    def __repr__(self) -> str:
        self._read()
        fields = ", ".join(f"{k}={getattr(self, k)!r}" for k in ("u", "x", "cost", "status", "solve_time",
                                                                  "iterations", "slack_x", "slack_c", "solver",
                                                                  "fallback", "error", "solver_status", "path"))
        return f"MPCResult({fields})"


def is_stabilizable(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> bool:
    """PBH test: ``rank [A - lambda I, B] = n`` for every eigenvalue with ``|lambda| >= 1``.

    Parameters
    ----------
    A : numpy.ndarray, shape (n, n)
        State matrix (discrete time).
    B : numpy.ndarray, shape (n, m)
        Input matrix.
    tol : float, default 1e-9
        Relative rank tolerance.

    Returns
    -------
    bool
        Whether (A, B) is stabilisable.
    """
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1 - 1e-12:
            M = np.hstack([A - lam * np.eye(n), B])
            s = np.linalg.svd(M, compute_uv=False)
            if s[-1] <= tol * max(1.0, s[0]):
                return False
    return True


def dare_terminal(A: np.ndarray, B: np.ndarray, G: np.ndarray, E: np.ndarray, S: np.ndarray | None = None
                  ) -> np.ndarray:
    """The DARE solution ``X`` of ``(A, B, G, E)`` via ``control.dare`` (which returns ``(X, L, G)``).

    Parameters
    ----------
    A, B : numpy.ndarray
        Discrete dynamics.
    G, E : numpy.ndarray
        State and input weights (``E`` positive definite).
    S : numpy.ndarray, optional
        Cross weight (n, m) of ``2 x'S u`` (outputs with a feedthrough ``D``: ``S = C'Qy D``).

    Returns
    -------
    numpy.ndarray
        The stabilising solution ``P`` (symmetrised).

    Raises
    ------
    ValueError
        When (A, B) is not stabilisable or the DARE has no stabilising solution.
    """
    if not is_stabilizable(A, B):
        raise ValueError("P='dare' needs a stabilisable (A, B): some unstable mode is not reachable from the inputs")
    import control

    if np.min(np.linalg.eigvalsh(0.5 * (E + E.T))) <= 1e-12 * max(1.0, float(np.max(np.abs(E)))):
        raise ValueError("P='dare' needs a positive definite input weight E (the DARE of (A, B, G, E)); with a "
                         "rate-only penalty give P as an array")
    try:
        X, _, _ = control.dare(A, B, G, E, S) if S is not None else control.dare(A, B, G, E)
    except Exception as exc:  # python-control raises ControlArgument / LinAlgError variants
        raise ValueError(f"P='dare': the DARE of (A, B, G, E) has no stabilising solution ({exc})") from exc
    X = np.asarray(X, dtype=float)
    return 0.5 * (X + X.T)


def _bound(name: str, value: Any, size: int, default: float) -> np.ndarray:
    if value is None:
        return np.full(size, default)
    arr = np.asarray(value, dtype=float) if np.ndim(value) else np.full(size, float(value))
    arr = as_array(name, arr, shape=(size,), finite=False)
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} must not contain NaN (use -inf/inf for no bound)")
    return arr


def _seq(name: str, value: Any, steps: int, shape: tuple[int, ...], finite: bool = True) -> np.ndarray:
    """A per-stage array: either one ``shape`` value (broadcast) or ``(steps, *shape)``."""
    arr = np.asarray(value, dtype=float) if not isinstance(value, np.ndarray) else value.astype(float, copy=False)
    if arr.shape == shape:
        arr = np.broadcast_to(arr, (steps, *shape))
    want = "(" + ", ".join(str(s) for s in (steps, *shape)) + ")"
    if arr.shape != (steps, *shape):
        single = "(" + ", ".join(str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {single} or {want}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must have finite entries (no NaN or inf)")
    if not finite and np.any(np.isnan(arr)):
        raise ValueError(f"{name} must not contain NaN")
    return arr



def constraint_rows(constraints: Any, n_constraints: int | None, N: int, n: int) -> int:
    """The number of polytopic rows ``p``, from ``constraints=(C, D, lb, ub)`` or ``n_constraints`` (0 if neither).

    Parameters
    ----------
    constraints : tuple or None
        ``(C, D, lb, ub)`` with ``C`` of shape (p, n) or (N+1, p, n).
    n_constraints : int or None
        Rows declared without values (they are given to each ``solve``); must match ``C`` when both are given.
    N, n : int
        Horizon and state dimension.

    Returns
    -------
    int
        ``p``.
    """
    p = n_constraints
    if constraints is not None:
        if not isinstance(constraints, tuple | list) or len(constraints) != 4:
            raise ValueError("constraints must be a tuple (C, D, lb, ub)")
        Cp = np.asarray(constraints[0], dtype=float)
        if Cp.ndim not in (2, 3) or Cp.shape[-1] != n:
            raise ValueError(f"constraints C must have shape (p, {n}) or ({N + 1}, p, {n}), got {Cp.shape}")
        if p is not None and p != Cp.shape[-2]:
            raise ValueError(f"n_constraints must match the rows of C ({Cp.shape[-2]}), got {p}")
        p = Cp.shape[-2]
    elif p is not None:
        check_positive("n_constraints", p, integer=True)
    return int(p or 0)


def parse_constraints(
    constraints: Any, N: int, n: int, m: int, p: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k`` (shared by LinearMPC and NonlinearMPC).

    Parameters
    ----------
    constraints : tuple
        ``(C, D, lb, ub)``: ``C`` (p, n) or (N+1, p, n), ``D`` (p, m) or (N, p, m), ``lb``/``ub`` (p,) or (N+1, p).
    N, n, m, p : int
        Horizon, state, input and row dimensions.

    Returns
    -------
    tuple of numpy.ndarray
        ``C`` (N+1, p, n), ``D`` (N, p, m), ``lb`` and ``ub`` (N+1, p).
    """
    if not isinstance(constraints, tuple | list) or len(constraints) != 4:
        raise ValueError("constraints must be a tuple (C, D, lb, ub)")
    C = _seq("constraints C", constraints[0], N + 1, (p, n))
    D = _seq("constraints D", constraints[1], N, (p, m))
    lb = _seq("constraints lb", constraints[2], N + 1, (p,), finite=False)
    ub = _seq("constraints ub", constraints[3], N + 1, (p,), finite=False)
    bad = np.argwhere(lb > ub)
    if bad.size:
        k, i = bad[0]
        raise ValueError(f"constraints lb must be <= ub; row {i} at step {k} has lb={lb[k, i]} > ub={ub[k, i]}")
    return C, D, lb, ub


class LinearMPC:
    """Linear MPC, equ5 (``P=None``) and equ6 (``P`` an array or ``"dare"``), on OSQP, DAQP or CasADi.

    Solves ``min sum_{k=0}^{N-1} (x_k'G x_k + u_k'E u_k) + x_N'P x_N`` subject to
    ``x_{k+1} = A_k x_k + B_k u_k + c_k``, ``x_0 = x0``, the box bounds (states at steps 1..N, inputs at
    0..N-1), optional polytopic rows, output bounds, a terminal set and soft state bounds. The cost convention
    has no 1/2 on every backend.

    **The k = 0 rule.** ``x_0`` is the measured state, not a decision: no constraint on the state alone is imposed
    at k = 0. State box bounds apply to ``x_1 .. x_N``; a polytopic row whose input part ``D_0`` is zero is
    inactive at k = 0; an output row without feedthrough applies at k = 1..N. A measured state outside a state
    constraint is therefore not an infeasibility of the plan: the plan is infeasible (``InfeasibleError``, on every
    backend, warm or cold) only when no admissible input sequence brings the predictions inside from k = 1 on.
    Rows with an input part constrain ``u_0`` and apply at k = 0.

    Parameters
    ----------
    model : control.StateSpace or tuple (A, B)
        A discrete ``StateSpace`` is used as is; a continuous one needs ``dt`` and is discretised exactly
        (ZOH, :func:`linear_mpc.discretize`); a tuple holds discrete-time ``(A, B)`` (continuous-time with
        ``continuous=True`` and ``dt``). A ``StateSpace`` with a non-zero ``D`` is refused unless ``D=`` is given.
    G : array_like, shape (n, n)
        Stage state weight, symmetric PSD. Alias ``Q``.
    E : array_like, shape (m, m)
        Stage input weight, symmetric PD; PSD (even zero) when ``rate_weight`` is positive definite. Alias ``R``.
    horizon : int
        Prediction horizon ``N >= 1``.
    P : None, array_like (n, n) or "dare", optional
        Terminal weight: None is equ5 (no terminal cost), an array is equ6, ``"dare"`` is the DARE solution
        of ``(A, B, G, E)`` (needs a stabilisable ``(A, B)`` and a PD ``E``; with outputs, of the total weights).
    x_min, x_max : array_like (n,) or float, optional
        State bounds on ``x_1 .. x_N`` (``-inf``/``inf`` entries: no bound). ``x_0`` is the measurement and is
        never constrained.
    u_min, u_max : array_like (m,) or float, optional
        Input bounds on ``u_0 .. u_{N-1}`` (always hard).
    solver : {"osqp", "daqp", "casadi"}, default "osqp"
        Backend: sparse OSQP set up once; condensed dense DAQP; CasADi's ``conic`` (``plugin`` selects).
    **options
        Keyword-only extras:

        ``Q``, ``R`` : aliases of ``G``, ``E`` (give one of each pair).
        ``dt`` : float, sample time for a continuous ``StateSpace`` (also the timebase of :meth:`to_iosystem`);
        ``mpc.dt`` is None when unknown. ``continuous`` : bool, the tuple ``(A, B)`` is continuous-time (needs
        ``dt``; discretised by ZOH).
        ``terminal_set`` : None; ``"equality"`` (``x_N = x_ref[N]``, zero without a reference); ``"invariant"``
        (the maximal positively invariant set of the LQR closed loop ``u = -K x``, ``K`` the gain of the DARE of
        ``(A, B, G, E)`` that ``P="dare"`` uses, under the state, input and output bounds, by the LP iteration of
        :mod:`linear_mpc.sets`; around the origin); or ``(H, h)`` for ``H x_N <= h``. Stored at stage N only.
        ``C`` : (py, n) output map (a ``StateSpace`` model's ``C`` by default when any output option is given);
        ``D`` : (py, m) feedthrough (default zero); ``Qy`` : (py, py) PSD output weight in the stage cost,
        ``sum_{k<N} (y_k - y_ref)'Qy(y_k - y_ref)`` with ``y_k = C x_k + D u_k``; ``y_ref`` : (py,) or (N, py);
        ``y_min``, ``y_max`` : (py,) or float output bounds (hard; k = 1..N without ``D``, 0..N-1 with it).
        ``soft_x`` : bool or bool array (n,), which state bounds are soft (default False).
        ``slack_weights`` : (l1, l2), penalty ``l1 s + l2 s^2`` per slack (default (1e3, 1e2)).
        ``x_ref`` : (n,) or (N+1, n) default state reference; ``u_ref`` : (m,) or (N, m) input reference.
        ``rate_weight`` : (m, m) PSD, or a scalar/(m,) diagonal; adds ``sum_k du_k' R_d du_k`` with
        ``du_0 = u_0 - u_prev``.
        ``stage_weights`` : ``(G_k, E_k)``, the cost's weights per stage k < N, ``G_k`` (n, n) or (N, n, n) PSD and
        ``E_k`` (m, m) or (N, m, m) (each PD, or PSD with a PD ``rate_weight``), in place of ``G`` and ``E`` in the
        cost (Hessian and reference terms); ``G`` and ``E`` stay the design weights of ``P="dare"`` and
        ``terminal_set="invariant"``. E.g. a safety filter's ``||u_0 - u_L||^2_R + w sum_k ||u_k - ..||^2_R`` is
        ``stage_weights=(0, [R, wR, .., wR])`` with its linear part per solve as ``u_linear``.
        ``constraints`` : ``(C, D, lb, ub)`` polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k``, k = 0..N
        (``D`` for k < N), with ``C`` (p, n) or (N+1, p, n), ``D`` (p, m) or (N, p, m), ``lb``/``ub`` (p,)
        or (N+1, p). ``p`` is fixed here; values may change per :meth:`solve`. The QP stores only the nonzeros.
        ``n_constraints`` : int, declare ``p`` without default values (rows inactive until given per solve).
        ``soft_constraints`` : bool, soften the polytopic rows (same slack weights).
        ``fallback`` : None, ``"hold"`` (repeat the last input) or ``"shift"`` (shift the last plan) on failure.
        ``solver_options`` : a preset name (``"default"``, ``"strict"``) or a dict of backend settings merged over
        the default (OSQP settings, ``daqp.Model().settings`` names, ``casadi.conic`` options); unknown names
        raise ValueError listing the valid ones. ``plugin`` : str, the CasADi conic plugin (default ``"osqp"``).

    Attributes
    ----------
    dt : float or None
        Sample time (None when unknown; never True).
    terminal_set : None or str
        ``None``, ``"equality"``, ``"invariant"`` or ``"(H, h)"``.
    terminal_rows : tuple or None
        The terminal rows ``(H, lo, hi)`` of ``lo <= H x_N <= hi`` (for ``"invariant"``: the computed set).
    terminal_gain : numpy.ndarray
        The LQR gain ``K`` (``u = -K x``) of the invariant set (``terminal_set="invariant"`` only).
    output : tuple or None
        ``(C, D, Qy, y_min, y_max)`` when outputs are given.

    Raises
    ------
    ValueError
        Bad shapes, non-finite entries, G or P not symmetric PSD, E not PD (not PSD with a PD ``rate_weight``),
        a lower bound above its upper bound, ``P="dare"`` with a non-stabilisable ``(A, B)``, an unknown solver,
        terminal set or preset, a ``StateSpace`` with a non-zero ``D`` and no ``D=``.
    TypeError
        Unknown keyword arguments.
    """

    _OPTIONS = (
        "Q",
        "R",
        "dt",
        "continuous",
        "soft_x",
        "slack_weights",
        "x_ref",
        "u_ref",
        "rate_weight",
        "constraints",
        "n_constraints",
        "soft_constraints",
        "fallback",
        "solver_options",
        "plugin",
        "dynamics_sparsity",
        "terminal_set",
        "C",
        "D",
        "Qy",
        "y_ref",
        "y_min",
        "y_max",
        "stage_weights",
    )

    def __init__(
        self,
        model: Any,
        G: Any = None,
        E: Any = None,
        horizon: int | None = None,
        P: Any = None,
        *,
        x_min: Any = None,
        x_max: Any = None,
        u_min: Any = None,
        u_max: Any = None,
        solver: str = "osqp",
        **options: Any,
    ) -> None:
        reject_unknown("LinearMPC", options, self._OPTIONS)
        check_choice("solver", solver, SOLVERS)
        continuous = options.get("continuous", False)
        if not isinstance(continuous, bool | np.bool_):
            raise ValueError(f"continuous must be True or False, got {continuous!r}")
        if continuous:
            if not isinstance(model, tuple | list):
                raise ValueError("continuous=True is for a tuple (A, B); a control.StateSpace carries its own "
                                 "timebase (dt == 0: continuous)")
            if options.get("dt") is None:
                raise ValueError("continuous=True needs dt: the sample time > 0 of the ZOH discretisation")
            A, B = discretize(model[0], model[1], options["dt"])
            self.dt: float | None = float(options["dt"])
        else:
            A, B, dt = as_discrete_model(model, options.get("dt"))
            self.dt = None if dt is True else float(dt)
        n, m = B.shape
        self.A, self.B, self.n, self.m = A, B, n, m
        G = self._alias("G", G, "Q", options.get("Q"))
        E = self._alias("E", E, "R", options.get("R"))
        if horizon is None:
            raise ValueError("horizon must be given: an integer N >= 1")
        check_positive("horizon", horizon, integer=True)
        self.N = N = int(horizon)
        G = check_symmetric_psd("G", as_array("G", G, shape=(n, n)))

        rate = options.get("rate_weight")
        if rate is not None:
            if np.ndim(rate) == 0:
                rate = float(rate) * np.eye(m)
            elif np.ndim(rate) == 1:
                rate = np.diag(as_array("rate_weight", rate, shape=(m,)))
            rate = check_symmetric_psd("rate_weight", as_array("rate_weight", rate, shape=(m, m)))
        rate_pd = rate is not None and float(np.min(np.linalg.eigvalsh(rate))) > 1e-12 * max(
            1.0, float(np.max(np.abs(rate))))
        E = self._check_E(as_array("E", E, shape=(m, m)), rate_pd)

        output = self._parse_outputs(model, options)
        S = None
        Gt, Et = G, E
        if output is not None and output[2] is not None:
            Cy, Dy, Qy = output[0], output[1], output[2]
            Gt, Et = G + Cy.T @ Qy @ Cy, E + Dy.T @ Qy @ Dy
            S = Cy.T @ Qy @ Dy if np.any(Dy) else None
        if P is None:
            Pm = np.zeros((n, n))
        elif isinstance(P, str):
            if P != "dare":
                raise ValueError(f"P must be None, an (n, n) array or 'dare', got {P!r}")
            Pm = dare_terminal(A, B, Gt, Et, S)
        else:
            Pm = check_symmetric_psd("P", as_array("P", P, shape=(n, n)))
        self.G, self.E, self.P = G, E, Pm
        self.terminal = "none" if P is None else ("dare" if isinstance(P, str) else "given")
        stage = self._stage_weights(options.get("stage_weights"), rate_pd)

        self.x_min = _bound("x_min", x_min, n, -np.inf)
        self.x_max = _bound("x_max", x_max, n, np.inf)
        self.u_min = _bound("u_min", u_min, m, -np.inf)
        self.u_max = _bound("u_max", u_max, m, np.inf)
        for lo, hi, ln, hn in ((self.x_min, self.x_max, "x_min", "x_max"), (self.u_min, self.u_max, "u_min", "u_max")):
            bad = np.flatnonzero(lo > hi)
            if bad.size:
                raise ValueError(f"{ln} must be <= {hn} elementwise; component {int(bad[0])} has "
                                 f"{ln}={lo[bad[0]]} > {hn}={hi[bad[0]]}")

        soft_x = options.get("soft_x", False)
        if isinstance(soft_x, bool | np.bool_):
            soft_mask = np.full(n, bool(soft_x))
        else:
            soft_mask = np.asarray(soft_x)
            if soft_mask.shape != (n,) or soft_mask.dtype != bool:
                raise ValueError(f"soft_x must be a bool or a bool array of shape ({n},), got {soft_x!r}")
        sw = options.get("slack_weights", (1e3, 1e2))
        sw = as_array("slack_weights", sw, shape=(2,))
        if np.any(sw < 0) or (sw[0] == 0 and sw[1] == 0):
            raise ValueError(f"slack_weights must be (l1, l2) with l1, l2 >= 0 and not both 0, got {tuple(sw)}")

        constraints = options.get("constraints")
        self.p = p = constraint_rows(constraints, options.get("n_constraints"), N, n)
        soft_c = bool(options.get("soft_constraints", False))

        fallback = options.get("fallback")
        check_choice("fallback", fallback, FALLBACKS)
        self.fallback = fallback
        self.solver = solver

        self.output = output
        self.py = 0 if output is None else output[0].shape[0]
        if output is not None:
            Cy, Dy, Qy, y_min, y_max = output
            qp_output = (Cy, Dy, Qy if Qy is not None else np.zeros((self.py, self.py)), y_min, y_max)
        else:
            qp_output = None
        term, term_eq = self._parse_terminal(options.get("terminal_set"), Gt, Et, S, output)
        ts = options.get("terminal_set")
        self.terminal_set = ts if ts is None or isinstance(ts, str) else "(H, h)"
        self.terminal_rows = term  # (H, lo, hi) or None

        sparsity = options.get("dynamics_sparsity", "model")
        check_choice("dynamics_sparsity", sparsity, ("model", "dense"))
        self.qp = QPData(A, B, G, E, Pm, N, self.x_min, self.x_max, self.u_min, self.u_max, soft_mask, p, soft_c,
                         sw[0], sw[1], rate, dense=sparsity == "dense", output=qp_output, terminal=term,
                         terminal_equality=term_eq, stage_weights=stage)
        self.rate = rate
        self._A_seq = np.broadcast_to(A, (N, n, n))
        self._B_seq = np.broadcast_to(B, (N, n, m))
        self._c_zero = np.zeros((N, n))
        self._custom_dynamics = self._custom_constraints = False
        self._constraints0 = (np.zeros((N + 1, p, n)), np.zeros((N, p, m)), np.full((N + 1, p), -np.inf),
                              np.full((N + 1, p), np.inf))  # declared rows without values are inactive
        if constraints is not None:
            self._constraints0 = self._parse_constraints(constraints)
            self.qp.set_polytopic(*self._constraints0)
        self._x_ref0 = np.zeros((N + 1, n)) if options.get("x_ref") is None else self._ref("x_ref", options["x_ref"],
                                                                                           N + 1, n)
        self._u_ref0 = np.zeros((N, m)) if options.get("u_ref") is None else self._ref("u_ref", options["u_ref"], N, m)
        if options.get("y_ref") is not None and (output is None or output[2] is None):
            raise ValueError("y_ref needs an output weight: give Qy= (and C=)")
        self._y_ref0 = np.zeros((N, self.py)) if options.get("y_ref") is None else self._ref(
            "y_ref", options["y_ref"], N, self.py)
        self._refs_default = True
        self.qp.set_refs(self._x_ref0, self._u_ref0, np.zeros(m), self._y_ref0)

        t0 = time.perf_counter()
        self.backend = make_backend(solver, self.qp, options.get("solver_options"), options.get("plugin"))
        self.setup_time = time.perf_counter() - t0
        self._u_last: np.ndarray | None = None
        self._plan_src: Any = None  # the last plan: an array, or the backend's Outcome (read out when needed)
        self._zero_m = np.zeros(m)
        self._n_shape = (n,)
        self._ulin_buf = np.zeros(N * m)  # u_linear on u_0 alone, padded with zeros

    # -- construction helpers ----------------------------------------------------------------------
    def _stage_weights(self, value: Any, rate_pd: bool) -> tuple[np.ndarray, np.ndarray] | None:
        """``stage_weights=(G_k, E_k)`` as ``(N, n, n)`` and ``(N, m, m)`` stacks, validated per stage (or None)."""
        if value is None:
            return None
        if not isinstance(value, tuple | list) or len(value) != 2:
            raise ValueError(f"stage_weights must be a pair (G_k, E_k) with G_k of shape ({self.n}, {self.n}) or "
                             f"({self.N}, {self.n}, {self.n}) and E_k of shape ({self.m}, {self.m}) or "
                             f"({self.N}, {self.m}, {self.m}), got {type(value).__name__}")
        G = np.asarray(value[0], dtype=float)
        G = G * np.eye(self.n) if G.ndim == 0 else G
        Gs = np.array(_seq("stage_weights G_k", G, self.N, (self.n, self.n)))
        Es = np.array(_seq("stage_weights E_k", value[1], self.N, (self.m, self.m)))
        for k in range(self.N):
            Gs[k] = check_symmetric_psd(f"stage_weights G_k (stage {k})", Gs[k])
            try:
                Es[k] = self._check_E(Es[k], rate_pd)
            except ValueError as exc:
                raise ValueError(f"stage_weights E_k (stage {k}): {exc}") from None
        return Gs, Es

    @staticmethod
    def _check_E(E: np.ndarray, rate_pd: bool) -> np.ndarray:
        """E symmetric PD, or PSD when the rate weight is PD (then the input Hessian is PD)."""
        scale = max(1.0, float(np.max(np.abs(E)))) if E.size else 1.0
        if not np.allclose(E, E.T, atol=1e-9 * scale, rtol=0):
            raise ValueError("E must be symmetric")
        E = 0.5 * (E + E.T)
        smallest = float(np.min(np.linalg.eigvalsh(E))) if E.size else 1.0
        if rate_pd:
            if smallest < -1e-9 * scale:
                raise ValueError(f"E must be positive semidefinite (with a positive definite rate_weight), smallest "
                                 f"eigenvalue {smallest:.3g}")
        elif smallest <= 1e-12 * scale:
            raise ValueError(f"E must be positive definite (smallest eigenvalue {smallest:.3g}); a positive "
                             "semidefinite E (even zero) needs a positive definite rate_weight")
        return E

    def _parse_outputs(self, model: Any, options: dict) -> tuple | None:
        """``(C, D, Qy or None, y_min, y_max)`` from the output options, or None without outputs."""
        n, m = self.n, self.m
        model_D = getattr(model, "D", None) if not isinstance(model, tuple | list) else None
        model_D = None if model_D is None else np.asarray(model_D, dtype=float)
        given_D = options.get("D")
        if model_D is not None and np.any(model_D != 0) and given_D is None:
            raise ValueError("model has a non-zero feedthrough D; pass D= (e.g. D=model.D, with C=model.C by "
                             "default) to use y = C x + D u in the output weight and bounds, or a model with D = 0")
        keys = ("C", "D", "Qy", "y_ref", "y_min", "y_max")
        if all(options.get(k) is None for k in keys):
            return None
        C = options.get("C")
        if C is None:
            if isinstance(model, tuple | list) or getattr(model, "C", None) is None:
                raise ValueError("the output options (Qy, y_ref, y_min, y_max, D) need the output map C= of shape "
                                 f"(py, {n})")
            C = np.asarray(model.C, dtype=float)
        C = as_array("C", np.atleast_2d(np.asarray(C, dtype=float)))
        if C.ndim != 2 or C.shape[1] != n:
            raise ValueError(f"C must have shape (py, {n}), got {C.shape}")
        py = C.shape[0]
        if given_D is None:
            D = np.zeros((py, m))
        else:
            D = as_array("D", np.asarray(given_D, dtype=float).reshape(-1, m) if np.size(given_D) == py * m
                         else given_D, shape=(py, m))
        Qy = options.get("Qy")
        if Qy is not None:
            if np.ndim(Qy) == 0:
                Qy = float(Qy) * np.eye(py)
            elif np.ndim(Qy) == 1:
                Qy = np.diag(as_array("Qy", Qy, shape=(py,)))
            Qy = check_symmetric_psd("Qy", as_array("Qy", Qy, shape=(py, py)))
        y_min = _bound("y_min", options.get("y_min"), py, -np.inf)
        y_max = _bound("y_max", options.get("y_max"), py, np.inf)
        bad = np.flatnonzero(y_min > y_max)
        if bad.size:
            raise ValueError(f"y_min must be <= y_max elementwise; component {int(bad[0])} has "
                             f"y_min={y_min[bad[0]]} > y_max={y_max[bad[0]]}")
        return C, D, Qy, y_min, y_max

    def _parse_terminal(self, ts: Any, Gt: np.ndarray, Et: np.ndarray, S: np.ndarray | None,
                        output: tuple | None) -> tuple[tuple | None, bool]:
        """The terminal rows ``(H, lo, hi)`` and whether they follow the state reference (``"equality"``)."""
        n = self.n
        if ts is None:
            return None, False
        if isinstance(ts, str):
            if ts == "equality":
                return (np.eye(n), np.zeros(n), np.zeros(n)), True
            if ts == "invariant":
                from linear_mpc.sets import lqr_invariant_set

                if np.min(np.linalg.eigvalsh(Et)) <= 1e-12:
                    raise ValueError("terminal_set='invariant' needs the LQR gain of (A, B, G, E): E must be positive "
                                     "definite")
                if not is_stabilizable(self.A, self.B):
                    raise ValueError("terminal_set='invariant' needs a stabilisable (A, B)")
                Pd = dare_terminal(self.A, self.B, Gt, Et, S)
                BtP = self.B.T @ Pd
                K = np.linalg.solve(Et + BtP @ self.B, BtP @ self.A + (S.T if S is not None else 0.0))
                extra = None
                if output is not None:
                    Cy, Dy, _, y_min, y_max = output
                    Ccl = Cy - Dy @ K
                    extra = (np.vstack([Ccl, -Ccl]), np.r_[y_max, -y_min])
                H, h = lqr_invariant_set(self.A, self.B, K, self.x_min, self.x_max, self.u_min, self.u_max,
                                         extra=extra)
                self.terminal_gain = K
                return (H, np.full(len(h), -np.inf), h), False
            raise ValueError(f"terminal_set must be one of None, 'equality', 'invariant' or a pair (H, h), got {ts!r}")
        if not isinstance(ts, tuple | list) or len(ts) != 2:
            raise ValueError(f"terminal_set must be one of None, 'equality', 'invariant' or a pair (H, h), got {ts!r}")
        H = as_array("terminal_set H", np.atleast_2d(np.asarray(ts[0], dtype=float)))
        if H.ndim != 2 or H.shape[1] != n:
            raise ValueError(f"terminal_set H must have shape (r, {n}), got {H.shape}")
        h = _bound("terminal_set h", ts[1], H.shape[0], np.inf)
        return (H, np.full(H.shape[0], -np.inf), h), False

    # -- helpers -----------------------------------------------------------------------------------
    @staticmethod
    def _alias(name, value, alias, alias_value):
        if value is not None and alias_value is not None:
            raise ValueError(f"give {name} or its alias {alias}, not both")
        value = value if value is not None else alias_value
        if value is None:
            raise ValueError(f"{name} (alias {alias}) is required")
        return value

    @staticmethod
    def _ref(name, value, steps, size):
        arr = np.asarray(value, dtype=float)
        if arr.shape == (size,):
            arr = np.broadcast_to(arr, (steps, size))
        if arr.shape != (steps, size):
            raise ValueError(f"{name} must have shape ({size},) or ({steps}, {size}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must have finite entries (no NaN or inf)")
        return np.array(arr)

    def _parse_constraints(self, constraints: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return parse_constraints(constraints, self.N, self.n, self.m, self.p)

    # -- solving -----------------------------------------------------------------------------------
    def _vector(self, name: str, value: Any, size: int) -> np.ndarray:
        """A state-like vector: shape (size,) or any shape with ``size`` entries ((1, size), (size, 1), ...)."""
        arr = np.asarray(value)
        if np.iscomplexobj(arr):
            raise ValueError(f"{name} must be real, got a complex array (pass its real part if that is meant)")
        try:
            arr = arr.astype(float, copy=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a real array of shape ({size},), got {value!r}") from exc
        if arr.shape != (size,):
            if arr.size != size:
                raise ValueError(f"{name} must have shape ({size},) (or any shape with {size} entries), "
                                 f"got {arr.shape}")
            arr = arr.reshape(size)
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must have finite entries (no NaN or inf)")
        return arr

    def solve(
        self,
        x0: Any,
        *,
        x_ref: Any = None,
        u_ref: Any = None,
        y_ref: Any = None,
        u_prev: Any = None,
        dynamics: Any = None,
        constraints: Any = None,
        u_linear: Any = None,
    ) -> MPCResult:
        """Solve the MPC problem from ``x0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Current state (any shape with n real entries, e.g. (1, n)).
        x_ref : array_like (n,) or (N+1, n), optional
            State reference for this solve (default: the one given at construction, else 0).
        u_ref : array_like (m,) or (N, m), optional
            Input reference for this solve.
        y_ref : array_like (py,) or (N, py), optional
            Output reference for this solve (needs ``Qy``).
        u_prev : array_like (m,), optional
            Previous input for the input-rate penalty (default: the last planned first input, 0 at first); any
            shape with m entries.
        dynamics : tuple, optional
            ``(A_k, B_k)`` or ``(A_k, B_k, c_k)`` for ``x_{k+1} = A_k x_k + B_k u_k + c_k``; each either one
            matrix/vector for all stages or a stack over k = 0..N-1 ((N, n, n), (N, n, m), (N, n)). The
            matrices keep the QP's sparsity pattern: OSQP updates only values. Omitted: the model's own
            ``(A, B)`` and ``c = 0`` (per-solve dynamics do not carry over to the next solve).
        constraints : tuple, optional
            ``(C, D, lb, ub)`` values for the ``p`` polytopic rows declared at construction, for this solve
            (omitted: the values given at construction; rows declared by ``n_constraints`` alone are inactive).
        u_linear : array_like (m,) or (N, m), optional
            A linear term ``sum_k l_k' u_k`` added to the cost of this solve only ((m,): on ``u_0`` alone); the
            reported cost includes it. The DAQP backend adds it to its condensed linear term with a precomputed
            product (its other constants are not formed again).

        Returns
        -------
        MPCResult
            The plan, its cost in the project's convention, status, timing and slacks.

        Raises
        ------
        InfeasibleError
            The hard constraints cannot be met (on every backend, warm or cold); the message names the bound,
            step and component.
        SolverError
            The solver stopped early (iteration limit, numerical trouble), with its status.
        ValueError
            Bad input.
        """
        t0 = time.perf_counter()
        if u_linear is not None or self.qp.ulin_on:
            self._set_u_linear(u_linear)
        x0 = self._prepare(x0, x_ref, u_ref, y_ref, u_prev, dynamics, constraints)
        return self._answer(self.backend.solve(), x0, t0)

    def _solve_linear_term(self, x0: Any, lin: np.ndarray) -> MPCResult:
        """:meth:`solve` from ``x0`` with the model's dynamics and the per-solve linear term ``lin``, an (N, m) float64
        array with finite entries that the caller made (the safety filter's cost): not validated again."""
        t0 = time.perf_counter()
        self.qp.set_u_linear(lin.ravel())
        x0 = self._prepare(x0, None, None, None, None, None, None)
        return self._answer(self.backend.solve(), x0, t0)

    def _answer(self, out: Any, x0: np.ndarray, t0: float) -> MPCResult:
        """The result of the backend's outcome ``out`` (the typed error or the fallback when it failed)."""
        if out.kind != "optimal":
            return self._fail(out, x0, t0)
        self._plan_src = out
        self._u_last = out.u0
        return MPCResult._lazy(self._read_out(out), "optimal", time.perf_counter() - t0, out.iterations, self.solver,
                               out.status, out.path)

    def _prepare(self, x0: Any, x_ref: Any, u_ref: Any, y_ref: Any, u_prev: Any, dynamics: Any,
                 constraints: Any) -> np.ndarray:
        """Validate the step's inputs and write them into the QP; returns ``x0`` as a float array.

        The common step (a float64 state of shape (n,), nothing else given, nothing to undo from the last solve)
        checks only that the state is finite and writes it; anything else takes the full validation.
        """
        if (dynamics is None and constraints is None and x_ref is None and u_ref is None and y_ref is None
                and u_prev is None and self._refs_default and not self._custom_dynamics
                and not self._custom_constraints):
            return self._prepare_plain(x0)
        x0 = self._vector("x0", x0, self.n)
        qp = self.qp
        n = self.n
        qp.l[:n] = x0
        qp.u[:n] = x0
        if dynamics is not None:
            if not isinstance(dynamics, tuple | list) or len(dynamics) not in (2, 3):
                raise ValueError("dynamics must be a tuple (A_k, B_k) or (A_k, B_k, c_k)")
            As = _seq("dynamics A", dynamics[0], self.N, (self.n, self.n))
            Bs = _seq("dynamics B", dynamics[1], self.N, (self.n, self.m))
            cs = self._c_zero if len(dynamics) == 2 or dynamics[2] is None else _seq("dynamics c", dynamics[2],
                                                                                       self.N, (self.n,))
            qp.set_dynamics(As, Bs, cs)
            self._custom_dynamics = True
        elif self._custom_dynamics:
            qp.set_dynamics(self._A_seq, self._B_seq, self._c_zero)  # back to the model's own (A, B)
            self._custom_dynamics = False
        if constraints is not None:
            if self.p == 0:
                raise ValueError("constraints given to solve() but none declared: pass constraints= or "
                                 "n_constraints= to LinearMPC")
            qp.set_polytopic(*self._parse_constraints(constraints))
            self._custom_constraints = True
        elif self._custom_constraints:
            qp.set_polytopic(*self._constraints0)  # back to the values given at construction
            self._custom_constraints = False
        if y_ref is not None and (self.output is None or self.output[2] is None):
            raise ValueError("y_ref needs an output weight: give Qy= (and C=) to LinearMPC")
        if u_prev is not None:
            up = self._vector("u_prev", u_prev, self.m)  # validated even when no rate penalty uses it
        else:
            up = self._u_last if self._u_last is not None else self._zero_m
        given = x_ref is not None or u_ref is not None or y_ref is not None
        if given or not self._refs_default:
            xr = self._x_ref0 if x_ref is None else self._ref("x_ref", x_ref, self.N + 1, self.n)
            ur = self._u_ref0 if u_ref is None else self._ref("u_ref", u_ref, self.N, self.m)
            yr = self._y_ref0 if y_ref is None else self._ref("y_ref", y_ref, self.N, self.py)
            qp.set_refs(xr, ur, up, yr)
            self._refs_default = not given
        elif self.rate is not None:
            qp.set_u_prev(up)
        return x0

    def _set_u_linear(self, value: Any) -> None:
        """Write the per-solve linear term on the inputs (None: clear the last one)."""
        if value is None:
            self.qp.set_u_linear(None)
            return
        N, m = self.N, self.m
        arr = value
        if not (arr.__class__ is np.ndarray and arr.dtype is _F64 and arr.shape in ((m,), (N, m))):
            arr = np.asarray(value)
            if arr.dtype == object or np.iscomplexobj(arr) or not np.issubdtype(arr.dtype, np.number):
                raise ValueError(f"u_linear must be a real array of shape ({m},) or ({N}, {m}), got {value!r}")
            arr = arr.astype(float)
            if arr.shape not in ((m,), (N, m)):
                raise ValueError(f"u_linear must have shape ({m},) (u_0 only) or ({N}, {m}), got {arr.shape}")
        s = arr.ravel().dot(arr.ravel())
        if s - s != 0.0 and not np.isfinite(arr).all():
            raise ValueError("u_linear must have finite entries (no NaN or inf)")
        if arr.shape == (m,):
            full = self._ulin_buf
            full[:m] = arr
            arr = full
        self.qp.set_u_linear(arr.ravel())

    def _prepare_plain(self, x0: Any) -> np.ndarray:
        """:meth:`_prepare` for a step that gives only the state (the model's dynamics, the default references)."""
        if x0.__class__ is np.ndarray and x0.dtype is _F64 and x0.shape == self._n_shape:
            # NaN or inf somewhere (or an overflowing sum: validated in full); a Python sum of the entries is
            # cheaper than any numpy reduction at these sizes (one call's overhead)
            if not _isfinite(sum(x0.tolist())):
                x0 = self._vector("x0", x0, self.n)
        else:
            x0 = self._vector("x0", x0, self.n)
        qp = self.qp
        qp.l0[...] = x0
        qp.u0[...] = x0
        if self.rate is not None:
            qp.set_u_prev(self._u_last if self._u_last is not None else self._zero_m)
        return x0

    def _read_out(self, out: Any):
        """The plan of ``out`` in the project's terms, computed when first read: ``(u, x, cost, slack_x, slack_c)``.

        Holds what the next solve overwrites (``x0``, ``q`` and the constant of the cost) by value.
        """
        qp = self.qp
        x0 = qp.l[: self.n].copy()
        q, const, H = qp.q.copy(), qp.const, qp.H

        def read():
            z = out.z  # the backend's own array, as before (OSQP's and DAQP's are fresh per solve)
            z[: qp.n] = x0  # x_0 is the measurement (the solver meets it to its tolerance)
            x, u, sx, sc = qp.split(z)
            cost = float(0.5 * z @ (H @ z) + q @ z + const)  # the cost of the returned plan, project's convention
            return u, x, cost, sx, sc

        return read

    def _fail(self, out: Any, x0: np.ndarray, t0: float) -> MPCResult:
        """The typed error of a failed solve (or the fallback plan, when one is on)."""
        exc: MPCError
        if out.kind == "infeasible":
            # diagnosed when read: a caller that catches the error (a fallback, the safety filter's backup, a
            # training loop counting failures) skips the linear program, 5-100x the failed solve
            # (benchmarks/infeasible_cost.py)
            return self._fallback(defer_diagnosis(self.qp, out.status), x0, out, t0)
        diag = diagnose_infeasibility(self.qp, out.status)
        if diag.bound is not None:
            # a solver that stops early on a problem the relaxed diagnosis proves infeasible is reported
            # as infeasible (OSQP can hit its iteration limit instead of detecting infeasibility)
            exc = diag
        else:
            exc = SolverError(f"the {self.solver} solver stopped without a solution: status {out.status!r} "
                              f"after {out.iterations} iterations", out.status)
        return self._fallback(exc, x0, out, t0)

    @property
    def _plan(self) -> np.ndarray | None:
        src = self._plan_src
        if src is not None and not isinstance(src, np.ndarray):
            qp = self.qp
            U = getattr(src, "inputs", None)  # the inputs without expanding the states (DAQP has them so)
            if U is None:
                U = src.z[qp.nX : qp.nX + qp.nU]
            src = self._plan_src = U.reshape(self.N, self.m)
        return src

    @_plan.setter
    def _plan(self, value: np.ndarray | None) -> None:
        self._plan_src = value

    def _fallback(self, exc: MPCError, x0: np.ndarray, out, t0: float) -> MPCResult:
        if self.fallback is None or self._plan is None:
            raise exc
        if self.fallback == "hold":
            u = np.tile(self._u_last, (self.N, 1))
        else:
            u = np.vstack([self._plan[1:], self._plan[-1:]])
        u = np.clip(u, self.u_min, self.u_max)
        qp = self.qp
        x = np.zeros((self.N + 1, self.n))
        x[0] = x0
        for k in range(self.N):
            x[k + 1] = qp.A_seq[k] @ x[k] + qp.B_seq[k] @ u[k] + qp.c_seq[k]
        z = np.zeros(qp.nz)
        z[: qp.nX] = x.ravel()
        z[qp.nX : qp.nX + qp.nU] = u.ravel()
        cost = qp.objective(z)
        self._plan = u
        self._u_last = u[0]
        # the status names the failure the error names (a solver stopping early on a problem the diagnosis proves
        # infeasible is "infeasible", as the InfeasibleError raised without a fallback)
        kind = "infeasible" if isinstance(exc, InfeasibleError) else out.kind
        return MPCResult(u, x, cost, kind, time.perf_counter() - t0, out.iterations, None, None, self.solver,
                         fallback=self.fallback, error=exc, solver_status=out.status, path=out.path)

    def control(self, x0: Any, **kwargs: Any) -> np.ndarray:
        """The first planned input ``u_0`` for state ``x0`` (keywords as :meth:`solve`).

        The same solve as :meth:`solve`, without reading the plan out: only ``u_0`` is formed (the full plan,
        :attr:`last_plan`, is read out of the solver's answer when asked for).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Current state.
        **kwargs
            ``x_ref``, ``u_ref``, ``y_ref``, ``u_prev``, ``dynamics``, ``constraints``, ``u_linear`` as in
            :meth:`solve`.

        Returns
        -------
        numpy.ndarray, shape (m,)
        """
        if kwargs:
            reject_unknown("control", kwargs, _STEP_KEYWORDS)
            if kwargs.get("u_linear") is not None or self.qp.ulin_on:
                self._set_u_linear(kwargs.get("u_linear"))
            x0 = self._prepare(x0, kwargs.get("x_ref"), kwargs.get("u_ref"), kwargs.get("y_ref"),
                               kwargs.get("u_prev"), kwargs.get("dynamics"), kwargs.get("constraints"))
        else:
            if self.qp.ulin_on:
                self.qp.set_u_linear(None)
            if self._refs_default and not self._custom_dynamics and not self._custom_constraints:
                x0 = self._prepare_plain(x0)
            else:
                x0 = self._prepare(x0, None, None, None, None, None, None)
        out = self.backend.solve()
        if out.kind != "optimal":
            return self._fail(out, x0, 0.0).u[0].copy()
        self._plan_src = out
        self._u_last = u0 = out.u0
        return u0.copy()

    # -- Controller protocol -----------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Forget the warm start, the last plan and the last input (``seed`` is unused: MPC is deterministic).

        Parameters
        ----------
        seed : int, optional
            Ignored; accepted for the :class:`mpc_bridge.Controller` protocol.
        """
        self.backend.reset()
        self._u_last = None
        self._plan_src = None

    def act(self, obs: Any) -> np.ndarray:
        """``control(obs)``: for environments whose observation is the state.

        Parameters
        ----------
        obs : array_like, shape (n,)
            The observation (the state).

        Returns
        -------
        numpy.ndarray, shape (m,)
        """
        return self.control(obs)

    @property
    def last_plan(self) -> np.ndarray | None:
        """The last plan ``u`` (N, m), or None after :meth:`reset`."""
        return self._plan

    def to_iosystem(self, **kwargs: Any):
        """A discrete-time ``control.NonlinearIOSystem`` (input: state, output: ``u_0``); see
        :func:`linear_mpc.iosys.create_mpc_iosystem`.

        Parameters
        ----------
        **kwargs
            Passed to :func:`linear_mpc.iosys.create_mpc_iosystem` (``dt``, ``name``).
        """
        from linear_mpc.iosys import create_mpc_iosystem

        return create_mpc_iosystem(self, **kwargs)

    def __repr__(self) -> str:
        return (f"LinearMPC(n={self.n}, m={self.m}, horizon={self.N}, terminal={self.terminal!r}, "
                f"solver={self.solver!r}, p={self.p})")
