"""Distances between end-effector paths, batched over leading dims, on any device and dtype.

Paths are polylines of points in metres, ``(..., K, 3)``; leading dims broadcast (one demo path
against many predictions works). Nothing loops over the batch: the pairwise distances come from
one broadcast subtraction, and the discrete Fréchet dynamic programme sweeps the K + M - 1
anti-diagonals of the K x M table, each one a handful of batched tensor ops.

Both distances are built from out-of-place ops, so autograd works through them (gradients flow
through the selected pairwise distances; at exactly coincident points the gradient is zero).
The reward path calls them under ``torch.no_grad``.
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor


def _check_paths(P: Tensor, Q: Tensor, names: tuple[str, str]) -> None:
    for x, name in zip((P, Q), names, strict=True):
        if not isinstance(x, Tensor):
            raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
        if x.ndim < 2 or x.shape[-2] == 0:
            raise ValueError(
                f"{name}: expected shape (..., points, dim) with points >= 1, got {tuple(x.shape)}"
            )
    if P.shape[-1] != Q.shape[-1]:
        raise ValueError(
            f"{names[0]} and {names[1]}: point dims differ ({P.shape[-1]} vs {Q.shape[-1]})"
        )
    if P.dtype != Q.dtype or not P.dtype.is_floating_point:
        raise TypeError(
            f"{names[0]} and {names[1]}: expected one floating dtype, got {P.dtype}, {Q.dtype}"
        )


def pairwise_distances(
    P: Float[Tensor, "*batch K 3"], Q: Float[Tensor, "*batch M 3"]
) -> Float[Tensor, "*batch K M"]:
    """Euclidean distance between every point of ``P`` and every point of ``Q`` (same units).

    Computed from explicit differences, not ``torch.cdist``'s matmul shortcut, which loses
    about 1e-4 m to cancellation in float32 for the path lengths used here. The square root is
    guarded so that coincident points give a zero (not NaN) gradient.
    """
    diff = P.unsqueeze(-2) - Q.unsqueeze(-3)
    sq = (diff * diff).sum(-1)
    positive = sq > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, sq, 1.0)), 0.0)


def frechet_distance(
    P: Float[Tensor, "*batch K 3"], Q: Float[Tensor, "*batch M 3"]
) -> Float[Tensor, " *batch"]:
    """Discrete Fréchet distance between the polylines ``P`` and ``Q`` (their vertices only).

    The coupling table ``c[i, j] = max(d(P_i, Q_j), min(c[i-1, j], c[i-1, j-1], c[i, j-1]))``
    (Eiter and Mannila, 1994) is filled one anti-diagonal ``s = i + j`` at a time: each cell
    needs only diagonals ``s - 1`` and ``s - 2``, so the loop runs K + M - 1 times, each step
    batched over every leading dim. The result is ``c[K-1, M-1]``, in the points' units.
    """
    _check_paths(P, Q, ("P", "Q"))
    d = pairwise_distances(P, Q)  # (..., K, M)
    K, M = d.shape[-2:]
    i = torch.arange(K, device=d.device)
    steps = K + M - 1
    j = torch.arange(steps, device=d.device).unsqueeze(-1) - i  # (S, K): column of cell (s, i)
    valid = (j >= 0) & (j < M)
    # diagonals[..., s, i] = d[..., i, s - i], +inf off the table.
    diagonals = d[..., i, j.clamp(0, M - 1)]
    inf = torch.tensor(float("inf"), dtype=d.dtype, device=d.device)
    diagonals = torch.where(valid, diagonals, inf)

    pad = inf.expand(*d.shape[:-2], 1)

    def shifted(x: Tensor) -> Tensor:
        """x[..., i - 1] with +inf at i = 0."""
        return torch.cat((pad, x[..., :-1]), dim=-1)

    # c on diagonal s = 0 is d[0, 0]; diagonal -1 is empty (+inf everywhere). Each step needs
    # c[i-1] and c[i] from diagonal s-1 and c[i-1] from s-2; the shifted copy of a diagonal is
    # made once and reused one step later.
    last = diagonals[..., 0, :]
    last_shifted = shifted(last)
    before_shifted = torch.full_like(last, float("inf"))
    for d_s in diagonals.unbind(-2)[1:]:
        reach = torch.minimum(torch.minimum(last_shifted, last), before_shifted)
        last = torch.maximum(d_s, reach)
        before_shifted, last_shifted = last_shifted, shifted(last)
    return last[..., K - 1]


def chamfer_mean(
    pred: Float[Tensor, "*batch K 3"], demo: Float[Tensor, "*batch M 3"]
) -> Float[Tensor, " *batch"]:
    """One-sided Chamfer mean: over the demo's points, the mean distance to the nearest
    predicted point (the BC-RL hand reward of the released code), in the points' units.

    It is not symmetric: predicted points far from every demo point cost nothing.
    """
    _check_paths(pred, demo, ("pred", "demo"))
    return pairwise_distances(pred, demo).amin(dim=-2).mean(dim=-1)
