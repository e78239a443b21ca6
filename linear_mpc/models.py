"""Model handling: exact zero-order-hold discretisation and conversion of user models to ``(A, B, dt)``."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import expm

from mpc_bridge.checks import as_matrix, check_positive

__all__ = ["discretize", "as_discrete_model"]


def discretize(A: Any, B: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``xdot = A x + B u``.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Continuous-time state matrix.
    B : array_like, shape (n, m)
        Continuous-time input matrix.
    dt : float
        Sample time, > 0.

    Returns
    -------
    Ad : numpy.ndarray, shape (n, n)
        ``expm(A dt)``.
    Bd : numpy.ndarray, shape (n, m)
        ``int_0^dt expm(A s) ds B``, from the exponential of the augmented matrix ``[[A, B], [0, 0]]``.
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square (n, n), got shape {A.shape}")
    B = as_matrix("B", B, rows=n)
    check_positive("dt", dt)
    m = B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * dt
    M[:n, n:] = B * dt
    E = expm(M)
    return E[:n, :n].copy(), E[:n, n:].copy()


def as_discrete_model(model: Any, dt: float | None = None) -> tuple[np.ndarray, np.ndarray, float | bool]:
    """Turn a user model into discrete-time ``(A, B)`` and a timebase.

    Parameters
    ----------
    model : control.StateSpace or tuple (A, B)
        A discrete ``StateSpace`` (``dt > 0`` or ``dt is True``) is used as is; a continuous one
        (``dt == 0``) needs ``dt`` and is discretised exactly (ZOH). A tuple ``(A, B)`` holds
        discrete-time matrices.
    dt : float, optional
        Sample time for a continuous ``StateSpace``; for a discrete one it must be omitted or equal its ``dt``.

    Returns
    -------
    A : numpy.ndarray, shape (n, n)
    B : numpy.ndarray, shape (n, m)
    timebase : float or True
        The sample time, or ``True`` when it is unknown (tuple models, ``StateSpace`` with ``dt=True``).
    """
    if isinstance(model, tuple | list):
        if len(model) != 2:
            raise ValueError(f"model must be a control.StateSpace or a tuple (A, B), got a sequence of {len(model)}")
        A = as_matrix("A", model[0])
        if A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square (n, n), got shape {A.shape}")
        B = as_matrix("B", model[1], rows=A.shape[0])
        if dt is not None:
            check_positive("dt", dt)
        return A, B, (True if dt is None else float(dt))
    sys_dt = getattr(model, "dt", None)
    if not (hasattr(model, "A") and hasattr(model, "B")) or sys_dt is None:
        raise ValueError(f"model must be a control.StateSpace or a tuple (A, B), got {type(model).__name__}")
    A = as_matrix("model.A", np.asarray(model.A))
    B = as_matrix("model.B", np.asarray(model.B), rows=A.shape[0])
    if sys_dt is True:
        if dt is not None:
            check_positive("dt", dt)
        return A, B, (True if dt is None else float(dt))
    if sys_dt == 0:
        if dt is None:
            raise ValueError("dt is required for a continuous-time model (model.dt == 0): give the sample time > 0")
        check_positive("dt", dt)
        Ad, Bd = discretize(A, B, dt)
        return Ad, Bd, float(dt)
    if dt is not None and not np.isclose(dt, sys_dt):
        raise ValueError(f"dt must equal the discrete model's sample time {sys_dt}, got {dt}")
    return A, B, float(sys_dt)
