"""Nonlinear models: successive-linearisation MPC and a CasADi + IPOPT nonlinear MPC (the true-model reference).

A model is ``f(x, u)``: a ``casadi.Function`` with two inputs, or a Python function that maps CasADi symbols
to an expression. It is the discrete map ``x_next = f(x, u)``, or, with ``continuous=True`` and ``dt``, the
vector field ``xdot = f(x, u)`` integrated over one sample by ``substeps`` RK4 steps.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from linear_mpc.errors import InfeasibleError, SolverError
from linear_mpc.mpc import LinearMPC, MPCResult, _bound, constraint_rows, parse_constraints
from mpc_bridge.checks import as_array, check_positive, check_positive_definite, check_symmetric_psd, reject_unknown

__all__ = ["discrete_model", "SuccessiveLinearizationMPC", "NonlinearMPC"]


def discrete_model(f: Any, n: int | None = None, m: int | None = None, *, dt: float | None = None,
                   continuous: bool = False, substeps: int = 1):
    """The discrete CasADi map ``F(x, u) -> x_next`` of a model.

    Parameters
    ----------
    f : casadi.Function or callable
        ``f(x, u)``: the next state (``continuous=False``) or the state derivative (``continuous=True``).
    n, m : int, optional
        State and input sizes; required when ``f`` is a plain callable, read from a ``casadi.Function``.
    dt : float, optional
        Sample time; required with ``continuous=True``.
    continuous : bool, default False
        Whether ``f`` is a vector field to integrate (RK4).
    substeps : int, default 1
        RK4 steps per sample.

    Returns
    -------
    F : casadi.Function
        ``F(x, u) -> x_next`` on SX symbols.
    n, m : int
        Sizes.
    """
    import casadi as ca

    if isinstance(f, ca.Function):
        if f.n_in() != 2 or f.n_out() < 1:
            raise ValueError(f"f must be a casadi.Function f(x, u) with 2 inputs, got {f.n_in()} inputs")
        n_f, m_f = f.size1_in(0), f.size1_in(1)
        if (n is not None and n != n_f) or (m is not None and m != m_f):
            raise ValueError(f"n, m must match the Function's input sizes ({n_f}, {m_f}), got ({n}, {m})")
        n, m = n_f, m_f
    elif callable(f):
        if n is None or m is None:
            raise ValueError("n and m (state and input sizes) are required when f is a plain callable")
    else:
        raise ValueError(f"f must be a casadi.Function or a callable f(x, u), got {type(f).__name__}")
    check_positive("n", n, integer=True)
    check_positive("m", m, integer=True)
    check_positive("substeps", substeps, integer=True)
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)

    def rhs(xx, uu):
        out = f(xx, uu)
        return out[0] if isinstance(out, list | tuple) else out

    if continuous:
        if dt is None:
            raise ValueError("dt is required with continuous=True: give the sample time > 0")
        check_positive("dt", dt)
        h = float(dt) / substeps
        xn = x
        for _ in range(substeps):
            k1 = rhs(xn, u)
            k2 = rhs(xn + h / 2 * k1, u)
            k3 = rhs(xn + h / 2 * k2, u)
            k4 = rhs(xn + h * k3, u)
            xn = xn + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        xn = rhs(x, u)
    xn = ca.vec(ca.SX(xn)) if not isinstance(xn, ca.SX) else ca.vec(xn)
    if xn.numel() != n:
        raise ValueError(f"f(x, u) must return {n} values, got {xn.numel()}")
    return ca.Function("F", [x, u], [xn], ["x", "u"], ["x_next"]), n, m


class SuccessiveLinearizationMPC:
    """MPC by successive linearisation of a nonlinear model, re-linearised around the shifted last plan.

    Each step: shift the last plan (``u_k <- u_{k+1}``, the last input repeated), roll the nonlinear model
    out from ``x0`` along it, linearise along that trajectory with CasADi's AD
    (``A_k = dF/dx``, ``B_k = dF/du``, ``c_k = F(xb_k, ub_k) - A_k xb_k - B_k ub_k``) and solve the LTV
    affine QP with :class:`LinearMPC`. ``iterations > 1`` repeats the linearise-solve around the new plan.

    Parameters
    ----------
    f : casadi.Function or callable
        Model ``f(x, u)`` (see :func:`discrete_model`).
    G : array_like (n, n)
        State weight (PSD). Alias ``Q``.
    E : array_like (m, m)
        Input weight (PD). Alias ``R``.
    horizon : int
        Horizon N.
    P : None, array_like or "dare", optional
        Terminal weight; ``"dare"`` uses the linearisation at ``(x_lin, u_lin)``.
    **options
        ``n``, ``m``, ``dt``, ``continuous``, ``substeps`` (model; see :func:`discrete_model`);
        ``x_lin``, ``u_lin`` (the linearisation point for ``P="dare"`` and the first plan; default the
        references, else 0); ``iterations`` (int, default 1); ``x_min``, ``x_max``, ``u_min``, ``u_max``,
        ``solver``, ``Q``, ``R`` and every other :class:`LinearMPC` keyword (``x_ref``, ``u_ref``, ``soft_x``,
        ``rate_weight``, ``constraints``, ``fallback``, ...).
    """

    _OWN = ("n", "m", "dt", "continuous", "substeps", "x_lin", "u_lin", "iterations")

    def __init__(self, f: Any, G: Any = None, E: Any = None, horizon: int | None = None, P: Any = None,
                 **options: Any) -> None:
        reject_unknown("SuccessiveLinearizationMPC", options, self._OWN + LinearMPC._OPTIONS +
                       ("x_min", "x_max", "u_min", "u_max", "solver"))
        own = {k: options.pop(k) for k in self._OWN if k in options}
        self.F, n, m = discrete_model(f, own.get("n"), own.get("m"), dt=own.get("dt"),
                                      continuous=own.get("continuous", False), substeps=own.get("substeps", 1))
        self.n, self.m = n, m
        if horizon is None:
            raise ValueError("horizon must be given: an integer N >= 1")
        check_positive("horizon", horizon, integer=True)
        self.N = N = int(horizon)
        self.iterations = own.get("iterations", 1)
        check_positive("iterations", self.iterations, integer=True)
        xr = options.get("x_ref")
        ur = options.get("u_ref")
        x_lin = own.get("x_lin", xr[0] if xr is not None and np.ndim(xr) == 2 else xr)
        u_lin = own.get("u_lin", ur[0] if ur is not None and np.ndim(ur) == 2 else ur)
        self.x_lin = np.zeros(n) if x_lin is None else as_array("x_lin", x_lin, shape=(n,))
        self.u_lin = np.zeros(m) if u_lin is None else as_array("u_lin", u_lin, shape=(m,))
        import casadi as ca

        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        xn = self.F(x, u)
        self.J = ca.Function("J", [x, u], [ca.jacobian(xn, x), ca.jacobian(xn, u)])
        self.Jmap = self.J.map(N)
        self.roll = self.F.mapaccum("roll", N)
        A0, B0 = (np.array(v) for v in self.J(self.x_lin, self.u_lin))
        if own.get("dt") is not None:
            options["dt"] = own["dt"]
        self.mpc = LinearMPC((A0, B0), G, E, N, P, **options)
        self.dt = self.mpc.dt
        self._plan: np.ndarray | None = None

    def _linearize(self, x0: np.ndarray, ub: np.ndarray):
        xs = np.array(self.roll(x0, ub.T)).T  # (N, n): x_1..x_N
        xb = np.vstack([x0, xs])
        A, B = self.Jmap(xb[:-1].T, ub.T)
        n, m, N = self.n, self.m, self.N
        A = np.array(A).reshape(n, N, n).transpose(1, 0, 2)
        B = np.array(B).reshape(n, N, m).transpose(1, 0, 2)
        c = xb[1:] - np.einsum("kij,kj->ki", A, xb[:-1]) - np.einsum("kij,kj->ki", B, ub)
        return A, B, c

    def solve(self, x0: Any, **kwargs: Any) -> MPCResult:
        """Linearise around the shifted last plan and solve; keywords as :meth:`LinearMPC.solve`
        (except ``dynamics``).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Current state.
        **kwargs
            ``x_ref``, ``u_ref``, ``u_prev`` (default: the last planned first input, 0 at first, the same for
            every iteration), ``constraints``.

        Returns
        -------
        MPCResult
            The plan; ``x`` is the prediction of the last linearised model.
        """
        reject_unknown("solve", kwargs, ("x_ref", "u_ref", "u_prev", "constraints"))
        t0 = time.perf_counter()
        x0 = as_array("x0", x0, shape=(self.n,))
        if self._plan is None:
            ub = np.tile(np.clip(self.u_lin, self.mpc.u_min, self.mpc.u_max), (self.N, 1))
        else:
            ub = np.vstack([self._plan[1:], self._plan[-1:]])
        if kwargs.get("u_prev") is None and self.mpc.rate is not None:
            # the rate penalty's u_{-1} is the last applied (first planned) input, not the previous iterate's
            kwargs["u_prev"] = self._plan[0] if self._plan is not None else np.zeros(self.m)
        res = None
        for _ in range(self.iterations):
            A, B, c = self._linearize(x0, ub)
            res = self.mpc.solve(x0, dynamics=(A, B, c), **kwargs)
            ub = res.u
        self._plan = res.u
        res.solve_time = time.perf_counter() - t0
        return res

    def control(self, x0: Any, **kwargs: Any) -> np.ndarray:
        """First planned input ``u_0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Current state.
        **kwargs
            As :meth:`solve`.
        """
        return self.solve(x0, **kwargs).u[0].copy()

    def reset(self, seed: int | None = None) -> None:
        """Forget the last plan and the warm start.

        Parameters
        ----------
        seed : int, optional
            Ignored (deterministic).
        """
        self._plan = None
        self.mpc.reset()

    def act(self, obs: Any) -> np.ndarray:
        """``control(obs)`` (the observation is the state).

        Parameters
        ----------
        obs : array_like, shape (n,)
            State.
        """
        return self.control(obs)


class NonlinearMPC:
    """Nonlinear MPC on CasADi + IPOPT, multiple shooting: the true-model reference.

    ``min sum_{k<N} (x_k - r_k)'G(x_k - r_k) + (u_k - r^u_k)'E(u_k - r^u_k) + (x_N - r_N)'P(x_N - r_N)
    + sum_{k<N} (u_k - u_{k-1})'R_d(u_k - u_{k-1}) + sum (l1 s + l2 s^2)``
    s.t. ``x_0 = x0``, ``x_{k+1} = F(x_k, u_k)``, the box bounds (states at 1..N, inputs at 0..N-1) and the
    polytopic rows ``lb_k <= C_k x_k + D_k u_k <= ub_k`` (k = 0..N, no ``D`` at N). The same cost convention (no
    1/2), bound, soft-constraint, rate and polytopic interface as :class:`LinearMPC`, so a linear model posed
    here gives LinearMPC's plan. Warm-started from the shifted last solution.

    The k = 0 rule is :class:`LinearMPC`'s: ``x_0`` is the measurement, so no row on the state alone is imposed at
    k = 0 (box bounds on ``x_1 .. x_N``; a polytopic row whose ``D_0`` row is zero is inactive at k = 0).

    Soft bounds: each softened state component (``soft_x``) at each step 1..N, and each polytopic row at each
    step when ``soft_constraints=True``, gets one slack ``s >= 0`` shared by its lower and upper side
    (``x_min - s <= x <= x_max + s``), penalised by ``l1 s + l2 s^2``. ``x_0`` and the inputs are never soft.

    Inputs (and hard state bounds) are met exactly: IPOPT runs with ``bound_relax_factor=0`` (its default 1e-8
    relaxes every bound and returns points up to about 6e-8 outside them); the returned ``u`` is IPOPT's own
    point, not clipped.

    Parameters
    ----------
    f : casadi.Function or callable
        Model ``f(x, u)`` (see :func:`discrete_model`).
    G : array_like (n, n)
        State weight (PSD). Alias ``Q``.
    E : array_like (m, m)
        Input weight: PD, or PSD (even zero) with a positive definite ``rate_weight``. Alias ``R``.
    horizon : int
        Horizon N.
    P : None, array_like (n, n) or "dare", optional
        Terminal weight (``"dare"`` linearises at ``(x_lin, u_lin)``).
    **options
        ``n``, ``m``, ``dt``, ``continuous``, ``substeps`` (model); ``x_min``, ``x_max``, ``u_min``, ``u_max``;
        ``x_ref`` (n,) or (N+1, n); ``u_ref`` (m,) or (N, m); ``x_lin``, ``u_lin``; ``Q``, ``R``;
        ``rate_weight`` ((m, m) PSD, a scalar or an (m,) diagonal: ``sum_k du_k'R_d du_k`` with
        ``du_0 = u_0 - u_prev``, ``u_prev`` per solve, default the last planned first input, 0 at first);
        ``constraints`` ``(C, D, lb, ub)`` with ``C`` (p, n) or (N+1, p, n), ``D`` (p, m) or (N, p, m), ``lb``,
        ``ub`` (p,) or (N+1, p); ``n_constraints`` (declare ``p`` alone; rows inactive until given per solve);
        ``soft_x`` (bool or bool (n,) mask); ``soft_constraints`` (bool); ``slack_weights`` ``(l1, l2)``
        (default (1e3, 1e2), as :class:`LinearMPC`); ``ipopt_options`` (dict, merged into the ``ipopt.*``
        options; defaults silence IPOPT, tol 1e-10, ``bound_relax_factor`` 0).

    Raises
    ------
    ValueError
        Bad shapes or values (as :class:`LinearMPC`).
    TypeError
        Unknown keyword arguments.
    """

    _OPTIONS = ("n", "m", "dt", "continuous", "substeps", "x_min", "x_max", "u_min", "u_max", "x_ref", "u_ref",
                "x_lin", "u_lin", "Q", "R", "ipopt_options", "rate_weight", "constraints", "n_constraints",
                "soft_x", "soft_constraints", "slack_weights")

    def __init__(self, f: Any, G: Any = None, E: Any = None, horizon: int | None = None, P: Any = None,
                 **options: Any) -> None:
        import casadi as ca

        reject_unknown("NonlinearMPC", options, self._OPTIONS)
        self.F, n, m = discrete_model(f, options.get("n"), options.get("m"), dt=options.get("dt"),
                                      continuous=options.get("continuous", False),
                                      substeps=options.get("substeps", 1))
        self.n, self.m = n, m
        self.dt = options.get("dt", True)
        G = LinearMPC._alias("G", G, "Q", options.get("Q"))
        E = LinearMPC._alias("E", E, "R", options.get("R"))
        G = check_symmetric_psd("G", as_array("G", G, shape=(n, n)))
        if horizon is None:
            raise ValueError("horizon must be given: an integer N >= 1")
        check_positive("horizon", horizon, integer=True)
        self.N = N = int(horizon)
        self.rate = rate = _rate_weight(options.get("rate_weight"), m)
        E = check_symmetric_psd("E", as_array("E", E, shape=(m, m)))
        rate_pd = rate is not None and np.min(np.linalg.eigvalsh(rate)) > 1e-12 * max(1.0, np.abs(rate).max())
        if not rate_pd:
            try:
                check_positive_definite("E", E)
            except ValueError as exc:
                raise ValueError(f"{exc}; E may be only semidefinite when rate_weight is positive definite") from None
        self._x_ref0 = (np.zeros((N + 1, n)) if options.get("x_ref") is None
                        else LinearMPC._ref("x_ref", options["x_ref"], N + 1, n))
        self._u_ref0 = (np.zeros((N, m)) if options.get("u_ref") is None
                        else LinearMPC._ref("u_ref", options["u_ref"], N, m))
        if isinstance(P, str):
            if P != "dare":
                raise ValueError(f"P must be None, an (n, n) array or 'dare', got {P!r}")
            from linear_mpc.mpc import dare_terminal

            x_lin = as_array("x_lin", options.get("x_lin", self._x_ref0[0]), shape=(n,))
            u_lin = as_array("u_lin", options.get("u_lin", self._u_ref0[0]), shape=(m,))
            x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
            J = ca.Function("J", [x, u], [ca.jacobian(self.F(x, u), x), ca.jacobian(self.F(x, u), u)])
            A0, B0 = (np.array(v) for v in J(x_lin, u_lin))
            if np.min(np.linalg.eigvalsh(E)) <= 1e-12 * max(1.0, np.abs(E).max()):
                raise ValueError("P='dare' needs a positive definite E; give P as an array when E is semidefinite")
            Pm = dare_terminal(A0, B0, G, E)
        elif P is None:
            Pm = np.zeros((n, n))
        else:
            Pm = check_symmetric_psd("P", as_array("P", P, shape=(n, n)))
        self.G, self.E, self.P = G, E, Pm
        self.x_min = _bound("x_min", options.get("x_min"), n, -np.inf)
        self.x_max = _bound("x_max", options.get("x_max"), n, np.inf)
        self.u_min = _bound("u_min", options.get("u_min"), m, -np.inf)
        self.u_max = _bound("u_max", options.get("u_max"), m, np.inf)
        for lo, hi, ln, hn in ((self.x_min, self.x_max, "x_min", "x_max"), (self.u_min, self.u_max, "u_min", "u_max")):
            bad = np.flatnonzero(lo > hi)
            if bad.size:
                raise ValueError(f"{ln} must be <= {hn} elementwise; component {int(bad[0])} violates it")

        soft_x = options.get("soft_x", False)
        if isinstance(soft_x, bool | np.bool_):
            soft_mask = np.full(n, bool(soft_x))
        else:
            soft_mask = np.asarray(soft_x)
            if soft_mask.shape != (n,) or soft_mask.dtype != bool:
                raise ValueError(f"soft_x must be a bool or a bool array of shape ({n},), got {soft_x!r}")
        sw = as_array("slack_weights", options.get("slack_weights", (1e3, 1e2)), shape=(2,))
        if np.any(sw < 0) or (sw[0] == 0 and sw[1] == 0):
            raise ValueError(f"slack_weights must be (l1, l2) with l1, l2 >= 0 and not both 0, got {tuple(sw)}")
        self.slack_weights = (float(sw[0]), float(sw[1]))
        finite_x = np.isfinite(self.x_min) | np.isfinite(self.x_max)
        self.soft_comp = np.flatnonzero(finite_x & soft_mask)
        self.hard_comp = np.flatnonzero(~(finite_x & soft_mask))

        constraints = options.get("constraints")
        self.p = p = constraint_rows(constraints, options.get("n_constraints"), N, n)
        self.soft_c = bool(options.get("soft_constraints", False)) and p > 0
        self._constraints0 = (np.zeros((N + 1, p, n)), np.zeros((N, p, m)), np.full((N + 1, p), -np.inf),
                              np.full((N + 1, p), np.inf))
        if constraints is not None:
            self._constraints0 = self._parse_constraints(constraints)

        # -- the NLP -------------------------------------------------------------------------------------------
        ns_x, ns_c = N * len(self.soft_comp), (N + 1) * p if self.soft_c else 0
        self._ns_x, self._ns_c = ns_x, ns_c
        X = ca.MX.sym("X", n, N + 1)
        U = ca.MX.sym("U", m, N)
        Sx = ca.MX.sym("Sx", ns_x)
        Sc = ca.MX.sym("Sc", ns_c)
        x0p = ca.MX.sym("x0", n)
        XR = ca.MX.sym("XR", n, N + 1)
        UR = ca.MX.sym("UR", m, N)
        up = ca.MX.sym("u_prev", m)
        Cs = ca.MX.sym("C", p, n * (N + 1))  # stage k: columns k*n .. (k+1)*n
        Ds = ca.MX.sym("D", p, m * N)
        Fm = self.F.map(N)
        gap = X[:, 1:] - Fm(X[:, :-1], U)
        dX = X - XR
        dU = U - UR
        cost = ca.sum2(ca.sum1(dX[:, :N] * ca.mtimes(ca.DM(G), dX[:, :N])))
        cost += ca.sum2(ca.sum1(dU * ca.mtimes(ca.DM(E), dU)))
        cost += ca.mtimes([dX[:, N].T, ca.DM(Pm), dX[:, N]])
        if rate is not None:
            dR = U - ca.horzcat(up, U[:, :-1])
            cost += ca.sum2(ca.sum1(dR * ca.mtimes(ca.DM(rate), dR)))
        S = ca.vertcat(Sx, Sc)
        if ns_x + ns_c:
            cost += self.slack_weights[0] * ca.sum1(S) + self.slack_weights[1] * ca.sumsqr(S)
        g = [X[:, 0] - x0p, ca.vec(gap)]
        lbg = [np.zeros(n * (N + 1))]
        ubg = [np.zeros(n * (N + 1))]
        # soft state bounds: x + s >= x_min, x - s <= x_max (one slack per component and step, k = 1..N)
        nsc_comp = len(self.soft_comp)
        for k in range(1, N + 1):
            for j, i in enumerate(self.soft_comp):
                s = Sx[(k - 1) * nsc_comp + j]
                if np.isfinite(self.x_min[i]):
                    g.append(X[i, k] + s)
                    lbg.append([self.x_min[i]])
                    ubg.append([np.inf])
                if np.isfinite(self.x_max[i]):
                    g.append(X[i, k] - s)
                    lbg.append([-np.inf])
                    ubg.append([self.x_max[i]])
        self._row_c = sum(len(v) for v in lbg)  # first polytopic row of g; bounds per solve
        for k in range(N + 1):
            if p == 0:
                break
            r = ca.mtimes(Cs[:, k * n : (k + 1) * n], X[:, k])
            if k < N:
                r += ca.mtimes(Ds[:, k * m : (k + 1) * m], U[:, k])
            if self.soft_c:
                s = Sc[k * p : (k + 1) * p]
                g += [r + s, r - s]
            else:
                g.append(r)
        self._ng = int(sum(len(v) for v in lbg)) + (N + 1) * p * (2 if self.soft_c else 1)
        self._lbg0, self._ubg0 = np.concatenate(lbg), np.concatenate(ubg)
        z = ca.vertcat(ca.vec(X), ca.vec(U), S)
        par = ca.vertcat(x0p, ca.vec(XR), ca.vec(UR), up, ca.vec(Cs), ca.vec(Ds))
        ipopt = {"print_level": 0, "sb": "yes", "tol": 1e-10, "acceptable_tol": 1e-8, "max_iter": 500,
                 "bound_relax_factor": 0.0}
        ipopt_options = options.get("ipopt_options") or {}
        if not isinstance(ipopt_options, dict):
            raise ValueError(f"ipopt_options must be a dict of IPOPT options, got {type(ipopt_options).__name__}")
        ipopt.update(ipopt_options)
        self.nlp = ca.nlpsol("nmpc", "ipopt", {"x": z, "f": cost, "g": ca.vertcat(*g), "p": par},
                             {"ipopt": ipopt, "print_time": False, "error_on_fail": False})
        xlo, xhi = self.x_min.copy(), self.x_max.copy()
        xlo[self.soft_comp], xhi[self.soft_comp] = -np.inf, np.inf  # soft components are bounded through g
        lbx = np.concatenate([np.full(n, -np.inf), np.tile(xlo, N), np.tile(self.u_min, N), np.zeros(ns_x + ns_c)])
        ubx = np.concatenate([np.full(n, np.inf), np.tile(xhi, N), np.tile(self.u_max, N),
                              np.full(ns_x + ns_c, np.inf)])
        self.lbx, self.ubx = lbx, ubx
        self._z: np.ndarray | None = None
        self._u_last: np.ndarray | None = None

    def _parse_constraints(self, constraints: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return parse_constraints(constraints, self.N, self.n, self.m, self.p)

    def _g_bounds(self, D: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.p == 0:
            return self._lbg0, self._ubg0
        state_only = ~np.any(D[0] != 0, axis=1)  # the k = 0 rule: rows on x_0 alone are inactive
        if state_only.any():
            lb, ub = lb.copy(), ub.copy()
            lb[0, state_only], ub[0, state_only] = -np.inf, np.inf
        if self.soft_c:  # rows r + s >= lb and r - s <= ub, stage by stage
            inf = np.full_like(lb, np.inf)
            lo = np.stack([lb, -inf], axis=1).ravel()
            hi = np.stack([inf, ub], axis=1).ravel()
        else:
            lo, hi = lb.ravel(), ub.ravel()
        return np.concatenate([self._lbg0, lo]), np.concatenate([self._ubg0, hi])

    def solve(self, x0: Any, *, x_ref: Any = None, u_ref: Any = None, u_prev: Any = None,
              constraints: Any = None) -> MPCResult:
        """Solve the NLP from ``x0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Current state.
        x_ref, u_ref : array_like, optional
            References for this solve ((n,) / (N+1, n); (m,) / (N, m)).
        u_prev : array_like (m,), optional
            Previous input for the rate penalty (default: the last planned first input, 0 at first).
        constraints : tuple, optional
            ``(C, D, lb, ub)`` values of the declared polytopic rows for this solve (default: those given at
            construction).

        Returns
        -------
        MPCResult
            Plan, cost of the returned plan (IPOPT's objective evaluated there; convention: no 1/2; with the rate
            and slack penalties), ``status`` ``"optimal"`` (IPOPT's own text in ``solver_status``), iterations,
            ``slack_x`` (N, n) / ``slack_c`` (N+1, p) when soft constraints are on.

        Raises
        ------
        InfeasibleError
            IPOPT reports an infeasible problem.
        SolverError
            IPOPT stops without converging.
        ValueError
            Bad input.
        """
        t0 = time.perf_counter()
        n, m, N, p = self.n, self.m, self.N, self.p
        x0 = as_array("x0", np.asarray(x0, dtype=float).reshape(-1) if np.size(x0) == n else x0, shape=(n,))
        xr = self._x_ref0 if x_ref is None else LinearMPC._ref("x_ref", x_ref, N + 1, n)
        ur = self._u_ref0 if u_ref is None else LinearMPC._ref("u_ref", u_ref, N, m)
        if u_prev is not None:
            up = as_array("u_prev", np.asarray(u_prev, dtype=float).reshape(-1) if np.size(u_prev) == m else u_prev,
                          shape=(m,))
        else:
            up = self._u_last if self._u_last is not None else np.zeros(m)
        if constraints is not None:
            if p == 0:
                raise ValueError("constraints given to solve() but none declared: pass constraints= or "
                                 "n_constraints= to NonlinearMPC")
            C, D, lb, ub = self._parse_constraints(constraints)
        else:
            C, D, lb, ub = self._constraints0
        # parameters: C as a (p, n(N+1)) matrix whose stage-k block is C_k, column-major (CasADi's vec)
        Cm = np.concatenate(list(C), axis=1) if p else np.zeros((0, n * (N + 1)))
        Dm = np.concatenate(list(D), axis=1) if p else np.zeros((0, m * N))
        par = np.concatenate([x0, xr.ravel(), ur.ravel(), up, Cm.ravel(order="F"), Dm.ravel(order="F")])
        lbg, ubg = self._g_bounds(D, lb, ub)
        ns = self._ns_x + self._ns_c
        if self._z is None:
            U0 = np.tile(np.clip(ur[0], self.u_min, self.u_max), (N, 1))
            X0 = np.zeros((N + 1, n))
            X0[0] = x0
            for k in range(N):
                X0[k + 1] = np.array(self.F(X0[k], U0[k])).ravel()
            zinit = np.concatenate([X0.ravel(), U0.ravel(), np.zeros(ns)])
        else:
            Xp = self._z[: n * (N + 1)].reshape(N + 1, n)
            Up = self._z[n * (N + 1) : n * (N + 1) + m * N].reshape(N, m)
            Us = np.vstack([Up[1:], Up[-1:]])
            Xs = np.vstack([x0, Xp[2:], np.array(self.F(Xp[-1], Up[-1])).ravel()])
            zinit = np.concatenate([Xs.ravel(), Us.ravel(), np.zeros(ns)])
        sol = self.nlp(x0=zinit, p=par, lbx=self.lbx, ubx=self.ubx, lbg=lbg, ubg=ubg)
        st = self.nlp.stats()
        status = str(st.get("return_status", "unknown"))
        iters = int(st.get("iter_count", 0))
        if not st.get("success", False):
            if "infeasib" in status.lower():
                raise InfeasibleError(f"the nonlinear MPC problem is infeasible (IPOPT status {status!r})", status)
            raise SolverError(f"IPOPT stopped without a solution: status {status!r} after {iters} iterations", status)
        z = np.asarray(sol["x"]).ravel()
        self._z = z
        nX, nU = n * (N + 1), m * N
        x = z[:nX].reshape(N + 1, n).copy()
        u = z[nX : nX + nU].reshape(N, m).copy()
        slack_x = slack_c = None
        if len(self.soft_comp):
            slack_x = np.zeros((N, n))
            slack_x[:, self.soft_comp] = z[nX + nU : nX + nU + self._ns_x].reshape(N, len(self.soft_comp))
        if self.soft_c:
            slack_c = z[nX + nU + self._ns_x :].reshape(N + 1, p).copy()
        self._u_last = u[0].copy()
        return MPCResult(u, x, float(sol["f"]), "optimal", time.perf_counter() - t0, iters, slack_x, slack_c,
                         solver="ipopt", solver_status=status)

    def control(self, x0: Any, **kwargs: Any) -> np.ndarray:
        """First planned input ``u_0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Current state.
        **kwargs
            ``x_ref``, ``u_ref``, ``u_prev``, ``constraints`` as :meth:`solve`.

        Returns
        -------
        numpy.ndarray, shape (m,)
        """
        reject_unknown("control", kwargs, ("x_ref", "u_ref", "u_prev", "constraints"))
        return self.solve(x0, **kwargs).u[0].copy()

    def reset(self, seed: int | None = None) -> None:
        """Forget the warm start and the last input.

        Parameters
        ----------
        seed : int, optional
            Ignored (deterministic).
        """
        self._z = None
        self._u_last = None

    def act(self, obs: Any) -> np.ndarray:
        """``control(obs)`` (the observation is the state).

        Parameters
        ----------
        obs : array_like, shape (n,)
            State.

        Returns
        -------
        numpy.ndarray, shape (m,)
        """
        return self.control(obs)


def _rate_weight(rate: Any, m: int) -> np.ndarray | None:
    """``rate_weight`` as an (m, m) symmetric PSD matrix (a scalar or an (m,) vector is a diagonal), or None."""
    if rate is None:
        return None
    if np.ndim(rate) == 0:
        rate = float(rate) * np.eye(m)
    elif np.ndim(rate) == 1:
        rate = np.diag(as_array("rate_weight", rate, shape=(m,)))
    return check_symmetric_psd("rate_weight", as_array("rate_weight", rate, shape=(m, m)))
