"""Offset-free tracking: a disturbance model, a Kalman filter on it and a target calculator around a LinearMPC.

Under a constant model mismatch or a constant disturbance a plain MPC that regulates to a fixed reference settles
with an offset: its model's equilibrium is not the plant's. The classical remedy (Muske and Badgwell 2002;
Pannocchia and Rawlings 2003) augments the model with a constant disturbance ``d``::

    x[k+1] = A x[k] + B u[k] + B_d d[k],    d[k+1] = d[k],    y[k] = C x[k] + C_d d[k],

estimates ``(x, d)`` from the measurements with a steady-state Kalman filter, and each step

1. computes the target ``(x_s, u_s)`` that puts the tracked outputs ``H y`` on the set-point ``r`` under the
   estimated ``d`` (the *target calculator*)::

       [A - I   B] [x_s]   [   -B_d d   ]
       [ H C    0] [u_s] = [r - H C_d d ],

2. solves the MPC from the estimate ``x_hat`` with references ``(x_s, u_s)`` and the affine dynamics
   ``x[k+1] = A x[k] + B u[k] + B_d d_hat`` (so that ``(x_s, u_s)`` is an equilibrium of the prediction model).

If the closed loop settles, the filter's innovation is zero, so the model with ``d_hat`` reproduces the measured
outputs and the tracked outputs equal ``r``: zero steady-state error whatever the (constant) mismatch, provided
the augmented system is detectable, ``rank [[A - I, B_d], [C, C_d]] = n + n_d``, and ``n_c <= n_d`` outputs are
tracked. The offset is zero to the accuracy of the QP solver (DAQP solves exactly; OSQP to its tolerance).

Disturbance models: ``"input"`` (``B_d = B``, ``C_d = 0``, ``n_d = m``: a constant force or actuator bias; works
for integrating plants), ``"output"`` (``B_d = 0``, ``C_d = I``, ``n_d = p``: a sensor bias or a gain mismatch
of a stable plant; not detectable when ``A`` has an eigenvalue 1), or a pair ``(B_d, C_d)``.

The filter gain comes from :func:`control.dlqe` (python-control): it returns the predictor gain ``L`` of
``xe[k+1] = A xe[k] + B u[k] + L (y[k] - C xe[k])`` and the a-priori covariance ``P``; the controller uses the
current (filtered) estimate ``x_hat[k|k] = x_hat[k|k-1] + M (y[k] - C x_hat[k|k-1])`` with
``M = P C' (C P C' + R)^-1`` (so ``L = A M``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from linear_mpc.mpc import LinearMPC
from mpc_bridge.checks import as_array, check_symmetric_psd, reject_unknown

__all__ = ["OffsetFreeMPC", "disturbance_model"]

DISTURBANCES = ("input", "output")


def disturbance_model(A: np.ndarray, B: np.ndarray, C: np.ndarray, disturbance: Any = "input"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The disturbance matrices ``(B_d, C_d)`` of a named model, checked for detectability.

    Parameters
    ----------
    A : numpy.ndarray, shape (n, n)
        State matrix (discrete time).
    B : numpy.ndarray, shape (n, m)
        Input matrix.
    C : numpy.ndarray, shape (p, n)
        Measurement matrix.
    disturbance : {"input", "output"} or tuple (B_d, C_d), default "input"
        ``"input"``: ``B_d = B``, ``C_d = 0``; ``"output"``: ``B_d = 0``, ``C_d = I_p``; or the matrices
        ``B_d`` (n, n_d) and ``C_d`` (p, n_d).

    Returns
    -------
    B_d : numpy.ndarray, shape (n, n_d)
    C_d : numpy.ndarray, shape (p, n_d)

    Raises
    ------
    ValueError
        An unknown name, wrong shapes, or an augmented system that is not detectable
        (``rank [[A - I, B_d], [C, C_d]] < n + n_d``).
    """
    n, m = B.shape
    p = C.shape[0]
    if isinstance(disturbance, str):
        if disturbance not in DISTURBANCES:
            raise ValueError(f"disturbance must be one of {DISTURBANCES} or a pair (B_d, C_d), got {disturbance!r}")
        if disturbance == "input":
            Bd, Cd = B.copy(), np.zeros((p, m))
        else:
            Bd, Cd = np.zeros((n, p)), np.eye(p)
    elif isinstance(disturbance, tuple | list) and len(disturbance) == 2:
        Bd = as_array("disturbance B_d", disturbance[0], shape=(n, None))
        nd = Bd.shape[1]
        Cd = as_array("disturbance C_d", disturbance[1], shape=(p, nd))
        if nd == 0:
            raise ValueError("disturbance B_d must have at least one column (n_d >= 1)")
    else:
        raise ValueError(f"disturbance must be one of {DISTURBANCES} or a pair (B_d, C_d), got {disturbance!r}")
    nd = Bd.shape[1]
    M = np.block([[A - np.eye(n), Bd], [C, Cd]])
    if np.linalg.matrix_rank(M) < n + nd:
        raise ValueError(
            f"disturbance {disturbance if isinstance(disturbance, str) else '(B_d, C_d)'!s}: the augmented system is "
            f"not detectable (rank [[A - I, B_d], [C, C_d]] = {np.linalg.matrix_rank(M)} < n + n_d = {n + nd}); "
            "the measurements cannot tell this disturbance from the state (e.g. an output bias on an integrating "
            "plant): use disturbance='input', or fewer or other disturbance channels"
        )
    return Bd, Cd


