"""python-control interface: an MPC as a discrete-time ``NonlinearIOSystem``."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["create_mpc_iosystem"]


def create_mpc_iosystem(mpc: Any, *, dt: float | bool | None = None, name: str | None = None):
    """Wrap an MPC controller as a discrete-time ``control.NonlinearIOSystem``.

    The system has no states; its input is the plant state ``x`` (n) and its output the MPC's first input
    ``u_0`` (m), computed by ``mpc.control(x)`` (once per time and state: repeated evaluations at the same
    ``(t, x)`` return the cached input). Close a loop with ``control.feedback(plant, ctrl, sign=1)``
    (plant input = reference + controller output, the plant's output being its full state) and simulate it
    with ``control.input_output_response``, as with python-control's own ``create_mpc_iosystem``.

    Parameters
    ----------
    mpc : LinearMPC or any controller with ``control(x)``, ``n``, ``m`` and ``dt``
        The controller.
    dt : float or True, optional
        Timebase; defaults to the controller's (``True`` when unknown).
    name : str, optional
        System name.

    Returns
    -------
    control.NonlinearIOSystem
    """
    import control

    n, m = int(mpc.n), int(mpc.m)
    timebase = (mpc.dt if mpc.dt is not None else True) if dt is None else dt

    def updfcn(t, x, u, params):
        return np.zeros(0)

    cache: dict = {}

    def outfcn(t, x, u, params):
        # python-control evaluates outputs several times per step (to resolve the interconnection); a warm-started
        # solver may differ in the last digits between calls, which it would read as an algebraic loop, so the
        # same (t, state) returns the same input.
        xin = np.asarray(u, dtype=float).reshape(n)
        if cache.get("t") == t and np.array_equal(cache.get("x"), xin):
            return cache["u"]
        out = mpc.control(xin)
        cache.update(t=t, x=xin.copy(), u=out)
        return out

    kwargs = {"inputs": [f"x[{i}]" for i in range(n)], "outputs": [f"u[{j}]" for j in range(m)], "states": 0,
              "dt": timebase}
    if name is not None:
        kwargs["name"] = name
    return control.NonlinearIOSystem(updfcn, outfcn, **kwargs)
