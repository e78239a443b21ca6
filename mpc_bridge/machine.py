"""The machine a run ran on: CPU model and ISA flags, library versions, thread counts (SPEC 8, provenance).

Deep runs are not bit-reproducible across CPUs (SPEC 10: the same CartPole DQN run gives an AUC of 306 on one
machine and 351 on another), so every finished run records :func:`machine_info` in its ``summary.json`` and each
report lists the machines its runs came from (:func:`machine_label`). The same flags say whether the CPU has
native bf16 (:func:`native_bf16`), which decides whether bf16 autocast is faster or ~9x slower than fp32.

Nothing here imports torch: its version and threads are read only when torch is already imported.
"""

from __future__ import annotations

import functools
import os
import platform
import sys
from collections.abc import Mapping
from importlib import metadata
from typing import Any

__all__ = ["machine_info", "machine_label", "cpu_flags", "native_bf16", "ISA_FLAGS", "BF16_FLAGS"]

ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_fp16", "avx512_vnni", "amx_tile",
             "amx_bf16", "amx_int8", "neon", "asimd", "sve", "bf16")
"""The ISA flags a run records (those that change what a BLAS kernel or torch's autocast does)."""
BF16_FLAGS = ("avx512_bf16", "amx_bf16", "bf16")
"""Flags of native bf16 arithmetic (x86: AVX512-BF16, AMX-BF16; arm64: the ``bf16`` feature)."""


def _cpuinfo(path: str = "/proc/cpuinfo") -> tuple[str, frozenset[str]]:
    model, flags = "", frozenset()
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if not model and key in ("model name", "hardware", "cpu model"):
                    model = value.strip()
                elif not flags and key in ("flags", "features"):
                    flags = frozenset(value.split())
                if model and flags:
                    break
    except OSError:
        pass
    return model or platform.processor() or platform.machine(), flags


@functools.lru_cache(maxsize=1)
def _cpu() -> tuple[str, frozenset[str]]:
    return _cpuinfo()


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as the kernel reports them (``/proc/cpuinfo``; empty where it cannot be read).

    Returns
    -------
    frozenset of str
        E.g. ``{"avx2", "fma", "avx512_bf16", ...}``.
    """
    return _cpu()[1]


def native_bf16(flags: frozenset[str] | None = None) -> bool:
    """Whether the CPU computes bf16 natively (any of :data:`BF16_FLAGS`).

    ``torch.backends.cpu.get_cpu_capability()`` says ``"AVX512"`` with or without AVX512-BF16, so the flags are read
    instead (SPEC 10).

    Parameters
    ----------
    flags : frozenset of str, optional
        The flags to judge (default: this machine's, :func:`cpu_flags`).

    Returns
    -------
    bool
    """
    return bool(set(BF16_FLAGS) & set(cpu_flags() if flags is None else flags))


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _blas() -> list[dict[str, Any]]:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    return [{"api": p.get("internal_api"), "version": p.get("version"), "threads": p.get("num_threads"),
             "arch": p.get("architecture")} for p in threadpool_info()]


def machine_info() -> dict[str, Any]:
    """The machine this process runs on, as a JSON-able record (what ``summary.json`` stores as ``machine``).

    Returns
    -------
    dict
        ``cpu`` (model name), ``isa`` (the :data:`ISA_FLAGS` it has), ``cores`` (logical CPUs this process may use),
        ``python``, ``numpy``, ``torch`` (``None`` where not installed), ``blas`` (each BLAS / OpenMP library loaded,
        with version and threads), ``torch_threads`` (``None`` where torch is not imported), ``env_threads`` (the
        ``*_NUM_THREADS`` variables set).
    """
    model, flags = _cpu()
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count()
    torch = sys.modules.get("torch")
    return {
        "cpu": model,
        "isa": [f for f in ISA_FLAGS if f in flags],
        "cores": cores,
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "torch": _version("torch"),
        "blas": _blas(),
        "torch_threads": int(torch.get_num_threads()) if torch is not None else None,
        "env_threads": {k: v for k, v in sorted(os.environ.items()) if k.endswith("_NUM_THREADS")},
    }


def machine_label(info: Mapping[str, Any] | None) -> str:
    """A one-line name of a recorded machine, for a report's list of machines.

    Parameters
    ----------
    info : mapping or None
        A :func:`machine_info` record (``None``: a run made before runs recorded their machine).

    Returns
    -------
    str
        E.g. ``"Intel(R) Xeon(R) Processor [avx2 avx512f avx512_bf16 amx_bf16], torch 2.13.0"``, or
        ``"not recorded"``.
    """
    if not info:
        return "not recorded (made before runs recorded their machine)"
    isa = [f for f in info.get("isa", ()) if f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "neon", "bf16")]
    torch = f", torch {info['torch']}" if info.get("torch") else ""
    return f"{info.get('cpu') or 'unknown CPU'} [{' '.join(isa) or 'no AVX2'}]{torch}"
