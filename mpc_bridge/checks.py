"""Argument validation shared by the whole toolkit.

Every public entry point checks its input with these helpers so that bad input gets the same kind of
``ValueError``: it names the argument and says what was expected.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = [
    "as_array",
    "as_matrix",
    "as_vector",
    "check_symmetric_psd",
    "check_positive_definite",
    "check_choice",
    "check_positive",
    "reject_unknown",
]


def as_array(name: str, value: Any, *, shape: tuple[int | None, ...] | None = None, finite: bool = True) -> np.ndarray:
    """Convert ``value`` to a float array, checking its shape and finiteness.

    Parameters
    ----------
    name : str
        Argument name used in error messages.
    value : array_like
        The value to convert.
    shape : tuple of int or None, optional
        Expected shape; ``None`` entries match any length.
    finite : bool, default True
        Reject NaN and infinite entries.

    Returns
    -------
    numpy.ndarray
        ``value`` as a float64 array.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, arr.shape))
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + (",)" if len(shape) == 1 else ")")
            raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must have finite entries (no NaN or inf)")
    return arr


def as_matrix(name: str, value: Any, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    """A finite 2-D float array of shape ``(rows, cols)`` (``None`` matches any size)."""
    return as_array(name, value, shape=(rows, cols))


def as_vector(name: str, value: Any, size: int | None = None, *, finite: bool = True) -> np.ndarray:
    """A 1-D float array of length ``size``; a scalar is broadcast to ``size`` when ``size`` is given."""
    arr = np.asarray(value, dtype=float) if np.ndim(value) == 0 and size is not None else value
    if np.ndim(arr) == 0 and size is not None:
        arr = np.full(size, float(arr))
    return as_array(name, arr, shape=(size,), finite=finite)


def check_symmetric_psd(name: str, M: np.ndarray, *, tol: float = 1e-9) -> np.ndarray:
    """Check that ``M`` is square, symmetric and positive semidefinite; return it symmetrised."""
    M = as_matrix(name, M)
    if M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be square, got shape {M.shape}")
    scale = max(1.0, float(np.max(np.abs(M)))) if M.size else 1.0
    if not np.allclose(M, M.T, atol=tol * scale, rtol=0):
        raise ValueError(f"{name} must be symmetric")
    M = 0.5 * (M + M.T)
    if M.size and np.min(np.linalg.eigvalsh(M)) < -tol * scale:
        smallest = np.min(np.linalg.eigvalsh(M))
        raise ValueError(f"{name} must be positive semidefinite (smallest eigenvalue {smallest:.3g})")
    return M


def check_positive_definite(name: str, M: np.ndarray, *, tol: float = 1e-12) -> np.ndarray:
    """Check that ``M`` is square, symmetric and positive definite; return it symmetrised."""
    M = check_symmetric_psd(name, M)
    smallest = np.min(np.linalg.eigvalsh(M)) if M.size else 1.0
    if smallest <= tol * max(1.0, float(np.max(np.abs(M)))):
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {smallest:.3g})")
    return M


def check_choice(name: str, value: Any, allowed: Iterable[Any]) -> Any:
    """Check that ``value`` is one of ``allowed``; the error lists the allowed values."""
    allowed = list(allowed)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return value


def check_positive(name: str, value: Any, *, strict: bool = True, integer: bool = False) -> Any:
    """Check that ``value`` is a (strictly) positive number, optionally an integer."""
    if integer:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    elif not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not np.isfinite(value) or (value <= 0 if strict else value < 0):
        raise ValueError(f"{name} must be {'> 0' if strict else '>= 0'}, got {value!r}")
    return value


def reject_unknown(func: str, kwargs: Mapping[str, Any], allowed: Iterable[str] = ()) -> None:
    """Raise ``TypeError`` for keyword arguments not in ``allowed`` (python-control style)."""
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise TypeError(f"{func}() got unexpected keyword argument(s): {', '.join(unknown)}")