class OffsetFreeMPC:
    """Offset-free tracking controller: a :class:`LinearMPC` with a disturbance model, a Kalman filter and targets.

    A :class:`mpc_bridge.Controller`: ``reset(seed=None)``, ``act(obs)`` with ``obs`` the measurement ``y = C x``
    (the state when ``C`` is the identity). See the module docstring for the method.

    Parameters
    ----------
    mpc : LinearMPC
        The MPC on the nominal model ``(mpc.A, mpc.B)``; its weights, bounds, rate weight and backend are used
        as they are. Each step it is solved with ``x_ref = x_s``, ``u_ref = u_s`` and the affine dynamics
        ``(A, B, B_d d_hat)``. ``terminal_set="equality"`` then means ``x_N = x_s``; ``"invariant"`` (a set
        around the origin) is refused, and an ``(H, h)`` set stays where it is, in absolute coordinates.
    setpoint : array_like (n_c,), optional
        Set-point ``r`` of the tracked outputs (default zeros); settable later (:attr:`setpoint`).
    **options
        ``C`` : (p, n) measurement matrix (default the identity: the state is measured).
        ``disturbance`` : ``"input"`` (default), ``"output"`` or ``(B_d, C_d)``; see :func:`disturbance_model`.
        ``tracked`` : (n_c, p) rows of ``y`` to track (default the identity when ``p <= n_d``; required
        otherwise), with ``n_c <= n_d`` and ``n_c <= m``.
        ``process_noise`` : covariance of the process noise on ``(x, d)``: an (n + n_d, n + n_d) PSD matrix or a
        pair ``(q_x, q_d)`` of scalars (default ``(1e-4, 1e-2)``: the disturbance is the uncertain part).
        ``measurement_noise`` : (p, p) PD covariance or a scalar (default ``1e-4``).

    Attributes
    ----------
    x_hat, d_hat : numpy.ndarray
        Filtered state and disturbance estimates after the last :meth:`act` (None before).
    target : tuple (x_s, u_s) or None
        The last target.
    target_within_bounds : bool or None
        Whether the last target met the MPC's state and input bounds (an unreachable set-point leaves an offset).
    L, M : numpy.ndarray
        The predictor gain from :func:`control.dlqe` and the filter gain ``P C'(C P C' + R)^-1``.

    Raises
    ------
    ValueError
        Bad shapes, an undetectable disturbance model, more tracked outputs than disturbances or inputs, or a
        singular target system.
    TypeError
        Unknown keyword arguments or an ``mpc`` that is not a :class:`LinearMPC`.
    """

    _OPTIONS = ("C", "disturbance", "tracked", "process_noise", "measurement_noise")

    def __init__(self, mpc: LinearMPC, setpoint: Any = None, **options: Any) -> None:
        reject_unknown("OffsetFreeMPC", options, self._OPTIONS)
        if not isinstance(mpc, LinearMPC):
            raise TypeError(f"mpc must be a linear_mpc.LinearMPC, got {type(mpc).__name__}")
        import control

        if getattr(mpc, "terminal_set", None) == "invariant":
            raise ValueError("mpc has terminal_set='invariant', a set around the origin that does not move with the "
                             "target (x_s, u_s): use terminal_set='equality' (x_N = x_s) or None")
        self.mpc = mpc
        A, B = np.asarray(mpc.A, dtype=float), np.asarray(mpc.B, dtype=float)
        n, m = B.shape
        C = np.eye(n) if options.get("C") is None else as_array("C", options["C"], shape=(None, n))
        p = C.shape[0]
        Bd, Cd = disturbance_model(A, B, C, options.get("disturbance", "input"))
        nd = Bd.shape[1]
        tracked = options.get("tracked")
        if tracked is None:
            if p > nd:
                raise ValueError(f"tracked is required: {p} measured outputs but only {nd} disturbances; give "
                                 f"tracked=(n_c, {p}) rows of y to track, n_c <= {min(nd, m)}")
            H = np.eye(p)
        else:
            H = as_array("tracked", tracked, shape=(None, p))
        nc = H.shape[0]
        if nc > nd or nc > m:
            raise ValueError(f"tracked must have at most min(n_d, m) = {min(nd, m)} rows (offset-free needs a "
                             f"disturbance and an input per tracked output), got {nc}")
        self.n, self.m, self.p, self.nd, self.nc = n, m, p, nd, nc
        self.A, self.B, self.C, self.Bd, self.Cd, self.H = A, B, C, Bd, Cd, H

        # target system [[A - I, B], [H C, 0]] [x_s; u_s] = [-B_d d; r - H C_d d]
        T = np.block([[A - np.eye(n), B], [H @ C, np.zeros((nc, m))]])
        if np.linalg.matrix_rank(T) < n + nc:
            raise ValueError("the target system [[A - I, B], [H C, 0]] has dependent rows: the tracked outputs "
                             "cannot be held at an arbitrary set-point (choose other rows in tracked)")
        self._T, self._T_pinv = T, np.linalg.pinv(T)  # square: the inverse; nc < m: the minimum-norm solution

        # Kalman filter on the augmented model (gain from python-control's dlqe)
        Aa = np.block([[A, Bd], [np.zeros((nd, n)), np.eye(nd)]])
        Ba = np.vstack([B, np.zeros((nd, m))])
        Ca = np.hstack([C, Cd])
        Qn = self._process_noise(options.get("process_noise", (1e-4, 1e-2)), n, nd)
        Rn = options.get("measurement_noise", 1e-4)
        Rn = float(Rn) * np.eye(p) if np.ndim(Rn) == 0 else as_array("measurement_noise", Rn, shape=(p, p))
        Rn = check_symmetric_psd("measurement_noise", Rn)
        if np.min(np.linalg.eigvalsh(Rn)) <= 0:
            raise ValueError("measurement_noise must be positive definite (a scalar > 0 or a (p, p) PD matrix)")
        try:
            L, P, _ = control.dlqe(Aa, np.eye(n + nd), Ca, Qn, Rn)
        except Exception as exc:  # python-control raises ControlArgument / LinAlgError variants
            raise ValueError(f"the Kalman filter of the augmented model has no stabilising solution ({exc}); "
                             "check process_noise and the disturbance model") from exc
        P = np.asarray(P, dtype=float)
        self.L = np.asarray(L, dtype=float)
        self.M = P @ Ca.T @ np.linalg.inv(Ca @ P @ Ca.T + Rn)
        self._Aa, self._Ba, self._Ca = Aa, Ba, Ca
        self._setpoint = np.zeros(nc)
        if setpoint is not None:
            self.setpoint = setpoint
        self.reset()

    @staticmethod
    def _process_noise(value: Any, n: int, nd: int) -> np.ndarray:
        if isinstance(value, tuple | list) and len(value) == 2 and all(np.ndim(v) == 0 for v in value):
            qx, qd = float(value[0]), float(value[1])
            if qx < 0 or qd <= 0:
                raise ValueError(f"process_noise (q_x, q_d) needs q_x >= 0 and q_d > 0, got {value!r}")
            return np.diag(np.r_[np.full(n, qx), np.full(nd, qd)])
        Q = as_array("process_noise", value, shape=(n + nd, n + nd))
        return check_symmetric_psd("process_noise", Q)

    @property
    def setpoint(self) -> np.ndarray:
        """Set-point ``r`` (n_c,) of the tracked outputs ``H y``."""
        return self._setpoint.copy()

    @setpoint.setter
    def setpoint(self, value: Any) -> None:
        r = np.full(self.nc, float(value)) if np.ndim(value) == 0 else np.asarray(value, dtype=float).reshape(-1)
        self._setpoint = as_array("setpoint", r, shape=(self.nc,))

    def targets(self, d: Any, setpoint: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """The steady state ``(x_s, u_s)`` that holds ``H y`` at the set-point under the disturbance ``d``.

        Parameters
        ----------
        d : array_like (n_d,)
            Disturbance.
        setpoint : array_like (n_c,), optional
            Set-point (default :attr:`setpoint`).

        Returns
        -------
        x_s : numpy.ndarray, shape (n,)
        u_s : numpy.ndarray, shape (m,)
        """
        d = as_array("d", np.asarray(d, dtype=float).reshape(-1), shape=(self.nd,))
        r = self._setpoint if setpoint is None else as_array("setpoint", setpoint, shape=(self.nc,))
        rhs = np.r_[-self.Bd @ d, r - self.H @ self.Cd @ d]
        z = self._T_pinv @ rhs
        return z[: self.n], z[self.n :]

    def reset(self, seed: int | None = None) -> None:
        """Forget the estimate (the next measurement starts it, with ``d = 0``) and the MPC's warm start.

        Parameters
        ----------
        seed : int, optional
            Ignored (deterministic); for the :class:`mpc_bridge.Controller` protocol.
        """
        self._prior: np.ndarray | None = None
        self.x_hat: np.ndarray | None = None
        self.d_hat: np.ndarray | None = None
        self.target: tuple[np.ndarray, np.ndarray] | None = None
        self.target_within_bounds: bool | None = None
        self.mpc.reset()

    def act(self, obs: Any) -> np.ndarray:
        """Filter the measurement, compute the target, solve the MPC and return ``u_0``.

        Parameters
        ----------
        obs : array_like, shape (p,)
            The measurement ``y = C x`` (the state by default).

        Returns
        -------
        numpy.ndarray, shape (m,)
            The input to apply now.

        Raises
        ------
        InfeasibleError, SolverError
            From the MPC solve.
        """
        y = as_array("obs", np.asarray(obs, dtype=float).reshape(-1), shape=(self.p,))
        n = self.n
        if self._prior is None:  # first measurement: the least-squares state, no disturbance
            self._prior = np.r_[np.linalg.lstsq(self.C, y, rcond=None)[0], np.zeros(self.nd)]
        post = self._prior + self.M @ (y - self._Ca @ self._prior)
        x_hat, d_hat = post[:n], post[n:]
        x_s, u_s = self.targets(d_hat)
        mpc = self.mpc
        self.target_within_bounds = bool(np.all(x_s >= mpc.x_min - 1e-9) and np.all(x_s <= mpc.x_max + 1e-9)
                                         and np.all(u_s >= mpc.u_min - 1e-9) and np.all(u_s <= mpc.u_max + 1e-9))
        res = mpc.solve(x_hat, x_ref=x_s, u_ref=u_s, dynamics=(self.A, self.B, self.Bd @ d_hat))
        u = res.u[0].copy()
        self._prior = self._Aa @ post + self._Ba @ u
        self.x_hat, self.d_hat, self.target = x_hat, d_hat, (x_s, u_s)
        return u

    def __repr__(self) -> str:
        return f"OffsetFreeMPC(n={self.n}, m={self.m}, p={self.p}, n_d={self.nd}, tracked={self.nc}, mpc={self.mpc!r})"
