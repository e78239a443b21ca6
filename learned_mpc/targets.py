"""The multi-step model-based target (equ12) and its loss (equ11), batched on torch tensors.

For a minibatch of ``B`` real samples rolled ``N - 1`` steps through a learned model, step ``n`` of row
``b`` has the target

    y_n = sum_{i=n}^{N-1} gamma^(i-n) r_i + gamma^(N-n) V

where ``r_0`` is the real reward, ``r_1..r_{N-1}`` the model's, and ``V`` the target network's value of the
last state (``max_a Q(s_N, a)`` for DQN, ``Q(s_N, pi(s_N))`` for DDPG). A termination at step ``j`` (the
state ``s_{j+1}`` is terminal) stops the sums of every ``n <= j`` there (no later reward, no bootstrap) and
makes the steps ``n > j`` invalid. With ``N = 1`` this is the one-step TD target of equ2. A time-limit
truncation is not a termination: pass it as ``False`` and the target bootstraps through it.
"""

from __future__ import annotations

import torch

__all__ = ["multistep_targets", "multistep_loss", "horizon_weights"]


def _check_2d(name: str, x: torch.Tensor) -> None:
    if not isinstance(x, torch.Tensor) or x.ndim != 2:
        shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"{name} must be a (B, N) torch tensor, got {shape}")


def _check_gamma(gamma: float) -> float:
    gamma = float(gamma)
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    return gamma


def multistep_targets(
    rewards: torch.Tensor,
    bootstrap: torch.Tensor,
    gamma: float,
    terminated: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Targets ``y_{k+n}`` of equ12 for ``n = 0..N-1``, stopped at terminations.

    Computed without gradient (the inputs are detached), by the backward recursion
    ``y_{N-1} = r_{N-1} + gamma (1 - d_{N-1}) V`` and ``y_n = r_n + gamma (1 - d_n) y_{n+1}``, which is the
    stopped sum of equ12.

    Parameters
    ----------
    rewards : torch.Tensor
        ``(B, N)`` rewards; ``rewards[:, 0]`` is the real ``r_k``, the others are predicted.
    bootstrap : torch.Tensor
        ``(B,)`` target-network value of the last state ``s_{k+N}``.
    gamma : float
        Discount factor in [0, 1].
    terminated : torch.Tensor, optional
        ``(B, N)`` bool, true at ``j`` when ``s_{k+j+1}`` is terminal. ``None``: no terminations.

    Returns
    -------
    targets : torch.Tensor
        ``(B, N)`` targets. Entries after a termination (``valid`` false) are finite but meaningless.
    valid : torch.Tensor
        ``(B, N)`` bool, false for the steps after a termination.
    """
    _check_2d("rewards", rewards)
    gamma = _check_gamma(gamma)
    B, N = rewards.shape
    if not isinstance(bootstrap, torch.Tensor) or tuple(bootstrap.shape) != (B,):
        got = tuple(bootstrap.shape) if isinstance(bootstrap, torch.Tensor) else type(bootstrap).__name__
        raise ValueError(f"bootstrap must be a ({B},) torch tensor, got {got}")
    if terminated is None:
        terminated = torch.zeros(B, N, dtype=torch.bool, device=rewards.device)
    else:
        _check_2d("terminated", terminated)
        if tuple(terminated.shape) != (B, N):
            raise ValueError(f"terminated must have shape ({B}, {N}) like rewards, got {tuple(terminated.shape)}")
        terminated = terminated.to(torch.bool)
    with torch.no_grad():
        rewards = rewards.detach()
        cont = (~terminated).to(rewards.dtype)
        targets = torch.empty_like(rewards)
        y = bootstrap.detach().to(rewards.dtype)
        for n in range(N - 1, -1, -1):
            y = rewards[:, n] + gamma * cont[:, n] * y
            targets[:, n] = y
        valid = torch.ones(B, N, dtype=torch.bool, device=rewards.device)
        if N > 1:
            valid[:, 1:] = torch.cumprod(~terminated[:, :-1], dim=1).to(torch.bool)
    return targets, valid


def horizon_weights(n: int, gamma: float, *, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The ``(n,)`` weights ``gamma^0 .. gamma^(n-1)`` of equ11."""
    gamma = _check_gamma(gamma)
    return torch.tensor([gamma**i for i in range(n)], dtype=dtype)


def multistep_loss(
    q: torch.Tensor,
    targets: torch.Tensor,
    valid: torch.Tensor,
    gamma: float,
    weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """The critic loss of equ11: batch mean of ``sum_n gamma^n (Q_n - y_n)^2`` over the valid ``n``.

    Parameters
    ----------
    q : torch.Tensor
        ``(B, N)`` online values ``Q_omega(s_{k+n}, a_{k+n})`` (carries the gradient).
    targets : torch.Tensor
        ``(B, N)`` targets from :func:`multistep_targets` (no gradient flows into them).
    valid : torch.Tensor
        ``(B, N)`` bool mask; invalid entries contribute nothing (even if they are NaN).
    gamma : float
        Discount factor of the ``gamma^n`` weights.
    weights : torch.Tensor, optional
        ``(N,)`` extra per-step factors multiplied onto ``gamma^n`` (e.g. a ramp of the imagined terms).

    Returns
    -------
    torch.Tensor
        Scalar loss.
    """
    _check_2d("q", q)
    if tuple(targets.shape) != tuple(q.shape) or tuple(valid.shape) != tuple(q.shape):
        raise ValueError(
            f"q, targets and valid must have the same (B, N) shape, got {tuple(q.shape)}, "
            f"{tuple(targets.shape)}, {tuple(valid.shape)}"
        )
    N = q.shape[1]
    w = horizon_weights(N, gamma, dtype=q.dtype).to(q.device)
    if weights is not None:
        if tuple(weights.shape) != (N,):
            raise ValueError(f"weights must have shape ({N},), got {tuple(weights.shape)}")
        w = w * weights.to(q.dtype)
    err = torch.where(valid, q - targets.detach(), torch.zeros((), dtype=q.dtype))
    return (err.square() * w).sum(dim=1).mean()
