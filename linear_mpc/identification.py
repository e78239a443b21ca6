"""System identification from transitions: a least-squares affine model and a sparse nonlinear (SINDy) model.

Both take the same data, transitions ``(x_k, u_k, x_{k+1})`` stacked as arrays ``X (T, n)``, ``U (T, m)``,
``X_next (T, n)`` (time-major, any number of episodes concatenated: only pairs matter), and give a model
the classical controllers can use:

- :func:`fit_linear`: ``x_{k+1} = A x_k + B u_k + c`` by linear least squares (:func:`scipy.linalg.lstsq`) on the
  regressors ``[x_k, u_k, 1]``; :class:`AffineModel` carries ``(A, B, c)`` for :class:`linear_mpc.LinearMPC`
  (``solve(x0, dynamics=(A, B, c))``) and the standard errors of the estimate.
- :func:`fit_sindy`: ``x_{k+1} = x_k + Xi theta(x_k, u_k)`` with a library ``theta`` of polynomial terms in
  ``(x, u)`` (and ``sin``/``cos`` of the coordinates named in ``angles``), fitted by ``pysindy``'s sequentially
  thresholded least squares (``pysindy.STLSQ``) on the one-step change. :class:`SparseModel` evaluates it in
  numpy and exports it as a ``casadi.Function`` ``F(x, u) -> x_next`` built from pysindy's own feature names
  and coefficients, so :class:`linear_mpc.NonlinearMPC` and :class:`linear_mpc.SuccessiveLinearizationMPC`
  plan on exactly the model pysindy fitted (``tests/test_identification.py`` checks the two agree).

Predicting the change ``x_{k+1} - x_k`` rather than ``x_{k+1}`` keeps the identity out of the sparse
regression (the terms that matter are small next to it) and matches the learned models of :mod:`learned_mpc`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpc_bridge.checks import as_array, check_positive, reject_unknown

__all__ = ["AffineModel", "SparseModel", "fit_linear", "fit_sindy", "transitions"]


def transitions(X: Any, U: Any, X_next: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate a transition set: ``X (T, n)``, ``U (T, m)`` (or ``(T,)`` for one input), ``X_next (T, n)``.

    Parameters
    ----------
    X, U, X_next : array_like
        States, inputs and next states, one row per transition.

    Returns
    -------
    tuple of numpy.ndarray
        ``(X, U, X_next)`` as float arrays, ``U`` 2-D.
    """
    X = as_array("X", X, shape=(None, None))
    U = as_array("U", U)
    if U.ndim == 1:
        U = U[:, None]
    if U.ndim != 2:
        raise ValueError(f"U must have shape (T, m) or (T,), got {U.shape}")
    X_next = as_array("X_next", X_next, shape=(X.shape[0], X.shape[1]))
    if U.shape[0] != X.shape[0]:
        raise ValueError(f"U must have one row per transition ({X.shape[0]}), got {U.shape[0]}; pass (T, m) inputs")
    if X.shape[0] == 0:
        raise ValueError("X must hold at least one transition")
    return X, U, X_next


