"""Backend switch so one model definition serves numpy (batched), torch (batched) and CasADi (symbolic) inputs.

The backend of a call is ``"casadi"`` when any input is a CasADi SX/MX/DM, ``"torch"`` when any input is a
torch tensor, else ``"numpy"``. torch is never imported here: a tensor input means it is imported already.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)

NUMPY, TORCH, CASADI = "numpy", "torch", "casadi"


def is_casadi(*values: Any) -> bool:
    """True when any of ``values`` is a CasADi SX, MX or DM."""
    return any(isinstance(v, _CASADI_TYPES) for v in values)


def _is_tensor(v: Any) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(v, torch.Tensor)


def backend(*values: Any) -> str:
    """The backend of a call on ``values``: ``"casadi"``, ``"torch"`` or ``"numpy"`` (in that priority)."""
    if is_casadi(*values):
        return CASADI
    if any(_is_tensor(v) for v in values):
        return TORCH
    return NUMPY


def _torch_like(values: tuple[Any, ...]) -> Any:
    return next(v for v in values if _is_tensor(v))


def split(name: str, x: Any, size: int, kind: str, like: Any = None) -> tuple[list[Any], Any]:
    """Split ``x`` into its ``size`` components.

    CasADi inputs must be ``size``-vectors (columns or rows); numpy and torch inputs may be batched
    ``(..., size)``. For torch, a non-tensor ``x`` is converted to ``like``'s dtype and device.
    Returns the component list and the array (``None`` for CasADi).
    """
    if kind == CASADI:
        if not isinstance(x, _CASADI_TYPES):
            x = ca.DM(np.asarray(x, dtype=float).reshape(-1))
        if x.numel() != size:
            raise ValueError(f"{name} must have {size} entries, got shape {x.shape}")
        return [x[i] for i in range(size)], None
    if kind == TORCH:
        import torch

        if not isinstance(x, torch.Tensor):
            ref = like if like is not None else torch.zeros(())
            x = torch.as_tensor(np.asarray(x, dtype=float), dtype=ref.dtype, device=ref.device)
        elif not x.is_floating_point():
            x = x.to(torch.get_default_dtype())
        if x.ndim == 0 and size == 1:
            x = x.reshape(1)
        if tuple(x.shape[-1:]) != (size,):
            raise ValueError(f"{name} must have shape ({size},) or (..., {size}), got {tuple(x.shape)}")
        return [x[..., i] for i in range(size)], x
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.shape[-1:] != (size,):
        raise ValueError(f"{name} must have shape ({size},) or (..., {size}), got {arr.shape}")
    return [arr[..., i] for i in range(size)], arr


def split_all(specs: list[tuple[str, Any, int]], kind: str) -> list[list[Any]]:
    """:func:`split` several inputs of one call (torch: non-tensors follow the first tensor's dtype/device)."""
    like = _torch_like(tuple(v for _, v, _ in specs)) if kind == TORCH else None
    return [split(name, value, size, kind, like)[0] for name, value, size in specs]


def stack(parts: list[Any], kind: str) -> Any:
    """Stack components into a column (CasADi) or along a new last axis (numpy, torch)."""
    if kind == CASADI:
        return ca.vertcat(*parts)
    if kind == TORCH:
        import torch

        if len({tuple(p.shape) for p in parts}) > 1:
            parts = torch.broadcast_tensors(*parts)
        return torch.stack(parts, dim=-1)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def sin(x: Any, kind: str) -> Any:
    """Sine in the right backend."""
    if kind == CASADI:
        return ca.sin(x)
    return x.sin() if kind == TORCH else np.sin(x)


def cos(x: Any, kind: str) -> Any:
    """Cosine in the right backend."""
    if kind == CASADI:
        return ca.cos(x)
    return x.cos() if kind == TORCH else np.cos(x)


def atan2(y: Any, x: Any, kind: str) -> Any:
    """``atan2(y, x)`` in the right backend."""
    if kind == CASADI:
        return ca.atan2(y, x)
    if kind == TORCH:
        import torch

        return torch.atan2(y, x)
    return np.arctan2(y, x)


def clip(x: Any, lo: float, hi: float, kind: str) -> Any:
    """Clip to ``[lo, hi]`` in the right backend (``fmin(fmax(.))`` for CasADi)."""
    if kind == CASADI:
        return ca.fmin(ca.fmax(x, lo), hi)
    return x.clamp(lo, hi) if kind == TORCH else np.clip(x, lo, hi)


def floor(x: Any, kind: str) -> Any:
    """Floor in the right backend."""
    if kind == CASADI:
        return ca.floor(x)
    return x.floor() if kind == TORCH else np.floor(x)


def read_params(name: str, params: Any, defaults: Mapping[str, float]) -> dict[str, float]:
    """Physical parameters from a mapping or an object with those attributes (e.g. the env's ``unwrapped``).

    Parameters
    ----------
    name : str
        Argument name for errors.
    params : mapping or object or None
        ``None``: the defaults. A mapping may hold any subset of the default names (others raise
        ``ValueError``); an object is read by attribute, missing attributes take the default.
    defaults : mapping
        Names and nominal values.

    Returns
    -------
    dict
        Every name with a finite float value.
    """
    if params is None:
        return dict(defaults)
    if isinstance(params, Mapping):
        unknown = sorted(set(params) - set(defaults))
        if unknown:
            raise ValueError(f"{name} has unknown key(s) {unknown}; allowed: {sorted(defaults)}")
        out = {k: params.get(k, v) for k, v in defaults.items()}
    else:
        out = {k: getattr(params, k, v) for k, v in defaults.items()}
    for k, v in out.items():
        try:
            out[k] = float(v)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}[{k!r}] must be a number, got {v!r}") from exc
        if not np.isfinite(out[k]):
            raise ValueError(f"{name}[{k!r}] must be finite, got {v!r}")
    return out
