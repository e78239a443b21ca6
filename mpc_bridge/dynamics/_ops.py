"""Backend switch so one model definition serves numpy (batched) and CasADi (symbolic) inputs."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def is_casadi(*values: Any) -> bool:
    """True when any of ``values`` is a CasADi SX, MX or DM."""
    return any(isinstance(v, _CASADI_TYPES) for v in values)


def split(name: str, x: Any, size: int, casadi: bool) -> tuple[list[Any], Any]:
    """Split ``x`` into its ``size`` components.

    CasADi inputs must be ``size``-vectors (columns or rows); numpy inputs may be batched ``(..., size)``.
    Returns the component list and the numpy array (``None`` for CasADi).
    """
    if casadi:
        if not isinstance(x, _CASADI_TYPES):
            x = ca.DM(np.asarray(x, dtype=float).reshape(-1))
        if x.numel() != size:
            raise ValueError(f"{name} must have {size} entries, got shape {x.shape}")
        return [x[i] for i in range(size)], None
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.shape[-1:] != (size,):
        raise ValueError(f"{name} must have shape ({size},) or (..., {size}), got {arr.shape}")
    return [arr[..., i] for i in range(size)], arr


def stack(parts: list[Any], casadi: bool) -> Any:
    """Stack components into a column (CasADi) or along a new last axis (numpy)."""
    if casadi:
        return ca.vertcat(*parts)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def sin(x: Any, casadi: bool) -> Any:
    """Sine in the right backend."""
    return ca.sin(x) if casadi else np.sin(x)


def cos(x: Any, casadi: bool) -> Any:
    """Cosine in the right backend."""
    return ca.cos(x) if casadi else np.cos(x)


def clip(x: Any, lo: float, hi: float, casadi: bool) -> Any:
    """Clip to ``[lo, hi]`` in the right backend (``fmin(fmax(.))`` for CasADi)."""
    return ca.fmin(ca.fmax(x, lo), hi) if casadi else np.clip(x, lo, hi)


def floor(x: Any, casadi: bool) -> Any:
    """Floor in the right backend."""
    return ca.floor(x) if casadi else np.floor(x)