# --------------------------------------------------------------------------------------------- least squares
@dataclass(frozen=True)
class AffineModel:
    """``x_{k+1} = A x_k + B u_k + c``, identified by least squares (:func:`fit_linear`)."""

    A: np.ndarray
    """State matrix ``(n, n)``."""
    B: np.ndarray
    """Input matrix ``(n, m)``."""
    c: np.ndarray
    """Affine term ``(n,)`` (zeros when fitted with ``affine=False``)."""
    residual_std: np.ndarray
    """Per-state standard deviation of the one-step residuals ``(n,)`` (``T - p`` degrees of freedom)."""
    stderr: np.ndarray
    """Standard errors of ``[A | B | c]`` entries, ``(n, n + m + 1)`` (``nan`` where not identifiable)."""
    samples: int
    """Number of transitions used."""
    rank: int
    """Rank of the regressor matrix (below ``n + m + 1`` means some directions were never excited)."""

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    def predict(self, X: Any, U: Any) -> np.ndarray:
        """One-step prediction ``A x + B u + c`` of a batch (or one) of states and inputs.

        Parameters
        ----------
        X : array_like, shape (T, n) or (n,)
            States.
        U : array_like, shape (T, m), (T,) or (m,)
            Inputs.

        Returns
        -------
        numpy.ndarray
            Next states, the shape of ``X``.
        """
        x = np.asarray(X, dtype=float)
        u = np.asarray(U, dtype=float)
        single = x.ndim == 1
        x2 = np.atleast_2d(x)
        u2 = u.reshape(x2.shape[0], self.m)
        out = x2 @ self.A.T + u2 @ self.B.T + self.c
        return out[0] if single else out

    def dynamics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, c)`` as :meth:`linear_mpc.LinearMPC.solve` takes them (``dynamics=``).

        Returns
        -------
        tuple of numpy.ndarray
        """
        return self.A.copy(), self.B.copy(), self.c.copy()


def fit_linear(X: Any, U: Any, X_next: Any, *, affine: bool = True, **kwargs: Any) -> AffineModel:
    """Least-squares ``x_{k+1} = A x_k + B u_k (+ c)`` from transitions (:func:`scipy.linalg.lstsq`).

    Parameters
    ----------
    X, U, X_next : array_like
        Transitions (see :func:`transitions`).
    affine : bool, default True
        Fit the affine term ``c`` (a column of ones among the regressors).
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    AffineModel
        The estimate, its residual std and standard errors (ordinary least squares:
        ``se = s sqrt(diag((Phi'Phi)^-1))``).
    """
    reject_unknown("fit_linear", kwargs)
    from scipy.linalg import lstsq

    X, U, X_next = transitions(X, U, X_next)
    T, n = X.shape
    m = U.shape[1]
    cols = [X, U] + ([np.ones((T, 1))] if affine else [])
    Phi = np.hstack(cols)
    p = Phi.shape[1]
    theta, _, rank, sv = lstsq(Phi, X_next, lapack_driver="gelsd")
    theta = np.asarray(theta)  # (p, n)
    resid = X_next - Phi @ theta
    dof = T - p
    s = np.sqrt((resid**2).sum(0) / dof) if dof > 0 else np.full(n, np.nan)
    stderr = np.full((n, n + m + 1), np.nan)
    if rank == p and dof > 0:
        cov = np.linalg.inv(Phi.T @ Phi)
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))[None, :] * s[:, None]  # (n, p)
        stderr[:, :p] = se
    W = theta.T  # (n, p)
    A, B = W[:, :n].copy(), W[:, n:n + m].copy()
    c = W[:, n + m].copy() if affine else np.zeros(n)
    if not affine:
        stderr[:, n + m] = 0.0
    return AffineModel(A=A, B=B, c=c, residual_std=s, stderr=stderr, samples=T, rank=int(rank))


# ----------------------------------------------------------------------------------------------------- SINDy
_TERM = re.compile(r"^(?P<fn>sin|cos)\((?P<k>[0-9.]+) (?P<var>\w+)\)$|^(?P<name>\w+)(\^(?P<pow>\d+))?$")


def _symbols(names: Sequence[str]) -> dict[str, int]:
    return {nm: i for i, nm in enumerate(names)}


def _feature_expr(feature: str, values: Sequence[Any], index: dict[str, int], sin: Any, cos: Any) -> Any:
    """Evaluate one pysindy feature name (``1``, ``x0``, ``x0^2``, ``x0 u0``, ``sin(1 x0)``, ...) on ``values``."""
    if feature == "1":
        return 1.0
    out: Any = 1.0
    for factor in feature.split(" ") if not feature.startswith(("sin(", "cos(")) else [feature]:
        mt = _TERM.match(factor)
        if mt is None:
            raise ValueError(f"cannot export the pysindy feature {feature!r} (factor {factor!r})")
        if mt.group("fn"):
            arg = float(mt.group("k")) * values[index[mt.group("var")]]
            out = out * (sin(arg) if mt.group("fn") == "sin" else cos(arg))
        else:
            v = values[index[mt.group("name")]]
            out = out * (v ** int(mt.group("pow")) if mt.group("pow") else v)
    return out


@dataclass(frozen=True)
class SparseModel:
    """``x_{k+1} = x_k + Xi theta(x_k, u_k)``, identified by pysindy (:func:`fit_sindy`)."""

    n: int
    """State dimension."""
    m: int
    """Input dimension."""
    features: tuple[str, ...]
    """pysindy's feature names of the library ``theta`` (variables ``x0..``, ``u0..``)."""
    coefficients: np.ndarray
    """``Xi``, shape ``(n, len(features))``: row ``i`` gives the change of state ``i`` per step."""
    samples: int
    """Number of transitions used."""
    threshold: float
    """STLSQ threshold the model was fitted with."""
    sindy: Any = field(default=None, repr=False, compare=False)
    """The fitted ``pysindy.SINDy`` object (its ``predict`` is the reference of :meth:`predict`)."""

    @property
    def names(self) -> list[str]:
        """Variable names in the order ``x0..x{n-1}, u0..u{m-1}``."""
        return [f"x{i}" for i in range(self.n)] + [f"u{j}" for j in range(self.m)]

    def terms(self, tol: float = 0.0) -> dict[int, dict[str, float]]:
        """The non-zero terms of each state's change, ``{state: {feature: coefficient}}``.

        Parameters
        ----------
        tol : float, default 0.0
            Coefficients of magnitude at most ``tol`` are left out.

        Returns
        -------
        dict
        """
        return {i: {f: float(c) for f, c in zip(self.features, self.coefficients[i]) if abs(c) > tol}
                for i in range(self.n)}

    def predict(self, X: Any, U: Any) -> np.ndarray:
        """One-step prediction of a batch (or one) of states and inputs, in numpy.

        Parameters
        ----------
        X : array_like, shape (T, n) or (n,)
            States.
        U : array_like, shape (T, m), (T,) or (m,)
            Inputs.

        Returns
        -------
        numpy.ndarray
            Next states, the shape of ``X``.
        """
        x = np.asarray(X, dtype=float)
        single = x.ndim == 1
        x2 = np.atleast_2d(x)
        u2 = np.asarray(U, dtype=float).reshape(x2.shape[0], self.m)
        cols = [x2[:, i] for i in range(self.n)] + [u2[:, j] for j in range(self.m)]
        index = _symbols(self.names)
        theta = np.stack([np.broadcast_to(_feature_expr(f, cols, index, np.sin, np.cos), (x2.shape[0],))
                          for f in self.features], axis=1)
        out = x2 + theta @ self.coefficients.T
        return out[0] if single else out

    def casadi_function(self, name: str = "F_sindy") -> Any:
        """The model as ``casadi.Function F(x, u) -> x_next`` (SX), for NMPC and successive linearisation.

        Parameters
        ----------
        name : str, default "F_sindy"
            Function name.

        Returns
        -------
        casadi.Function
        """
        import casadi as ca

        x = ca.SX.sym("x", self.n)
        u = ca.SX.sym("u", self.m)
        values = [x[i] for i in range(self.n)] + [u[j] for j in range(self.m)]
        index = _symbols(self.names)
        theta = [_feature_expr(f, values, index, ca.sin, ca.cos) for f in self.features]
        rows = []
        for i in range(self.n):
            expr = x[i]
            for c, t in zip(self.coefficients[i], theta):
                if c != 0.0:
                    expr = expr + float(c) * t
            rows.append(expr)
        return ca.Function(name, [x, u], [ca.vertcat(*rows)], ["x", "u"], ["x_next"])


def fit_sindy(
    X: Any,
    U: Any,
    X_next: Any,
    *,
    degree: int = 2,
    angles: Sequence[int] = (),
    threshold: float = 0.005,
    alpha: float = 1e-6,
    **kwargs: Any,
) -> SparseModel:
    """Sparse nonlinear model ``x_{k+1} = x_k + Xi theta(x_k, u_k)`` by pysindy's STLSQ.

    Parameters
    ----------
    X, U, X_next : array_like
        Transitions (see :func:`transitions`).
    degree : int, default 2
        Degree of the polynomial library in ``(x, u)`` (constant included).
    angles : sequence of int, default ()
        State coordinates that are angles: ``sin`` and ``cos`` of each join the library (pysindy's
        ``FourierLibrary`` with one frequency).
    threshold : float, default 0.005
        STLSQ threshold on the per-step change coefficients (terms below it are cut).
    alpha : float, default 1e-6
        STLSQ ridge weight.
    **kwargs
        None accepted: unknown keywords raise ``TypeError``.

    Returns
    -------
    SparseModel
        Feature names, coefficients and the fitted pysindy object.
    """
    reject_unknown("fit_sindy", kwargs)
    import pysindy as ps

    X, U, X_next = transitions(X, U, X_next)
    n, m = X.shape[1], U.shape[1]
    check_positive("degree", degree, integer=True)
    check_positive("threshold", threshold, strict=False)
    check_positive("alpha", alpha, strict=False)
    angles = tuple(int(a) for a in angles)
    bad = [a for a in angles if not 0 <= a < n]
    if bad:
        raise ValueError(f"angles must be state indices in [0, {n}), got {bad}")
    names = [f"x{i}" for i in range(n)] + [f"u{j}" for j in range(m)]
    libs: list[Any] = [ps.PolynomialLibrary(degree=degree, include_bias=True)]
    inputs: list[list[int]] = [list(range(n + m))]
    if angles:
        libs.append(ps.FourierLibrary(n_frequencies=1))
        inputs.append(list(angles))
    library = libs[0] if len(libs) == 1 else ps.GeneralizedLibrary(libs, inputs_per_library=inputs)
    model = ps.SINDy(optimizer=ps.STLSQ(threshold=float(threshold), alpha=float(alpha)), feature_library=library)
    model.fit(X, t=1.0, x_dot=X_next - X, u=U, feature_names=names)
    features = tuple(model.get_feature_names())
    coef = np.asarray(model.coefficients(), dtype=float)
    if coef.shape != (n, len(features)):
        raise ValueError(f"pysindy returned coefficients of shape {coef.shape}, expected {(n, len(features))}")
    for f in features:  # fail here, not inside a controller, on a feature the exporter cannot read
        _feature_expr(f, [1.0] * (n + m), _symbols(names), math.sin, math.cos)
    return SparseModel(n=n, m=m, features=features, coefficients=coef, samples=X.shape[0],
                       threshold=float(threshold), sindy=model)
